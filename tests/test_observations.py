"""Observation builders and the §3.4 local-frame transform, against hand-worked examples."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from runtime import observations as ob
from runtime.constants import ORBIT_TOLERANCE_M

PI = math.pi


def test_heading_error_hand_values():
    # moving east, goal due north → θ_e = 0 − π/2
    bearing, dist = ob.goal_bearing(0.0, 0.0, 0.0, 10.0)
    assert bearing == pytest.approx(PI / 2) and dist == pytest.approx(10.0)
    assert ob.heading_error(ob.course_over_ground(1.0, 0.0, 0.0), bearing) == pytest.approx(-PI / 2)
    # moving north-east towards a goal at (3, 3): on course
    bearing, dist = ob.goal_bearing(1.0, 1.0, 4.0, 4.0)
    assert ob.heading_error(ob.course_over_ground(1.0, 1.0, 0.0), bearing) == pytest.approx(0.0)
    assert dist == pytest.approx(math.sqrt(18))
    # goal behind: wrapped to -π
    bearing, _ = ob.goal_bearing(0.0, 0.0, -5.0, 0.0)
    assert ob.heading_error(0.0, bearing) == pytest.approx(-PI)


def test_course_uses_velocity_not_heading_and_falls_back_when_stopped():
    # heading north but drifting east: course is east
    assert ob.course_over_ground(2.0, 0.0, PI / 2) == pytest.approx(0.0)
    assert ob.course_over_ground(0.01, 0.0, PI / 2) == pytest.approx(PI / 2)


def orbit_positions(radius, n, direction=1.0, start=0.0, step=0.1):
    ang = start + direction * step * np.arange(n)
    return radius * np.cos(ang), radius * np.sin(ang)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_orbit_angle_accumulates_with_sign_of_direction(direction):
    xs, ys = orbit_positions(5.2, 11, direction)
    progress = ob.OrbitProgress()
    for x, y in zip(xs, ys):
        bearing, dist = ob.goal_bearing(x, y, 0.0, 0.0)
        total = progress.update(bearing, dist - 5.0)
    # 10 increments of 0.1 rad each; counter-clockwise positive, clockwise negative
    assert total == pytest.approx(direction * 1.0, abs=1e-12)


def test_orbit_angle_resets_outside_tolerance_and_restarts():
    total = ob.update_orbit_angle(1.5, 0.0, 0.1, d_e_m=ORBIT_TOLERANCE_M + 0.01)
    assert total == 0.0
    assert ob.update_orbit_angle(1.5, 0.0, 0.1, d_e_m=-ORBIT_TOLERANCE_M) == pytest.approx(1.6)
    # crossing the ±π seam adds the short way round
    assert ob.update_orbit_angle(0.0, PI - 0.05, -PI + 0.05, d_e_m=0.0) == pytest.approx(0.1)


def test_orbit_angle_vectorised():
    out = ob.update_orbit_angle(np.array([0.0, 1.0, 2.0]), np.zeros(3), np.full(3, -0.2), np.array([0.0, 0.4, 0.6]))
    np.testing.assert_allclose(out, [-0.2, 0.8, 0.0])


def test_observation_layouts():
    assert ob.circle_observation(0.1, -0.2, 0.3, 0.4).tolist() == pytest.approx([0.1, -0.2, 0.3, 0.4])
    assert ob.goal_observation(np.zeros(5), np.ones(5), np.zeros(5)).shape == (5, 3)


def test_local_frame_worked_example_reference_east():
    # reference at (10, 5) heading east; boat 2 m further east, heading east at 2 m/s
    m = ob.to_local_frame(12.0, 5.0, 0.0, 2.0, 0.0, 0.1, 10.0, 5.0, 0.0)
    np.testing.assert_allclose(m, [0.0, 2.0, PI / 2, 0.0, 2.0, 0.1], atol=1e-6)


def test_local_frame_worked_example_reference_west():
    # facing west the right hand is north: a boat 3 m west and 1 m north of the
    # reference is 3 m ahead (y') and 1 m to starboard (x' = +1)
    m = ob.to_local_frame(-3.0, 1.0, PI, -1.0, 0.0, -0.2, 0.0, 0.0, PI)
    np.testing.assert_allclose(m, [1.0, 3.0, PI / 2, 0.0, 1.0, -0.2], atol=1e-6)


def test_local_frame_is_identity_for_reference_north_at_origin():
    m = ob.to_local_frame(1.5, -2.0, 0.3, 0.7, -0.1, 0.05, 0.0, 0.0, PI / 2)
    np.testing.assert_allclose(m, [1.5, -2.0, 0.3, 0.7, -0.1, 0.05], atol=1e-6)


finite = st.floats(-500, 500, allow_nan=False)
angle = st.floats(-PI, PI - 1e-6)


@given(finite, finite, angle, finite, finite, finite, finite, finite, angle)
def test_local_frame_inverts(x, y, psi, vx, vy, r, xr, yr, tr):
    m = ob.to_local_frame(x, y, psi, vx, vy, r, xr, yr, tr)
    back = ob.from_local_frame(m.astype(float), xr, yr, tr)
    tol = 1e-3 * (1 + abs(x) + abs(y) + abs(xr) + abs(yr))  # float32 observation
    assert back[0] == pytest.approx(x, abs=tol) and back[1] == pytest.approx(y, abs=tol)
    assert abs(math.remainder(back[2] - psi, 2 * PI)) < 1e-5
    assert back[3] == pytest.approx(vx, abs=tol) and back[4] == pytest.approx(vy, abs=tol)
    # distances and speeds are preserved by the rotation
    assert math.hypot(m[0], m[1]) == pytest.approx(math.hypot(x - xr, y - yr), rel=1e-5, abs=1e-3)


# ------------------------------------------------------------ the orbit's radial trim
def test_the_radial_trim_integrates_the_cross_track_error_by_hand():
    progress = ob.OrbitProgress()
    # 0.1 m outside for 10 s at 5 Hz, time constant 5 s: 0.1 · 10 / 5 = 0.2 m (the first tick only
    # starts the clock)
    for k in range(51):
        trim = progress.update_trim(0.2 * k, 0.1, time_constant_s=5.0, limit_m=0.3, band_m=0.3, settled=True)
    assert trim == pytest.approx(0.2)
    # inside the orbit it integrates back down: 0.05 m inside for 4 s → 0.2 − 0.05·4/5 = 0.16 m
    for k in range(51, 71):
        trim = progress.update_trim(0.2 * k, -0.05, 5.0, 0.3, 0.3, True)
    assert trim == pytest.approx(0.16)


def test_the_radial_trim_clips_its_error_and_itself_and_holds_when_not_settled():
    progress = ob.OrbitProgress()
    progress.update_trim(0.0, 2.0, 5.0, 0.3, 0.3, True)
    # a 2 m error counts as the band's 0.3 m: one 0.2 s tick adds 0.3 · 0.2 / 5 = 0.012 m
    assert progress.update_trim(0.2, 2.0, 5.0, 0.3, 0.3, True) == pytest.approx(0.012)
    # not settled (an entry, an avoidance manoeuvre): the trim holds, whatever the error
    assert progress.update_trim(0.4, -1.0, 5.0, 0.3, 0.3, False) == pytest.approx(0.012)
    # and resumes from the tick after, not over the time it held: 0.012 + 0.1 · 0.2 / 5
    assert progress.update_trim(0.6, 0.1, 5.0, 0.3, 0.3, True) == pytest.approx(0.016)
    # a 30 s gap in the ticks counts as 1 s at most: + 0.3 · 1 / 5
    assert progress.update_trim(30.6, 0.5, 5.0, 0.3, 0.3, True) == pytest.approx(0.076)
    for k in range(200):   # never beyond ±limit
        trim = progress.update_trim(31.0 + k, 0.5, 5.0, 0.25, 0.3, True)
    assert trim == pytest.approx(0.25)
    off = ob.OrbitProgress()
    assert [off.update_trim(t, 0.4, 0.0, 0.3, 0.3, True) for t in (0.0, 0.2, 0.4)] == [0.0, 0.0, 0.0]
