"""The time left in the progress lines (runtime/mission_eta.py): the plan's path by hand."""

import math

import pytest

from runtime.decide import MissionPlan
from runtime.mission_eta import clock_text, remaining_path_m, remaining_time_s

TWO = MissionPlan.of([(0.0, 25.0), (0.0, 60.0)], (0.0, 0.0), orbit_radius_m=5.0)


def test_the_whole_mission_from_home():
    # 20 m to B1's ring, its orbit 10π, ring to ring 35 − 10 = 25 m, B2's orbit 10π, 60 − 5 = 55 m home
    assert remaining_path_m(TWO, "circle", 0, 0.0, (0.0, 0.0)) == pytest.approx(20 + 10 * math.pi + 25 + 10 * math.pi + 55)


def test_half_way_round_the_last_buoy_and_on_the_way_home():
    on_ring = (5.0, 60.0)
    assert remaining_path_m(TWO, "circle", 1, -math.pi, on_ring) == pytest.approx(5 * math.pi + 55)
    assert remaining_path_m(TWO, "home", 1, 0.0, (3.0, 4.0)) == pytest.approx(5.0)
    assert remaining_path_m(TWO, "done", 1, 0.0, (3.0, 4.0)) == 0.0


def test_laps_and_a_boat_inside_the_ring():
    two_laps = MissionPlan.of([(0.0, 25.0)], (0.0, 0.0), orbit_radius_m=5.0, laps=2)
    # inside the ring: nothing to the ring; 4π·5 − 1 rad·5 of arc; 25 − 5 = 20 m home
    assert remaining_path_m(two_laps, "circle", 0, 1.0, (0.0, 24.0)) == pytest.approx(20 * math.pi - 5 + 20)


def test_time_and_its_text():
    assert remaining_time_s(100.0, 2.0) == 50.0
    assert remaining_time_s(100.0, 0.0) == 200.0          # a boat not making way: at 0.5 m/s, not forever
    assert (clock_text(42.4), clock_text(65), clock_text(-3)) == ("42 s", "1 min 05 s", "0 s")
