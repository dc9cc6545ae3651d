"""Standing off an orbit that traffic crosses (runtime/decide/stand_off.py): the geometry by hand,
and the scenario library's overtaken vessel crossing the orbit in closed loop (model figures)."""

import math

import numpy as np
import pytest

from runtime.decide import DecideConfig
from runtime.decide import stand_off as so
from runtime.tracking.tracker import TargetTrack


def track(x, y, vx, vy, status="confirmed", buoy_index=None, track_id="T1"):
    return TargetTrack(track_id, status, x, y, vx, vy, math.hypot(x, y), math.atan2(y, x), math.inf, math.inf,
                       5.0, 0.0, 0.3, buoy_index)


def test_the_distance_from_a_point_to_a_straight_track_over_a_horizon_by_hand():
    # from (−10, 3) east at 1 m/s: abeam of the origin at t = 10 s, 3 m off
    assert so.path_distance_m((0, 0), (-10, 3), (1, 0), 20.0) == pytest.approx(3.0)
    # a 5 s horizon ends at (−5, 3): √34
    assert so.path_distance_m((0, 0), (-10, 3), (1, 0), 5.0) == pytest.approx(math.sqrt(34))
    # opening: the present distance
    assert so.path_distance_m((0, 0), (-10, 3), (-1, 0), 20.0) == pytest.approx(math.sqrt(109))


def test_only_moving_confirmed_vessels_whose_track_meets_the_orbit_soon_are_crossing():
    cfg = DecideConfig()   # 20 s ahead, the orbit radius + 2 m
    through = track(-15, 1, 1, 0)                       # reaches 7 m of the centre in ~8 s
    wide = track(-15, 10, 1, 0, track_id="T2")          # passes 10 m off
    later = track(-40, 1, 1, 0, track_id="T3")          # 7 m of the centre only after 33 s
    slow = track(-8, 1, 0.2, 0, track_id="T4")          # a buoy's shadow, a vessel at rest
    tentative = track(-15, 1, 1, 0, status="tentative", track_id="T5")
    buoy = track(-15, 1, 1, 0, buoy_index=0, track_id="B1")
    got = so.crossing_tracks([through, wide, later, slow, tentative, buoy], (0.0, 0.0), 5.0, cfg)
    assert [t.track_id for t in got] == ["T1"]


def test_the_stand_off_point_is_where_the_boat_stops_if_that_is_clear_else_the_nearest_clear_ring_point():
    cfg = DecideConfig()   # clear: the safe CPA 4 m + 1 m from every crossing track
    crossing = [track(-20, 0, 1, 0)]                     # along y = 0, east, through the buoy
    # the boat 6 m south, east at 2 m/s: it comes to rest 3 m on, at (3, −6), 6 m off the track
    assert np.allclose(so.stand_off_point((0, -6), (2, 0), (0, 0), 5.0, crossing, cfg), (3, -6))
    # 4.5 m south: at rest at (3, −4.5), too close. Ring points on 7, 9 and 11 m every 15°: the
    # nearest with |y| ≥ 5 is on the 7 m ring at −60°, (3.50, −6.06), 1.64 m from (3, −4.5); but
    # within 3 m of where it comes to rest the boat stays there, so the point is the nearest
    # beyond: on the 9 m ring at −60°, (4.50, −7.79), 3.62 m off (the 7 m ring's −90° is 3.91 m)
    got = so.stand_off_point((0, -4.5), (2, 0), (0, 0), 5.0, crossing, cfg)
    assert np.allclose(got, (9 * math.cos(math.radians(-60)), 9 * math.sin(math.radians(-60))))


def test_the_stand_off_course_is_clear_only_when_it_opens_from_every_vessel():
    cfg = DecideConfig()
    vessel = [track(0, 5, 0, -1)]                         # 5 m north, coming south at 1 m/s
    assert so.course_is_clear((0, 0), (0, -10), 2.0, vessel, cfg)       # going south faster: opening
    assert not so.course_is_clear((0, 0), (0, 10), 2.0, vessel, cfg)    # towards it: CPA 0 in 1.7 s
    assert not so.course_is_clear((0, 0), (0, 1), 2.0, vessel, cfg)     # at rest there: it comes on
    assert so.course_is_clear((0, 0), (0, 10), 2.0, [track(8, 5, 0, 1)], cfg)   # 8 m abeam, opening
    # with the course over ground: a point 180° or 46° off it is not steered for, 28.6° off it is;
    # nor does the course matter for a point within the 3 m where the boat stops
    assert not so.course_is_clear((0, 0), (0, -10), 2.0, vessel, cfg, course_rad=math.pi / 2)
    assert not so.course_is_clear((0, 0), (0, -10), 2.0, vessel, cfg, course_rad=-math.pi / 2 + math.radians(46))
    assert so.course_is_clear((0, 0), (0, -10), 2.0, vessel, cfg, course_rad=-math.pi / 2 + 0.5)
    assert so.course_is_clear((0, 0), (0, 1), 2.0, [track(8, 5, 0, 1)], cfg, course_rad=math.pi)


@pytest.mark.slow
def test_an_overtaken_vessel_crossing_the_orbit_is_waited_for_off_the_orbit():
    """The library's overtaking case: the vessel the boat overtakes on its way holds its course
    across B1's orbit. The boat stands off until it has crossed, then inspects B1 (model figures)."""
    from runtime.policy import load_policies
    from sitl.closed_loop import fly
    from sitl.scenario_library import case_plan, case_traffic, get_case

    policies = load_policies()
    case = get_case("overtaking_hold")
    cfg = DecideConfig(image_size_px=policies["avoid"].image_size_px)
    flight = fly(case_plan("overtaking_hold"), policies, cfg, traffic=case_traffic("overtaking_hold"),
                 max_time_s=case.max_time_s)
    assert flight.completed
    assert any(e.startswith("standing off buoy B1") for _t, e in flight.events)
    assert any(e.startswith("orbit of buoy B1 clear") for _t, e in flight.events)
    assert min(v for v in flight.closest_by_vessel_m.values() if v is not None) > 4.0


# ------------------------------------------------------------ rule 17(b): when a stand-on vessel acts
def stand_on_assessment(range_m, tcpa_s, cpa_m=0.5):
    from runtime.decide.encounters import Assessment
    from runtime.tracking.colregs import STAND_ON
    t = TargetTrack("T1", "confirmed", 0.0, -range_m, 0.0, 1.0, range_m, -math.pi / 2, cpa_m, tcpa_s, 5.0, 0.0, 0.3)
    return Assessment(t, "overtaken", STAND_ON, True)


@pytest.mark.parametrize("range_m, tcpa_s, acts", [
    (20.0, 10.0, False),   # far and early: stand on, the overtaking vessel keeps clear (rule 13)
    (10.0, 3.0, True),     # TCPA below 3.5 s: act (17(b))
    (5.5, 5.5, True),      # a vessel from astern closing at 1 m/s: inside 6 m, act though TCPA is 5.5 s
    (6.5, 6.5, False),
])
def test_a_stand_on_vessel_acts_when_the_danger_is_close_in_time_or_in_range(range_m, tcpa_s, acts):
    from runtime.decide.encounters import avoidance_start
    from runtime.decide.plan import BoatState
    from runtime.decide.state import DecideState
    from runtime.radar_image import RadarImageEncoder

    s, events = DecideState(RadarImageEncoder(64)), []
    boat = BoatState(0.0, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0)
    got = avoidance_start(s, DecideConfig(), boat, [stand_on_assessment(range_m, tcpa_s)], False, events)
    assert (got is not None) == acts
    assert any(e.startswith("standing on for T1") for e in events) == (not acts)


def test_a_stand_off_point_astern_is_reached_turning_away_from_the_nearest_vessel():
    # heading north: a vessel 5 m to the west lies to port, so the turn is to starboard, and
    # the other way round; with no vessel, to starboard (rule 8)
    assert so.turn_away((0, 0), math.pi / 2, [track(-5, 0, 0, 1)]) == -1.0
    assert so.turn_away((0, 0), math.pi / 2, [track(5, 0, 0, 1), track(-9, 0, 0, 1, track_id="T2")]) == 1.0
    assert so.turn_away((0, 0), math.pi / 2, []) == -1.0


def test_the_goal_policy_sees_a_point_astern_on_the_side_it_must_turn_to():
    from runtime.decide.behaviours import Situation, _goal_to
    from runtime.decide.plan import BoatState
    boat = BoatState(0.0, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0)        # heading north at 2 m/s
    sit = Situation(None, DecideConfig(), boat, None, math.pi / 2, None, 0.0, 0.0)
    theta_e = lambda point, sign: float(_goal_to(sit, point, "", sign).inputs["obs"][0, 0])  # noqa: E731
    # (−1, −10): 174° to port (θ_e = 90° − (−95.7°) wrapped = −174.3°)
    assert theta_e((-1, -10), 0.0) == pytest.approx(math.radians(-174.29), abs=1e-3)
    assert theta_e((-1, -10), 1.0) == pytest.approx(math.radians(-174.29), abs=1e-3)   # port: its way already
    assert theta_e((-1, -10), -1.0) == pytest.approx(math.pi - 0.01)                   # starboard: the long way
    assert theta_e((-5, 1), -1.0) == pytest.approx(math.radians(-78.69), abs=1e-3)     # within 90°: untouched


def test_a_re_approach_point_moves_round_the_ring_away_from_a_lingering_vessel():
    # ring 15 m round the origin, wanted due east (15, 0), a vessel at rest there: a point at
    # angle θ lies 30·sin(θ/2) m from it, 5 m (safe CPA 4 + 1) first reached past 19.2°; the
    # candidates are 15° apart, so the nearest clear one is 30° round (7.76 m off)
    cfg = DecideConfig()
    still = track(15.0, 0.0, 0.0, 0.0)
    p = so.clear_ring_point((0.0, 0.0), 15.0, (20.0, 0.0), [still], cfg)
    assert math.hypot(*p) == pytest.approx(15.0)
    assert abs(math.degrees(math.atan2(p[1], p[0]))) == pytest.approx(30.0)
    assert math.dist(p, (15.0, 0.0)) == pytest.approx(30 * math.sin(math.radians(15.0)))
    # no vessel, or one far away: the wanted point itself
    np.testing.assert_allclose(so.clear_ring_point((0.0, 0.0), 15.0, (20.0, 0.0), [], cfg), (15.0, 0.0), atol=1e-9)
    far = track(-40.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(so.clear_ring_point((0.0, 0.0), 15.0, (20.0, 0.0), [far], cfg), (15.0, 0.0), atol=1e-9)


def test_the_re_approach_behaviour_moves_its_point_once_a_tracked_vessel_lingers_there():
    from runtime.decide import MissionPlan
    from runtime.decide.behaviours import Situation, reapproach
    from runtime.decide.detection import RadarPicture
    from runtime.decide.plan import BoatState
    from runtime.decide.state import DecideState
    from runtime.radar_image import RadarImageEncoder

    plan, cfg = MissionPlan.of([(0.0, 0.0)], (-30.0, 0.0)), DecideConfig()
    s = DecideState(RadarImageEncoder(64))
    s.reapproach_xy = np.array([15.0, 0.0])
    boat = BoatState(0.0, 6.0, 0.0, 0.0, 2.0, 0.0, 0.0)

    def tick(tracks):
        sit = Situation(plan, cfg, boat, RadarPicture(None, None, math.inf, False, tuple(tracks)), 0.0,
                        s.reapproach_xy, 0.0, 9.0)
        events = []
        return reapproach(s, sit, events), events

    bid, events = tick([])
    assert bid.module == "goal" and not events and tuple(s.reapproach_xy) == (15.0, 0.0)
    bid, events = tick([track(15.5, 0.5, 0.0, 0.0)])          # a vessel at rest beside the point
    assert bid.module == "goal" and any(e.startswith("re-approach point of buoy B1 moved") for e in events)
    assert math.dist(s.reapproach_xy, (15.5, 0.5)) >= cfg.safe_cpa_m + so.CLEAR_MARGIN_M
    assert math.hypot(*s.reapproach_xy) == pytest.approx(15.0)
