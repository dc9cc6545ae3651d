"""A position the boat could not have reached (runtime/position_check.py) and what the control
step does with it (runtime/control.py): hand-computed jumps, the kinematic bound as a property
of any track a boat can fly, and the coast-then-HOLD sequence."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.control import ControlStep, Outcome
from runtime.decide import BoatState, MissionPlan, RadarScan
from runtime.position_check import PositionCheck


def test_a_55_m_jump_is_refused_and_a_boat_that_coasts_back_is_trusted_again():
    c = PositionCheck(tolerance_m=3.0, max_accel_mps2=2.0, hold_after_s=5.0)
    assert c.update(0.0, 0.0, 0.0, 2.0, 0.0).trusted
    assert c.update(1.0, 2.5, 0.0, 2.0, 0.0).trusted            # 0.5 m off after 1 s: 4 m allowed
    v = c.update(1.2, 2.4, 55.0, 2.0, 0.0)                       # predicted (2.9, 0): 55.002 m off
    assert not v.trusted and v.event.startswith("position jump")
    assert v.jump_m == pytest.approx(math.hypot(0.5, 55.0) - (3.0 + 0.5 * 2.0 * 0.2 ** 2), abs=1e-9)
    # the glitch ends: the boat, coasting, is 1.5 m short of (2.5 + 2·2, 0) after 2 s (7 m allowed)
    v = c.update(3.0, 5.0, 0.0, 1.0, 0.0)
    assert v.trusted and v.event == "position consistent again after 1.8 s: steering on it again"


def test_a_jump_that_persists_asks_for_hold_once():
    c = PositionCheck(hold_after_s=5.0)
    c.update(0.0, 0.0, 0.0, 0.0, 0.0)
    verdicts = [(t, c.update(t, 60.0, 0.0, 0.0, 0.0)) for t in np.arange(0.2, 11.0, 0.2)]
    assert all(not v.trusted for _, v in verdicts)                # 60 m: past 3 + min(t², 5·t) until t = 11.4 s
    assert c.update(11.6, 60.0, 0.0, 0.0, 0.0).trusted            # at 5 m/s for 11.6 s it could be there
    holds = [round(t, 1) for t, v in verdicts if v.hold]
    assert holds == [5.2], holds                                  # first tick at least 5 s after the jump at 0.2 s


def test_after_the_horizon_or_a_reset_the_next_position_is_trusted():
    c = PositionCheck(horizon_s=30.0)
    c.update(0.0, 0.0, 0.0, 0.0, 0.0)
    assert not c.update(1.0, 500.0, 0.0, 0.0, 0.0).trusted
    assert c.update(31.0, 500.0, 0.0, 0.0, 0.0).trusted          # nothing trusted for 31 s: start again
    assert not c.update(31.2, 0.0, 0.0, 0.0, 0.0).trusted
    c.reset()
    assert c.update(31.4, 0.0, 0.0, 0.0, 0.0).trusted


accel = st.tuples(st.floats(-1.4, 1.4), st.floats(-1.4, 1.4))      # |a| ≤ 1.98 m/s²


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.02, 1.5), accel, st.floats(-0.7, 0.7), st.floats(-0.7, 0.7)),
                min_size=2, max_size=60),
       st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)))
def test_no_track_a_boat_can_fly_is_ever_a_jump(steps, v0):
    """Any track with |acceleration| ≤ 2 m/s², speed ≤ 5 m/s and position noise ≤ 0.7 m per axis
    a fix: the motion off the straight line is at most ½·a·Δt² and (5 + |v₀|)·Δt, and the noise
    difference at most 2·0.7·√2 = 1.98 m < 3 m."""
    c = PositionCheck(tolerance_m=3.0, max_accel_mps2=2.0)
    t, (x, y), (vx, vy) = 0.0, (0.0, 0.0), v0
    assert c.update(t, x, y, vx, vy).trusted
    for dt, (ax, ay), nx, ny in steps:
        x, y = x + vx * dt + 0.5 * ax * dt * dt, y + vy * dt + 0.5 * ay * dt * dt
        vx, vy, t = vx + ax * dt, vy + ay * dt, t + dt
        if math.hypot(vx, vy) > 5.0:
            return   # faster than a boat: no longer a track it can fly
        assert c.update(t, x + nx, y + ny, vx, vy).trusted, (t, x, y)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.04, 3.0), st.floats(0.0, 2 * math.pi), st.floats(0.1, 200.0))
def test_every_jump_past_the_bound_is_refused(dt, bearing, margin):
    c = PositionCheck(tolerance_m=3.0, max_accel_mps2=2.0)
    c.update(0.0, 0.0, 0.0, 1.5, 0.5)
    reach = 3.0 + min(0.5 * 2.0 * dt * dt, (5.0 + math.hypot(1.5, 0.5)) * dt) + margin
    px, py = 1.5 * dt + reach * math.cos(bearing), 0.5 * dt + reach * math.sin(bearing)
    v = c.update(dt, px, py, 1.5, 0.5)
    assert not v.trusted and v.jump_m == pytest.approx(margin, abs=1e-6)


class Straight:
    control_period_s, image_size_px = 0.2, 64

    def run(self, feeds):
        return np.array([[0.0]], np.float32)


def test_the_control_step_coasts_on_a_jump_and_asks_for_hold_when_it_lasts():
    step = ControlStep(MissionPlan.of([(0.0, 200.0)], (0.0, 0.0)), {m: Straight() for m in ("goal", "circle", "avoid")})
    scan = lambda t: RadarScan(t, np.full(360, 10.0), np.arange(360) * 2 * math.pi / 360)  # noqa: E731
    boat = lambda t, y: BoatState(t, 0.0, y, math.pi / 2, 0.0, 2.0, 0.0)                   # noqa: E731
    assert step(0.0, boat(0.0, 0.0), scan(0.0)).outcome is Outcome.RUNNING
    assert step(0.2, boat(0.2, 0.4), scan(0.2)).outcome is Outcome.RUNNING
    acts = [step(t, boat(t, 0.4 + 2.0 * (t - 0.2) + 55.0), scan(t)) for t in np.arange(0.4, 6.0, 0.2)]
    assert all(a.outcome is Outcome.SAFETY_STOP and a.module == "position jump" for a in acts)
    assert all(a.throttle == 0.0 and a.rudder_rad == 0.0 and a.stop_reason == "position jump" for a in acts)
    assert acts[0].events and acts[0].events[0].startswith("position jump")
    assert [round(t, 1) for t, a in zip(np.arange(0.4, 6.0, 0.2), acts) if a.request_hold] == [5.4]
