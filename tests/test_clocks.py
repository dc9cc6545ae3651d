"""Radar stamps on the mission clock (runtime/stamps.py) and the runner's use of them.

Hand-computed cases, a 10-minute drifting radar clock with a measured bound, property tests
(hypothesis) over drift rates, scan rates and delays, and radar clock restarts.
"""

import random
import types
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.laserscan import Scan
from runtime.runner import MissionRunner
from runtime.stamps import (ESTIMATED, MAX_SKEW, MIN_SPACING_S, SYSTEM_TIME, VEHICLE, WINDOW_S, RadarClock,
                            StampOffset, unix_at_boot_s)

UNIX_2023 = 1_700_000_000.0      # 2023-11-14T22:13:20Z


# ====================================================================== SYSTEM_TIME
def test_unix_at_boot_from_system_time():
    # ArduPilot's SYSTEM_TIME: time_unix_usec and time_boot_ms taken together (send_system_time)
    assert unix_at_boot_s(1_700_000_100_250_000, 100_250, 100.3) == pytest.approx(UNIX_2023, abs=1e-6)
    assert unix_at_boot_s(0, 100_250, 100.3) is None              # no GPS time on the vehicle yet
    assert unix_at_boot_s(None, None, 100.3) is None              # no SYSTEM_TIME yet
    # a SYSTEM_TIME from before an autopilot restart: its time_boot_ms is ahead of the vehicle clock
    assert unix_at_boot_s(1_700_000_100_250_000, 100_250, 5.0) is None
    assert unix_at_boot_s(1_700_000_100_250_000, 100_250, 99.5) is not None   # 0.75 s: telemetry ahead of it


# ====================================================================== the offset estimate, by hand
def test_constant_offset_is_the_fastest_delay():
    """Stamps 995 s ahead of the arrival clock, delays alternating 50 and 80 ms: every scan is
    placed at its capture + 50 ms (the lower envelope), the late ones included."""
    est = StampOffset()
    for k in range(60):
        capture = 5.0 + 0.1 * k
        est.add(1000.0 + 0.1 * k, capture + (0.05 if k % 2 == 0 else 0.08))
    assert est.skew == pytest.approx(0.0, abs=1e-12)
    assert est.place(1000.0 + 0.1 * 59) == pytest.approx(5.0 + 5.9 + 0.05, abs=1e-9)   # a late one: 30 ms earlier
    assert est.place(1000.0 + 0.1 * 58) == pytest.approx(5.0 + 5.8 + 0.05, abs=1e-9)
    assert est.resets == 0


def test_a_drifting_clock_is_followed_by_its_rate():
    """A radar clock 5 ms/s fast (stamp = 500 + 1.005·capture), delay 30 ms: the envelope's
    slope is −0.005/1.005 and a scan 2 s later is placed at its capture + 30 ms. Without the
    drift rate it would be placed 2 s × 5 ms/s = 10 ms late."""
    est = StampOffset()
    for k in range(101):                                           # 10 s at 10 Hz
        capture = 0.1 * k
        est.add(500.0 + 1.005 * capture, capture + 0.03)
    assert est.skew == pytest.approx(-0.005 / 1.005, rel=1e-6)
    later = 500.0 + 1.005 * 12.0
    assert est.place(later) == pytest.approx(12.0 + 0.03, abs=1e-6)
    newest_offset_alone = later + (10.0 + 0.03 - (500.0 + 1.005 * 10.0))
    assert newest_offset_alone == pytest.approx(12.04, abs=1e-9)   # 10 ms late


def test_too_short_a_span_has_no_drift_rate():
    est = StampOffset()
    for k in range(30):                                            # 2.9 s of stamps
        est.add(100.0 + 1.005 * 0.1 * k, 0.1 * k + 0.03)
    assert est.skew == 0.0


def test_a_radar_clock_restart_starts_a_new_estimate():
    """The radar's clock goes back from ~1010 s to 0.5 s (it restarted; RadarSubscriber keeps such
    a scan as a new epoch): the estimate restarts; the first scan after is placed at its arrival,
    the next ones at the new envelope, never at the old offset (1009.5 s away)."""
    est = StampOffset()
    for k in range(101):
        est.add(1000.0 + 0.1 * k, 20.0 + 0.1 * k + 0.04)           # offset −980 + 40 ms
    est.add(0.5, 30.2 + 0.06)
    assert est.resets == 1 and len(est.samples) == 1
    assert est.place(0.5) == pytest.approx(30.26, abs=1e-9)        # the arrival itself
    est.add(0.6, 30.3 + 0.04)
    assert est.place(0.6) == pytest.approx(30.34, abs=1e-9)
    assert est.place(0.5) == pytest.approx(30.24, abs=1e-9)        # the 60 ms one re-read at the 40 ms envelope


@pytest.mark.parametrize("step_s", [+30.0, -1.5])
def test_a_stepped_radar_clock_restarts_the_estimate(step_s):
    """A clock stepped forward 30 s (NTP) or back 1.5 s: an offset JUMP_S away from the estimate
    restarts it, so no scan is placed 30 s in the future or 1.5 s in the past of its arrival."""
    est = StampOffset()
    for k in range(50):
        est.add(200.0 + 0.1 * k, 0.1 * k + 0.05)
    stamp = 200.0 + 5.0 + step_s if step_s > 0 else 200.0 + 4.9 + 0.05   # back: still later than the last stamp…
    arrival = 5.0 + 0.05 + (0.0 if step_s > 0 else -step_s)                # …but 1.5 s later than it should arrive
    est.add(stamp, arrival)
    assert est.resets == 1
    assert est.place(stamp) == pytest.approx(arrival, abs=1e-9)


def test_repeated_and_non_finite_stamps_are_ignored():
    est = StampOffset()
    est.add(10.0, 1.0)
    est.add(10.0, 5.0)                                             # the same scan read again, later
    est.add(float("nan"), 2.0)
    est.add(11.0, float("inf"))
    assert list(est.samples) == [(10.0, 1.0 - 10.0)] and est.resets == 0


# ====================================================================== 10 minutes of drift
def _drifting_radar(seed, drift, hz, d0, jitter, duration_s, base):
    """(capture, stamp, arrival, delay) of a radar clock running ``1 + drift`` times the vehicle's."""
    rnd = random.Random(seed)
    for k in range(int(duration_s * hz)):
        capture = k / hz + rnd.uniform(-0.2, 0.2) / hz
        delay = d0 + rnd.uniform(0.0, jitter)
        yield capture, base + capture * (1.0 + drift), capture + delay, delay


def _errors(est, scans, window_s=WINDOW_S):
    """Per scan: capture, placed − capture − d0 where d0 is the smallest delay possible,
    placed − capture − d_w (d_w: the fastest delay among the scans in the window) and placed − arrival."""
    out, recent = [], deque()
    for capture, stamp, arrival, delay in scans:
        est.add(stamp, arrival)
        placed = est.place(stamp)
        recent.append((arrival, delay))
        while recent[0][0] < arrival - window_s:
            recent.popleft()
        out.append((capture, placed - capture, placed - capture - min(d for _, d in recent), placed - arrival))
    return out


@pytest.mark.parametrize("drift", [+0.005, -0.005])
def test_a_radar_clock_drifting_5_ms_per_s_for_10_minutes(drift):
    """The brief's case: 10 Hz, Unix-time stamps, a clock 5 ms/s fast or slow (3 s in 10 min),
    delays 20–70 ms. Measured bound: within 5 ms of capture + 20 ms once the 60 s window has
    filled; before that within the 50 ms delay spread + 25 ms (no drift rate for the first 4 s)."""
    est = StampOffset()
    errs = _errors(est, _drifting_radar(7, drift, 10.0, 0.020, 0.050, 600.0, UNIX_2023))
    settled = [e - 0.020 for c, e, _, _ in errs if c > WINDOW_S]
    early = [e - 0.020 for c, e, _, _ in errs if c <= WINDOW_S]
    assert max(abs(e) for e in settled) <= 0.005, max(abs(e) for e in settled)
    assert max(abs(e) for e in early) <= 0.050 + 0.025
    assert max(a for _, _, _, a in errs) <= 1e-6                  # never after its arrival
    assert est.skew == pytest.approx(-drift / (1 + drift), abs=2e-4)
    assert est.resets == 0
    # arrival alone would err by the delay spread, and the newest offset alone by the drift
    # across a scan whenever the fastest scan is old: the estimate is the better of both
    assert max(abs(e) for e in settled) < 0.050


@settings(max_examples=12, deadline=None)
@given(drift=st.floats(-0.005, 0.005), hz=st.sampled_from([2.0, 5.0, 10.0, 20.0]), d0=st.floats(0.0, 0.5),
       jitter=st.floats(0.0, 0.05), base=st.sampled_from([0.0, 1000.0, UNIX_2023]), seed=st.integers(0, 10**6))
def test_property_drift_is_followed_within_the_bound(drift, hz, d0, jitter, base, seed):
    """Any drift up to ±5 ms/s, 2–20 Hz, delays d0…d0+50 ms: never placed after arrival (2 ms,
    the merge of scans closer than 0.1 s), never earlier than capture + d0 − 25 ms, and within
    15 ms of capture + d0 once the window has filled."""
    est = StampOffset()
    errs = _errors(est, _drifting_radar(seed, drift, hz, d0, jitter, 90.0, base))
    tol = 1e-6 * max(1.0, base / 1e9)                                    # float resolution at Unix times
    assert max(a for _, _, _, a in errs) <= MAX_SKEW * MIN_SPACING_S + tol
    assert min(e - d0 for _, e, _, _ in errs) >= -0.025 - tol
    assert max(abs(e - d0) for c, e, _, _ in errs if c > WINDOW_S) <= 0.015
    assert est.resets == 0


@settings(max_examples=20, deadline=None)
@given(back_s=st.floats(2.5, 1e6), hz=st.sampled_from([2.0, 10.0]), seed=st.integers(0, 10**6))
def test_property_a_restarted_radar_clock_is_followed_again(back_s, hz, seed):
    """A clock that restarts (back by more than RadarSubscriber's 2 s): after the restart every
    scan is placed within its delay spread of its capture + 20 ms, as if the old epoch never was."""
    est = StampOffset()
    first = list(_drifting_radar(seed, 0.003, hz, 0.02, 0.03, 20.0, 5000.0 + back_s))
    _errors(est, first)
    restart = [(c + 20.0, s, a + 20.0, d)                           # stamps from 5000 s again
               for c, s, a, d in _drifting_radar(seed + 1, 0.003, hz, 0.02, 0.03, 20.0, 5000.0)]
    errs = _errors(est, restart)
    assert est.resets == 1
    assert all(-0.025 <= e - 0.02 <= 0.03 + 1e-6 for _, e, _, _ in errs)


# ====================================================================== which relation
def test_a_stamp_on_the_vehicle_clock_is_used_as_it_is():
    rc = RadarClock()
    p = rc.place(99.93, arrival_s=99.97, now_s=100.0)
    assert p == (99.93, VEHICLE, True)
    assert rc.place(100.03, arrival_s=100.07, now_s=100.1) == (100.03, VEHICLE, False)
    # after an autopilot restart the mission clock runs 400 s ahead of the vehicle clock
    assert rc.place(2.5, arrival_s=402.55, now_s=402.6, vt_offset_s=400.0).t_s == pytest.approx(402.5)
    # ahead of the tick (the runtime's view of the vehicle clock lags it): placed at the tick, age 0
    assert rc.place(100.5, arrival_s=100.1, now_s=100.2).t_s == 100.2


def test_a_unix_stamp_goes_through_system_time_when_it_agrees():
    """The vehicle booted at Unix 1.7e9 (SYSTEM_TIME); a scan stamped Unix 1.7e9 + 250 is at vehicle time 250."""
    rc = RadarClock()
    p = rc.place(UNIX_2023 + 250.0, arrival_s=250.04, now_s=250.1, unix_at_boot=UNIX_2023)
    assert p.relation == SYSTEM_TIME and p.t_s == pytest.approx(250.0, abs=1e-6)


@pytest.mark.parametrize("radar_clock_error_s, why", [(-5.0, "5 s behind: older than its arrival by > 1 s"),
                                                      (+3.0, "3 s ahead: after the tick by > 1 s")])
def test_system_time_that_disagrees_gives_way_to_the_estimate(radar_clock_error_s, why):
    rc = RadarClock()
    for k in range(40):
        capture = 240.0 + 0.25 * k
        p = rc.place(UNIX_2023 + capture + radar_clock_error_s, arrival_s=capture + 0.04, now_s=capture + 0.1,
                     unix_at_boot=UNIX_2023)
        assert p.relation == ESTIMATED, why
        assert p.t_s == pytest.approx(capture + 0.04, abs=1e-5)   # every delay 40 ms: the envelope is the arrival


def test_without_gps_time_a_unix_stamp_is_placed_by_the_estimate():
    rc = RadarClock()
    delays = [0.09, 0.03, 0.06]
    placed = [rc.place(UNIX_2023 + 10.0 + 0.1 * k, 10.0 + 0.1 * k + d, 10.2 + 0.1 * k,
                       unix_at_boot=unix_at_boot_s(0, 10_000, 10.0)) for k, d in enumerate(delays)]
    assert [p.relation for p in placed] == [ESTIMATED] * 3 and [p.changed for p in placed] == [True, False, False]
    assert placed[0].t_s == pytest.approx(10.09, abs=1e-6)         # only its own arrival known
    assert placed[2].t_s == pytest.approx(10.2 + 0.03, abs=1e-6)   # the 30 ms envelope since the second


def test_a_change_of_relation_is_flagged_once():
    rc = RadarClock()
    assert rc.place(UNIX_2023 + 5.0, 5.05, 5.1).changed                              # estimate
    assert rc.place(UNIX_2023 + 5.1, 5.15, 5.2, unix_at_boot=UNIX_2023).changed      # GPS time arrived
    assert not rc.place(UNIX_2023 + 5.2, 5.25, 5.3, unix_at_boot=UNIX_2023).changed
    assert rc.relation == SYSTEM_TIME


# ====================================================================== the runner's _scan
class _Radar:
    def __init__(self):
        self.item = None

    def latest(self):
        return self.item


def _runner_like(time_unix_usec=0, boot_ms=None, boot_s=None):
    """Just what MissionRunner._scan reads and writes."""
    events = []
    ns = types.SimpleNamespace(
        radar=_Radar(), _last_scan_wall=None, clock_rate=types.SimpleNamespace(rate=1.0), radar_clock=RadarClock(),
        link=types.SimpleNamespace(telemetry=types.SimpleNamespace(time_unix_usec=time_unix_usec,
                                                                   system_time_boot_ms=boot_ms, boot_s=boot_s)),
        vt_offset_s=0.0, scan_stamp_s=None, scan_used=None, scan_age_wall_ms=None,
        event=lambda t, text: events.append((t, text)), _pose_at=lambda t: None)
    return ns, events


def _scan(stamp):
    return Scan(stamp_s=stamp, angles_rad=np.arange(4) * np.pi / 2, ranges_m=np.full(4, 50.0), range_max_m=50.0,
                frame_id="radar")


def test_runner_scan_uses_system_time_from_the_telemetry_and_logs_the_relation(monkeypatch):
    import runtime.runner as runner_mod
    wall = [1000.0]
    monkeypatch.setattr(runner_mod.time, "monotonic", lambda: wall[0])
    # SYSTEM_TIME: Unix 1.7e9 + 300 at boot 300 s → the vehicle booted at Unix 1.7e9
    ns, events = _runner_like(int((UNIX_2023 + 300.0) * 1e6), 300_000, 300.2)
    ns.radar.item = (_scan(UNIX_2023 + 300.1), 999.95)           # arrived 50 ms ago
    out = MissionRunner._scan(ns, 300.2)
    assert out.stamp_s == pytest.approx(300.1, abs=1e-6)
    assert ns.scan_stamp_s == UNIX_2023 + 300.1 and ns.scan_age_wall_ms == pytest.approx(50.0)
    assert len(events) == 1 and events[0][1].startswith("radar stamps: SYSTEM_TIME")
    MissionRunner._scan(ns, 300.25)                                # the same relation: nothing logged
    assert len(events) == 1
    # the vehicle loses GPS time (time_unix_usec 0): the estimate takes over, and it is logged
    ns.link.telemetry.time_unix_usec = 0
    ns.radar.item = (_scan(UNIX_2023 + 300.2), 999.99)
    out = MissionRunner._scan(ns, 300.25)
    assert events[-1][1].startswith("radar stamps: estimated offset")
    assert out.stamp_s == pytest.approx(300.25 - 0.01, abs=1e-6)   # its arrival: the fastest so far


def test_runner_scan_places_a_world_simulator_scan_by_its_stamp(monkeypatch):
    import runtime.runner as runner_mod
    monkeypatch.setattr(runner_mod.time, "monotonic", lambda: 50.0)
    ns, events = _runner_like()
    ns.radar.item = (_scan(41.93), 49.98)
    assert MissionRunner._scan(ns, 42.0).stamp_s == 41.93
    assert events[0][1].startswith("radar stamps: vehicle clock")
