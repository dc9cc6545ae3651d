"""The encounter with a tracked vessel by rules 13–15 (runtime/tracking/colregs.py), geometry by
hand, and the doubt a young track's course leaves (rule 7(c))."""

import math

import pytest

from runtime.decide import DecideConfig
from runtime.decide.encounters import Assessment, avoidance_start
from runtime.decide.plan import BoatState
from runtime.decide.state import DecideState
from runtime.radar_image import RadarImageEncoder
from runtime.tracking import colregs
from runtime.tracking.cpa import closest_point_of_approach
from runtime.tracking.tracker import TargetTrack

NORTH = math.pi / 2
OWN = (0.0, 0.0, 0.0, 2.0)
"""The own ship at the origin, 2 m/s north."""


def target(x, y, course_deg, speed_mps, velocity_sigma_mps=0.0, track_id="T1"):
    """A confirmed track at (x, y) on ENU course ``course_deg``; CPA and TCPA against :data:`OWN`."""
    vx, vy = speed_mps * math.cos(math.radians(course_deg)), speed_mps * math.sin(math.radians(course_deg))
    cpa, tcpa = closest_point_of_approach((x - OWN[0], y - OWN[1]), (vx - OWN[2], vy - OWN[3]))
    return TargetTrack(track_id, "confirmed", x, y, vx, vy, math.hypot(x, y), math.atan2(y, x), float(cpa),
                       float(tcpa), 5.0, 0.0, 0.3, None, velocity_sigma_mps)


@pytest.mark.parametrize("x, y, course_deg, speed, encounter", [
    (0.0, 10.0, 270.0, 1.0, "head_on"),             # dead ahead, reciprocal course (ENU south)
    (0.0, 10.0, 90.0, 0.5, "overtaking"),           # ahead on our course, slower: we come up from astern
    (0.0, -8.0, 90.0, 3.0, "overtaken"),            # astern on our course, faster: it comes up on us
    (6.0, 6.0, 180.0, 1.0, "crossing_starboard"),   # from starboard (east), heading west
    (-6.0, 6.0, 0.0, 1.0, "crossing_port"),         # from port (west), heading east
    (3.0, 8.0, 0.0, 0.1, "stationary"),
])
def test_each_encounter_by_hand(x, y, course_deg, speed, encounter):
    t = target(x, y, course_deg, speed)
    assert colregs.classify(NORTH, t) == encounter


def test_a_course_offset_classifies_the_turned_course():
    # from port heading east: crossing; the same vessel on a course 90° further left (north) lies
    # ahead-left going our way at half our speed: we overtake it
    t = target(-3.0, 8.0, 0.0, 1.0)
    assert colregs.classify(NORTH, t) == "crossing_port"
    assert colregs.classify(NORTH, t, math.radians(90.0)) == "overtaking"


def test_the_course_doubt_is_the_angle_the_velocity_uncertainty_subtends():
    assert colregs.course_doubt_rad(target(0, 10, 270, 1.0, 0.5)) == pytest.approx(math.radians(30.0))
    assert colregs.course_doubt_rad(target(0, 10, 270, 1.0, 0.0)) == 0.0
    assert colregs.course_doubt_rad(target(0, 10, 270, 1.0, 1.2)) == math.pi


def test_a_role_is_in_doubt_only_when_a_course_within_the_doubt_changes_it():
    # crossing from port, heading east; we bear 315° (ENU) from it, so it is "overtaking" (our
    # bearing more than 112.5° off its course) once its course is more than 67.5° left of east
    t = target(-6.0, 6.0, 0.0, 1.0, velocity_sigma_mps=0.1)          # ±5.7°: stays crossing
    assert not colregs.role_in_doubt(NORTH, t)
    young = target(-6.0, 6.0, 0.0, 1.0, velocity_sigma_mps=0.95)     # ±72°: could be overtaking
    assert colregs.role_in_doubt(NORTH, young)
    # head-on and crossing from starboard are both give way: no doubt between them
    assert not colregs.role_in_doubt(NORTH, target(2.0, 10.0, 250.0, 1.0, velocity_sigma_mps=0.4))



def test_a_track_that_reads_stationary_may_be_a_slow_vessel_making_way():
    # at age ~0.6 s a 0.35 m/s vessel can read 0.15 m/s with 1σ 0.75 m/s: 0.15 + 0.75 >= 0.4, so
    # it may be making way on any course; on the port bow some of those courses cross from port
    # (stand on) where "stationary" says give way
    port_bow = target(-4.0, 8.0, 0.0, 0.15, velocity_sigma_mps=0.75)
    assert colregs.classify(NORTH, port_bow) == "stationary"
    assert colregs.role_in_doubt(NORTH, port_bow)
    # on the starboard bow every course gives way (crossing from starboard, head-on, overtaking)
    assert not colregs.role_in_doubt(NORTH, target(4.0, 8.0, 0.0, 0.15, velocity_sigma_mps=0.75))
    # a settled track at rest: 0.05 + 0.2 < 0.4, at rest it is
    assert not colregs.role_in_doubt(NORTH, target(-4.0, 8.0, 0.0, 0.05, velocity_sigma_mps=0.2))

def decide(assessments):
    s, events = DecideState(RadarImageEncoder(64)), []
    boat = BoatState(0.0, 0.0, 0.0, NORTH, 0.0, 2.0, 0.0)
    return avoidance_start(s, DecideConfig(), boat, assessments, False, events), events


def assessment(t: TargetTrack) -> Assessment:
    enc = colregs.classify(NORTH, t)
    return Assessment(t, enc, colregs.ROLE[enc], True, colregs.role_in_doubt(NORTH, t))


def test_a_young_track_whose_role_is_in_doubt_is_watched_until_rule_17b():
    # a port crosser that a young track calls "overtaking" (give way): watched, not avoided
    young = target(-4.0, 8.0, 60.0, 1.0, velocity_sigma_mps=1.1)
    a = assessment(young)
    assert a.role == colregs.GIVE_WAY and a.in_doubt and young.tcpa_s > DecideConfig().stand_on_act_tcpa_s
    got, events = decide([a])
    assert got is None and any(e.startswith("watching T1") and "rule 7(c)" in e for e in events)
    # the same give-way role on a settled track: avoided at once
    settled = assessment(target(-4.0, 8.0, 60.0, 1.0, velocity_sigma_mps=0.05))
    assert not settled.in_doubt
    assert decide([settled])[0] is settled
    # in doubt but close (rule 17(b): range under 6 m): acted on
    close = assessment(target(-2.0, 5.0, 60.0, 1.0, velocity_sigma_mps=1.1))
    assert close.in_doubt and decide([close])[0] is close


def test_a_target_ahead_and_close_in_time_is_met_as_head_on_rule_14c():
    # nearly dead ahead on a young track, TCPA ~3 s: no time to watch, assume head-on and give way
    young_ahead = target(-1.0, 9.0, 290.0, 1.0, velocity_sigma_mps=1.1)
    assert 0 < colregs.relative_bearing_rad(NORTH, young_ahead) < colregs.HEAD_ON_BEARING_RAD   # port bow
    assert young_ahead.tcpa_s < DecideConfig().head_on_doubt_tcpa_s
    assert colregs.role_in_doubt(NORTH, young_ahead)              # without 14(c): a port crosser possible
    assert not colregs.role_in_doubt(NORTH, young_ahead, DecideConfig().head_on_doubt_tcpa_s)
    a = Assessment(young_ahead, "head_on", colregs.GIVE_WAY, True, False)
    assert decide([a])[0] is a
    # on the port bow 20 m off (TCPA ~7 s; a port crosser would make us stand on): watched first
    far = target(-2.2, 19.8, 290.0, 1.0, velocity_sigma_mps=1.1)
    assert abs(colregs.relative_bearing_rad(NORTH, far)) < colregs.HEAD_ON_BEARING_RAD
    assert colregs.role_in_doubt(NORTH, far, DecideConfig().head_on_doubt_tcpa_s)
