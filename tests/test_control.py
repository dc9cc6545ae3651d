"""The control step (runtime/control.py) on synthetic poses and scans: the blind rule, the
non-finite guard, the keep-out over whichever module steers, the rudder filter, and the
mission-complete outcome kept apart from safety stops. No sockets, no policy files."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.control import RADAR_STALE_S, ControlConfig, ControlStep, Outcome
from runtime.conventions import RUDDER_LIMIT_RAD
from runtime.decide import BoatState, MissionPlan, RadarScan


class FixedPolicy:
    """A policy stand-in with a fixed rudder; counts its calls."""

    control_period_s = 0.2
    image_size_px = 64

    def __init__(self, rudder):
        self.rudder, self.calls = rudder, 0

    def run(self, feeds):
        self.calls += 1
        return np.array([[self.rudder]], np.float32)


def policies(rudder=0.25):
    p = FixedPolicy(rudder)
    return {"goal": p, "circle": p, "avoid": p}


def clear_scan(t_s):
    return RadarScan(t_s, np.full(360, 10.0), np.arange(360) * 2 * math.pi / 360)


def north(t_s, x=0.0, y=0.0, speed=2.0):
    return BoatState(t_s, x, y, math.pi / 2, 0.0, speed, 0.0)


FAR = MissionPlan.of([(0.0, 200.0)], (0.0, 0.0))
"""A buoy far to the north: the circle policy flies towards it; nothing for the keep-out."""


def test_a_fresh_scan_runs_the_module_at_cruise_and_a_stale_one_makes_the_boat_blind():
    step = ControlStep(FAR, policies(0.25))
    act = step(0.0, north(0.0), clear_scan(0.0))
    assert act.outcome is Outcome.RUNNING and act.module == "circle"
    assert act.rudder_rad == pytest.approx(0.25) and act.throttle == 1.0
    act = step(0.2 + RADAR_STALE_S, north(0.2 + RADAR_STALE_S), clear_scan(0.2))    # exactly 1 s old: still fresh
    assert act.outcome is Outcome.RUNNING
    act = step(1.4, north(1.4), clear_scan(0.2))                                    # 1.2 s old: stale
    assert act.outcome is Outcome.SAFETY_STOP and act.module == "blind" and act.stop_reason == "radar stale"
    assert act.throttle == 0.0 and act.rudder_rad == 0.0 and act.decision is None
    assert any("radar stale" in e for e in act.events)
    assert step(1.6, north(1.6), None).events == ()                                 # said once
    act = step(1.8, north(1.8), clear_scan(1.8))
    assert act.outcome is Outcome.RUNNING and "radar back: resuming" in act.events


def test_no_position_is_a_safety_stop_with_rudder_and_throttle_neutral():
    act = ControlStep(FAR, policies())(0.0, None, clear_scan(0.0))
    assert act.outcome is Outcome.SAFETY_STOP and act.stop_reason == "no valid position"
    assert (act.rudder_rad, act.throttle) == (0.0, 0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_policy_output_gives_rudder_amidships_and_a_fault(bad):
    act = ControlStep(FAR, policies(bad))(0.0, north(0.0), clear_scan(0.0))
    assert act.outcome is Outcome.RUNNING and act.rudder_rad == 0.0 and act.throttle == 1.0
    assert act.fault == f"circle policy returned {float(np.float32(bad))}"
    assert "fault: non-finite circle output, rudder amidships" in act.events


def test_the_keep_out_overrules_the_module_and_the_policy_is_not_run():
    # heading north at 2 m/s, a buoy 4 m ahead and 1 m to starboard (east): the course passes
    # its centre 1 m abeam < 2.8 m within 6 m, so full rudder to port (+), away from it
    plan = MissionPlan.of([(1.0, 4.0), (0.0, 200.0)], (0.0, 0.0))
    pol = policies(-0.3)
    step = ControlStep(plan, pol, config=ControlConfig(steering_lag_s=0.0))
    step.decide.state.buoy_index = 1          # B1 done: the target is the far buoy, B1 only a known buoy
    act = step(0.0, north(0.0), clear_scan(0.0))
    assert act.outcome is Outcome.RUNNING and act.keep_out_buoy == 0
    assert act.rudder_rad == RUDDER_LIMIT_RAD and pol["circle"].calls == 0


def test_the_keep_out_acts_on_blind_ticks_too():
    plan = MissionPlan.of([(-1.0, 4.0), (0.0, 200.0)], (0.0, 0.0))   # 1 m to port: turn to starboard
    step = ControlStep(plan, policies(), config=ControlConfig(steering_lag_s=0.0))
    step.decide.state.buoy_index = 1
    act = step(5.0, north(5.0), None)
    assert act.module == "blind" and act.outcome is Outcome.SAFETY_STOP and act.throttle == 0.0
    assert act.keep_out_buoy == 0 and act.rudder_rad == -RUDDER_LIMIT_RAD
    assert any("keep-out: the blind course runs into buoy B1" in e for e in act.events)


def test_the_rudder_filter_is_a_first_order_lag_at_the_control_period():
    step = ControlStep(FAR, policies(0.5), config=ControlConfig(period_s=0.2, rudder_filter_s=0.6))
    alpha = 1.0 - math.exp(-0.2 / 0.6)                     # exact discretisation, by hand
    first = step(0.0, north(0.0), clear_scan(0.0)).rudder_rad
    second = step(0.2, north(0.2), clear_scan(0.2)).rudder_rad
    assert first == pytest.approx(alpha * 0.5)
    assert second == pytest.approx(first + alpha * (0.5 - first))


def test_a_stop_puts_the_rudder_amidships_at_once_and_the_filter_starts_again_from_there():
    step = ControlStep(FAR, policies(0.5), config=ControlConfig(period_s=0.2, rudder_filter_s=0.6))
    alpha = 1.0 - math.exp(-0.2 / 0.6)
    for k in range(10):                                   # the filtered rudder builds up to near 0.5
        held = step(0.2 * k, north(0.2 * k), clear_scan(0.2 * k)).rudder_rad
    assert held > 0.4
    assert step(2.0, None, clear_scan(2.0)).rudder_rad == 0.0                      # no position
    assert step(2.2, north(2.2), clear_scan(2.2)).rudder_rad == pytest.approx(alpha * 0.5)
    assert step(3.6, north(3.6), clear_scan(2.2)).rudder_rad == 0.0                # blind
    assert step(3.8, north(3.8), clear_scan(3.8)).rudder_rad == pytest.approx(alpha * 0.5)


def test_without_a_profile_the_filter_is_the_interim_one_until_the_steering_is_identified():
    from runtime.vehicle import INTERIM_RUDDER_FILTER_S
    step = ControlStep(FAR, policies(0.5), config=ControlConfig(period_s=0.2, identify_steering=True))
    assert step.cfg.rudder_filter_s == INTERIM_RUDDER_FILTER_S
    alpha = 1.0 - math.exp(-0.2 / INTERIM_RUDDER_FILTER_S)
    assert step(0.0, north(0.0), clear_scan(0.0)).rudder_rad == pytest.approx(alpha * 0.5)


def test_the_keep_out_allows_for_the_steering_lag_plus_the_rudder_filter():
    step = ControlStep(FAR, policies(), config=ControlConfig(rudder_filter_s=0.6, steering_lag_s=0.25))
    assert step.decide.cfg.keep_out_lag_s == pytest.approx(0.85)


def test_home_reached_is_mission_complete_but_not_while_the_radar_is_stale():
    plan = MissionPlan.of(np.zeros((0, 2)), (0.0, 10.0))      # no buoys: straight home
    step = ControlStep(plan, policies())
    assert step(0.0, north(0.0, y=0.0), clear_scan(0.0)).outcome is Outcome.RUNNING
    at_home = north(5.0, y=9.8)
    act = step(5.0, at_home, clear_scan(3.0))                  # home, but blind: a safety stop
    assert act.outcome is Outcome.SAFETY_STOP
    act = step(5.2, north(5.2, y=9.8), clear_scan(5.2))
    assert act.outcome is Outcome.COMPLETE and act.decision.mission_complete
    assert act.throttle == 0.0 and act.stop_reason is None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["fresh", "stale", "none", "no position"]),
                          st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)), min_size=1, max_size=25))
def test_a_safety_stop_never_reads_as_mission_complete(ticks):
    """Whatever the radar and position do, an outcome is COMPLETE only with home reached
    (within E_g = 0.5 m of it, here 100 m away from every pose drawn) — never on a stop. The
    boat wanders by up to 0.2 m a tick each way (a track it could fly: no position jump)."""
    step = ControlStep(MissionPlan.of(np.zeros((0, 2)), (100.0, 100.0)), policies())
    x, y = 0.0, 0.0
    for k, (kind, dx, dy) in enumerate(ticks):
        t, x, y = 0.2 * k, x + dx, y + dy
        scan = {"fresh": clear_scan(t), "stale": clear_scan(t - 5.0), "none": None, "no position": clear_scan(t)}[kind]
        act = step(t, None if kind == "no position" else north(t, x, y, speed=0.0), scan)
        assert act.outcome is not Outcome.COMPLETE
        assert (act.outcome is Outcome.SAFETY_STOP) == (kind != "fresh")
        if act.outcome is Outcome.SAFETY_STOP:
            assert act.throttle == 0.0 and act.stop_reason
