"""runtime.manoeuvre against the mock autopilot over real sockets.

The mock (``python -m sitl.mock_autopilot``) runs in its own process at ``--speedup 4``,
so it can be frozen with SIGSTOP; the manoeuvre flies through a real
:class:`runtime.link.VehicleLink`. Every RC override the link sends is recorded, so the
tests can check what was left in force.
"""

import math
import os
import signal
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from runtime.children import stop_process
from runtime.embedded import free_port
from runtime.link import ARDUROVER_MODES, VehicleLink
from runtime.manoeuvre import ManoeuvreError, Sample, run_manoeuvre, step_schedule, zigzag

HOME = (22.25, 113.53)
MAV = mavutil.mavlink


def start_mock(*extra):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{port}",
                             "--speedup", "4", *extra], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = VehicleLink(f"udpin:127.0.0.1:{port}")
    sent = []
    send_rc = link.send_rc

    def recording_send_rc(steering, throttle):
        sent.append((steering, throttle))
        return send_rc(steering, throttle)
    link.send_rc = recording_send_rc
    link.wait_heartbeat(15)
    link.wait_position(15)
    link.set_mode(ARDUROVER_MODES["MANUAL"])
    link.arm(15)
    return proc, link, sent


def stop_mock(proc, link):
    link.close()
    stop_process(proc, timeout_s=10.0)


@pytest.fixture(scope="module")
def mock():
    proc, link, sent = start_mock()
    try:
        yield link, sent
    finally:
        stop_mock(proc, link)


def heading_change(samples, i, base):
    return math.remainder(samples[i].heading_rad - base, 2 * math.pi)


# ------------------------------------------------------------------ step schedule
def test_step_schedule_turns_the_commanded_way_and_ends_neutral(mock):
    link, sent = mock
    seen = []
    samples = run_manoeuvre(link, step_schedule([(0.0, 0.3, 2.0), (0.6, 0.3, 3.0), (-0.6, 0.3, 3.0)]), HOME,
                            max_duration_s=20.0, on_sample=seen.append)
    assert seen == samples
    t = [s.t_s for s in samples]
    assert 7.5 < t[-1] - t[0] < 8.5
    assert all(b > a for a, b in zip(t, t[1:]))                      # vehicle clock, increasing
    assert len(samples) > 0.8 * 25 * 8                                # ~25 Hz of vehicle time
    right = [s for s in samples if s.steering == 0.6 and s.t_s > t[0] + 3.5]
    left = [s for s in samples if s.steering == -0.6 and s.t_s > t[0] + 6.5]
    assert right and left
    # ArduRover steering + turns right: clockwise, a negative ENU yaw rate, heading decreasing
    assert all(s.yaw_rate_rps < -0.05 for s in right)
    assert all(s.yaw_rate_rps > 0.05 for s in left)
    assert math.remainder(right[-1].heading_rad - right[0].heading_rad, 2 * math.pi) < -0.1
    assert all(s.speed_mps > 0.2 for s in right + left) and all(s.throttle == 0.3 for s in right + left)
    assert sent[-1] == (0.0, 0.0)                                     # neutral at the end


def test_zigzag_switches_at_the_commanded_headings(mock):
    link, sent = mock
    switch = math.radians(20.0)
    samples = run_manoeuvre(link, zigzag(0.5, switch, 0.3, n_switches=3, settle_s=2.0), HOME, max_duration_s=60.0)
    steer = [s.steering for s in samples]
    first = next(i for i, v in enumerate(steer) if v != 0.0)
    assert steer[first] == 0.5 and all(v == 0.0 for v in steer[:first])
    assert samples[first - 1].t_s - samples[0].t_s >= 2.0 - 1e-6      # settled straight first
    base = samples[first - 1].heading_rad                            # the course when the rudder went over
    switches = [i for i in range(first + 1, len(steer)) if steer[i] != steer[i - 1]]
    assert len(switches) == 3
    for k, i in enumerate(switches):
        side = 1.0 if k % 2 == 0 else -1.0                           # first leg to starboard (heading falls)
        assert steer[i] == -steer[i - 1] == -0.5 * side
        # the controller switched on sample i-1: the heading had just passed the switch heading
        assert -side * heading_change(samples, i - 1, base) >= switch
        assert -side * heading_change(samples, i - 2, base) < switch
    # done when the heading reaches the switching heading after the last switch
    last_side = -1.0 if len(switches) % 2 else 1.0
    assert -last_side * heading_change(samples, len(samples) - 1, base) >= switch
    assert sent[-1] == (0.0, 0.0)


# ------------------------------------------------------------------ refusals and safety
def test_not_in_manual_is_refused_at_once(mock):
    link, sent = mock
    link.set_mode(ARDUROVER_MODES["HOLD"])
    try:
        t0 = time.monotonic()
        with pytest.raises(ManoeuvreError, match="not MANUAL"):
            run_manoeuvre(link, step_schedule([(1.0, 0.5, 5.0)]), HOME, max_duration_s=10.0)
        assert time.monotonic() - t0 < 2.0
        assert sent[-1] == (0.0, 0.0)
    finally:
        link.set_mode(ARDUROVER_MODES["MANUAL"])


def test_timeout_and_keyboard_interrupt_leave_neutral(mock):
    link, sent = mock
    with pytest.raises(ManoeuvreError, match="not done") as err:
        run_manoeuvre(link, step_schedule([(1.0, 0.4, 30.0)]), HOME, max_duration_s=1.0)
    assert err.value.samples and all(s.t_s - err.value.samples[0].t_s <= 1.1 for s in err.value.samples)
    assert sent[-1] == (0.0, 0.0)

    def interrupted(sample: Sample):
        if sample.t_s - interrupted.t0.setdefault("t", sample.t_s) > 0.5:
            raise KeyboardInterrupt
        return -1.0, 0.5
    interrupted.t0 = {}
    with pytest.raises(KeyboardInterrupt):
        run_manoeuvre(link, interrupted, HOME, max_duration_s=10.0)
    assert (-1.0, 0.5) in sent[-10:] and sent[-1] == (0.0, 0.0)


def test_frozen_vehicle_raises_within_a_bounded_time_and_leaves_neutral():
    proc, link, sent = start_mock()
    try:
        frozen_at = []

        def freeze(sample):
            if not frozen_at and len(freeze.seen) > 25:
                os.kill(proc.pid, signal.SIGSTOP)
                frozen_at.append(time.monotonic())
            freeze.seen.append(sample)
        freeze.seen = []
        try:
            with pytest.raises(ManoeuvreError, match="no telemetry"):
                run_manoeuvre(link, step_schedule([(1.0, 0.5, 120.0)]), HOME, max_duration_s=200.0,
                              on_sample=freeze)
            waited = time.monotonic() - frozen_at[0]
            assert 1.5 < waited < 3.5                    # 2 s of silence, then out
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        assert sent[-1] == (0.0, 0.0) and (1.0, 0.5) in sent
        # the thawed vehicle reads the queued overrides: the last one in force is neutral
        link.conn.mav.request_data_stream_send(link.target_system, link.target_component,
                                               MAV.MAV_DATA_STREAM_RC_CHANNELS, 10, 1)
        deadline, neutral = time.monotonic() + 5.0, 0
        while time.monotonic() < deadline and neutral < 5:
            msg = link.conn.recv_match(type="RC_CHANNELS", blocking=True, timeout=0.5)
            if msg is None:
                continue
            neutral = neutral + 1 if (msg.chan1_raw, msg.chan3_raw) == (1500, 1500) else 0
        assert neutral >= 5, "the vehicle did not settle on neutral overrides"
    finally:
        stop_mock(proc, link)
