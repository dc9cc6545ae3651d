"""Obstacle vessels and buoys (sitl/world.py)."""

import math

import numpy as np
import pytest

from sitl.world import Circles, buoys, obstacle_vessels


def test_obstacle_moves_at_constant_velocity():
    obs = obstacle_vessels(np.array([[[0.0, 10.0]]]), np.array([[math.pi]]), np.array([[1.5]]))
    later = obs.advanced(2.0)
    np.testing.assert_allclose(later.centers_xy[0, 0], [-3.0, 10.0], atol=1e-12)
    assert later.radii_m[0, 0] == pytest.approx(0.75)


def test_clearance_to_the_nearest_active_surface():
    c = buoys(np.array([[[3.0, 4.0], [10.0, 0.0]]]))            # 5 m and 10 m away, radius 0.8
    assert c.clearance_m(np.zeros((1, 2)))[0] == pytest.approx(5.0 - 0.8)
    c.active[0, 0] = False
    assert c.clearance_m(np.zeros((1, 2)))[0] == pytest.approx(10.0 - 0.8)
    assert Circles.empty(1, 3).clearance_m(np.zeros((1, 2)))[0] == math.inf


def test_concat_keeps_both_sets():
    a = buoys(np.zeros((2, 1, 2)))
    b = obstacle_vessels(np.ones((2, 2, 2)), np.zeros((2, 2)), np.ones((2, 2)))
    c = a.concat(b)
    assert c.centers_xy.shape == (2, 3, 2) and c.active.all()
    np.testing.assert_allclose(c.velocities_xy[:, 1:, 0], 1.0)


def test_collision_course_start_by_hand():
    from sitl.world import collision_course_start, encounter_course
    # own ship north at 2 m/s, head-on obstacle south at 1 m/s, 9 m away: dead ahead
    course = encounter_course("head_on", math.pi / 2)
    start = collision_course_start((0.0, 0.0), math.pi / 2, 2.0, course, 1.0, 9.0)
    np.testing.assert_allclose(start, [0.0, 9.0], atol=1e-12)
    # right-crossing at 2 m/s, own ship east at 2 m/s from (10, 5): relative motion (−2, −2)/… → start up-right
    course = encounter_course("right_crossing", 0.0)           # own heading east → obstacle heads north
    assert course == pytest.approx(math.pi / 2)
    start = collision_course_start((10.0, 5.0), 0.0, 2.0, course, 2.0, math.sqrt(8.0))
    np.testing.assert_allclose(start, [12.0, 3.0], atol=1e-12)  # from starboard (south of an east-bound ship)
    # miss distance: 1 m to the left of the relative track (moving south, left is east)
    start = collision_course_start((0.0, 0.0), math.pi / 2, 2.0, -math.pi / 2, 1.0, 9.0, miss_m=1.0)
    np.testing.assert_allclose(start, [1.0, 9.0], atol=1e-12)
