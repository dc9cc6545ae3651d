"""Known buoys and the avoidance manoeuvre (runtime/decide/): the keep-out turn and the
mirrored manoeuvre, by hand geometry, and over whole missions flown in process with the
shipped policies (sitl/closed_loop.py).
"""

import math

import numpy as np
import pytest

from runtime import constants as C
from runtime import observations as ob
from runtime.conventions import RUDDER_LIMIT_RAD
from runtime.decide import BoatState, DecideAndEncode, DecideConfig, MissionPlan, RadarScan, keep_out_turn
from runtime.radar_image import RadarImageEncoder
from sitl.radar import beam_angles, cast_radar

ANGLES = beam_angles(360)


def boat_at(t, x, y, heading, speed=2.0, yaw_rate=0.0):
    return BoatState(t, x, y, heading, speed * math.cos(heading), speed * math.sin(heading), yaw_rate)


def scan_of(t, boat, objects):
    c = np.array([[o[0], o[1]] for o in objects])
    r = np.array([o[2] for o in objects])
    ranges = cast_radar(np.array([[boat.x_m, boat.y_m]]), np.array([boat.heading_rad]), c, r)[0]
    return RadarScan(t, ranges, ANGLES, pose=(boat.x_m, boat.y_m, boat.heading_rad))


# ----------------------------------------------------------------------------- keep_out_turn, by hand
@pytest.mark.parametrize("buoy, expected", [
    ((4.0, -1.0), (0, +1.0)),    # 4 m ahead, 1 m to starboard: turn to port
    ((4.0, 1.0), (0, -1.0)),     # 1 m to port: turn to starboard
    ((4.0, 2.7), (0, -1.0)),     # passes 2.7 m < 2.8 m
    ((4.0, 2.9), None),          # passes 2.9 m: clear
    ((5.9, 0.0), (0, +1.0)),     # 5.9 m ahead, dead ahead: keeps turning the way it turns (port, r >= 0)
    ((6.1, 0.0), None),          # 6.1 m ahead: beyond the look-ahead
    ((-1.0, 0.5), None),         # behind
])
def test_keep_out_turn_by_hand(buoy, expected):
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), 0.0, [buoy], pass_m=2.8, lookahead_m=6.0) == expected
    # the look-ahead is a distance: the same at half the speed
    assert keep_out_turn((0.0, 0.0), (1.0, 0.0), 0.0, [buoy], pass_m=2.8, lookahead_m=6.0) == expected


def test_keep_out_turn_picks_the_nearest_ahead_and_ignores_a_boat_not_making_way():
    buoys = [(5.0, 0.5), (3.0, -0.5)]
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), 0.0, buoys, 2.8, 6.0) == (1, +1.0)
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), 0.0, buoys, 2.8, 6.0, only=0) == (0, -1.0)
    assert keep_out_turn((0.0, 0.0), (0.1, 0.0), 0.0, buoys, 2.8, 6.0) is None
    # dead ahead while turning to starboard (r < 0): the turn goes on to starboard
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), -0.3, [(4.0, 0.0)], 2.8, 6.0) == (0, -1.0)


def test_the_unit_turns_away_holds_the_turn_and_releases_with_hysteresis():
    d = DecideAndEncode(MissionPlan.of([(0.0, 50.0), (20.0, 30.0)], (0.0, 0.0)), DecideConfig(image_size_px=64))
    # heading home past B2 (already inspected is not needed: every known buoy counts), course north-west
    # from (24, 26): B2 at (20, 30) lies 5.66 m ahead on the course line (dead ahead), r < 0
    heading = 3 * math.pi / 4
    cmd = d.update(boat_at(0.0, 24.0, 26.0, heading, yaw_rate=-0.1), None)
    assert cmd.keep_out.rudder_rad == -RUDDER_LIMIT_RAD and cmd.keep_out_buoy == 1
    assert any("keep-out" in e and "B2" in e for e in cmd.events)
    # turned 30° to starboard, as commanded: the course passes B2 at 5.66·sin 30° = 2.83 m, outside
    # 2.8 m but inside the 3.3 m release: still turning
    cmd = d.update(boat_at(0.2, 24.0, 26.0, heading - math.radians(30.0)), None)
    assert cmd.keep_out.rudder_rad == -RUDDER_LIMIT_RAD
    # 40°: passes at 5.66·sin 40° = 3.64 m: released, the module steers
    cmd = d.update(boat_at(0.4, 24.0, 26.0, heading - math.radians(40.0)), None)
    assert cmd.keep_out is None and any("course clear of buoy B2" in e for e in cmd.events)
    assert d.keep_out_turns == 1


# ------------------------------------------------------------------ the vessel keep-out, by hand
def vessel(x, y, vx, vy, status="confirmed", track_id="T1"):
    from runtime.tracking.tracker import TargetTrack
    return TargetTrack(track_id, status, x, y, vx, vy, math.hypot(x, y), math.atan2(y, x), 0.0, 0.0, 5.0, 0.0, 0.3)


@pytest.mark.parametrize("track, expected", [
    (vessel(1.8, 4.0, 0.0, 0.0), ("T1", +1.0, 2.0)),     # still, 4 m ahead, 1.8 m to starboard: port, in 2 s
    (vessel(-1.8, 4.0, 0.0, 0.0), ("T1", -1.0, 2.0)),    # 1.8 m to port: starboard
    (vessel(1.2, 4.0, 0.0, 0.0), ("T1", -1.0, 2.0)),     # nearly end on (1.2 m < 1.5 m): starboard
    (vessel(1.0, 6.0, 0.0, 0.0), None),                  # 3 s ahead: beyond the 2.5 s horizon
    (vessel(2.4, 4.0, 0.0, 0.0), None),                  # passes 2.4 m > 2.25 m
    (vessel(0.5, 3.0, 0.0, 2.0), None),                  # moving with us: no relative motion
    (vessel(0.5, 3.0, 0.0, 2.0, status="tentative"), None),
    # from starboard heading west at 1 m/s: relative velocity (1, 2), the vessel at (3.5, 2.5)
    # passes |3.5·2 − 2.5·1|/√5 = 2.01 m off the relative course, (3.5 + 5)/√5 = 3.80 m along it:
    # 1.7 s away, on the starboard side of the relative course: turn to port
    (vessel(3.5, 2.5, -1.0, 0.0), ("T1", +1.0, 1.7)),
    # at (3, 3): 1.34 m off the relative course, nearly end on: starboard
    (vessel(3.0, 3.0, -1.0, 0.0), ("T1", -1.0, 1.8)),
])
def test_vessel_keep_out_turn_by_hand(track, expected):
    from runtime.decide.keep_out import vessel_keep_out_turn
    got = vessel_keep_out_turn((0.0, 0.0), (0.0, 2.0), 0.0, [track], pass_m=2.25, horizon_s=2.5)
    if expected is None:
        assert got is None
    else:
        assert got[:2] == expected[:2] and got[2] == pytest.approx(expected[2], abs=0.01)


def test_the_unit_turns_away_from_a_vessel_it_is_about_to_hit_and_not_when_at_rest():
    d = DecideAndEncode(MissionPlan.of([(0.0, 50.0)], (0.0, 0.0)), DecideConfig(image_size_px=64))
    boat = boat_at(0.0, 0.0, 0.0, math.pi / 2)
    turn = d.keep_out.check(boat, "avoid", events := [], [vessel(1.8, 4.0, 0.0, 0.0)])
    assert turn.rudder_rad == +RUDDER_LIMIT_RAD and turn.track_id == "T1" and turn.buoy_index is None
    assert any("runs into vessel T1: full rudder to port" in e for e in events)
    # turned 40° to port: the vessel (1.8, 4) now passes 4·sin 40° + 1.8·cos 40° = 3.95 m off: released
    turned = boat_at(0.2, 0.0, 0.0, math.pi / 2 + math.radians(40.0))
    assert d.keep_out.check(turned, "avoid", events := [], [vessel(1.8, 4.0, 0.0, 0.0)]) is None
    assert any("course clear of vessel T1" in e for e in events)
    # a boat at rest (0.3 m/s drift) is not steered by the vessel keep-out
    d.keep_out.reset()
    assert d.keep_out.check(boat_at(0.4, 0.0, 0.0, math.pi / 2, speed=0.3), "hold", [],
                            [vessel(0.5, 1.5, 0.0, 0.0)]) is None


def test_a_turn_off_a_vessel_ends_on_a_blind_tick_and_says_why():
    d = DecideAndEncode(MissionPlan.of([(0.0, 50.0)], (0.0, 0.0)), DecideConfig(image_size_px=64))
    boat = boat_at(0.0, 0.0, 0.0, math.pi / 2)
    assert d.keep_out.check(boat, "avoid", [], [vessel(1.8, 4.0, 0.0, 0.0)]).track_id == "T1"
    # radar stale: no tracks to judge the vessel by; the blind rule's rudder amidships, said so
    assert d.keep_out_on_blind(boat_at(0.1, 0.0, 0.2, math.pi / 2), events := []) is None
    assert events == ["keep-out: vessel T1 is not tracked while the radar is blind: the rudder amidships"]


def test_course_after_lag_is_the_arc_by_hand():
    from runtime.decide import course_after_lag
    # 2 m/s east turning at 0.5 rad/s for 1 s: radius 4 m, 0.5 rad of arc
    (p, v), now = course_after_lag(boat_at(0.0, 0.0, 0.0, 0.0, yaw_rate=0.5), 1.0)
    np.testing.assert_allclose(p, (4 * math.sin(0.5), 4 * (1 - math.cos(0.5))), atol=1e-9)
    np.testing.assert_allclose(v, (2 * math.cos(0.5), 2 * math.sin(0.5)), atol=1e-9)
    assert now == ((0.0, 0.0), (2.0, 0.0))


def test_a_boat_swinging_towards_a_buoy_is_turned_away_before_its_course_points_at_it():
    # heading east at 2 m/s, swinging to starboard at 1 rad/s. After 0.8 s: at p1 = 2·(sin 0.8, cos 0.8 − 1)
    # = (1.435, −0.607) on course −0.8 rad. The buoy is put 4 m along that course and 1.5 m to its
    # starboard: the present course passes it 4.52 m off (clear), the lagged one 1.5 m (inside 2.8 m)
    c1 = -0.8
    p1 = np.array([2 * math.sin(0.8), 2 * (math.cos(0.8) - 1)])
    buoy = p1 + 4.0 * np.array([math.cos(c1), math.sin(c1)]) + 1.5 * np.array([math.sin(c1), -math.cos(c1)])
    assert abs(buoy[1]) > 2.8
    plan = MissionPlan.of([tuple(buoy)], (-30.0, 0.0))
    boat = boat_at(0.0, 0.0, 0.0, 0.0, yaw_rate=-1.0)
    assert DecideAndEncode(plan, DecideConfig(image_size_px=64, keep_out_lag_s=0.0)).update(boat, None).keep_out \
        is None
    cmd = DecideAndEncode(plan, DecideConfig(image_size_px=64)).update(boat, None)
    assert cmd.keep_out.rudder_rad == +RUDDER_LIMIT_RAD       # to port, away from the buoy


def test_keep_out_off_leaves_the_module_unchecked():
    d = DecideAndEncode(MissionPlan.of([(0.0, 50.0), (20.0, 30.0)], (0.0, 0.0)),
                        DecideConfig(image_size_px=64, keep_out=False))
    assert d.update(boat_at(0.0, 24.0, 26.0, 3 * math.pi / 4), None).keep_out is None


# ----------------------------------------------------------------------------- mirroring
def reflect(x, y, theta):
    """Reflection about the line through the origin at angle theta (by hand)."""
    ux, uy = math.cos(theta), math.sin(theta)
    d = x * ux + y * uy
    return 2 * d * ux - x, 2 * d * uy - y


def test_mirrored_motion_is_the_motion_of_the_reflected_boat():
    theta_ref, (x_ref, y_ref) = 1.0, (3.0, -2.0)
    x, y, psi, vx, vy, r = 4.0, 1.0, 1.3, 0.6, 1.7, 0.25
    mine = ob.to_local_frame(x, y, psi, vx, vy, r, x_ref, y_ref, theta_ref)
    rx, ry = reflect(x - x_ref, y - y_ref, theta_ref)
    rvx, rvy = reflect(vx, vy, theta_ref)
    theirs = ob.to_local_frame(rx + x_ref, ry + y_ref, 2 * theta_ref - psi, rvx, rvy, -r, x_ref, y_ref, theta_ref)
    np.testing.assert_allclose(ob.mirror_local_motion(mine), theirs, atol=1e-5)
    np.testing.assert_allclose(ob.mirror_local_motion(ob.mirror_local_motion(mine)), mine, atol=1e-5)


def test_flipped_image_is_the_image_of_the_reflected_world():
    theta_ref, heading, p = 1.0, 1.25, np.array([1.0, 2.0])
    ux, uy = math.cos(theta_ref), math.sin(theta_ref)
    right = np.array([uy, -ux])

    def image(side):
        centre = p + 4.0 * np.array([ux, uy]) + side * 2.5 * right
        h = theta_ref + side * (heading - theta_ref)
        ranges = cast_radar(p[None], np.array([h]), centre[None, None], np.array([[0.75]]))[0]
        return RadarImageEncoder(64).encode(ranges, ANGLES, h, theta_ref)

    real, mirrored = image(+1.0), image(-1.0)
    assert (real > 0).sum() > 30
    assert (real[:, ::-1] != mirrored).sum() <= 8       # rasterisation ties only


def cw_orbit_boat(t, centre=(0.0, 50.0), radius=5.0, omega=0.4, phase0=math.pi):
    """A boat on a clockwise circle (buoy on its starboard hand), kinematics by hand."""
    a = phase0 - omega * t
    x, y = centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a)
    v = radius * omega
    return BoatState(t, x, y, a - math.pi / 2, v * math.sin(a), -v * math.cos(a), -omega)


@pytest.mark.parametrize("clockwise", [True, False])
def test_avoidance_beside_a_buoy_on_the_starboard_hand_is_mirrored(clockwise):
    # a vessel keeping station off the bow: the range trigger's case (its CPA never closes)
    d = DecideAndEncode(MissionPlan.of([(0.0, 50.0)], (0.0, 0.0)),
                        DecideConfig(image_size_px=64, avoid_mirror=True, avoid_trigger="range"))
    if clockwise:
        boats = [cw_orbit_boat(0.2 * k) for k in range(3)]
    else:   # the same place, flying the other way round: the buoy to port
        boats = [cw_orbit_boat(0.2 * k) for k in range(3)]
        boats = [BoatState(b.t_s, b.x_m, b.y_m, b.heading_rad + math.pi, -b.vx_mps, -b.vy_mps, -b.yaw_rate_rps)
                 for b in boats]
    cmds = []
    for b in boats:   # a vessel 2.5 m off the bow, both scans
        ahead = (b.x_m + 2.5 * math.cos(b.heading_rad), b.y_m + 2.5 * math.sin(b.heading_rad), 0.75)
        cmds.append(d.update(b, scan_of(b.t_s, b, [ahead])))
    assert cmds[-1].module == "avoid"
    assert d.state.avoid_mirrored is clockwise
    assert cmds[-1].rudder_sign == (-1.0 if clockwise else 1.0)
    assert any(("mirrored manoeuvre" in e) == clockwise for c in cmds for e in c.events if "obstacle at" in e)


def test_no_mirror_when_the_obstacle_lies_well_to_port():
    d = DecideAndEncode(MissionPlan.of([(0.0, 50.0)], (0.0, 0.0)),
                        DecideConfig(image_size_px=64, avoid_mirror=True, avoid_trigger="range"))
    for k in range(3):    # clockwise orbit, buoy to starboard; the vessel 2.5 m off, 60° to port
        b = cw_orbit_boat(0.2 * k)
        a = b.heading_rad + math.radians(60.0)
        cmd = d.update(b, scan_of(b.t_s, b, [(b.x_m + 2.5 * math.cos(a), b.y_m + 2.5 * math.sin(a), 0.75)]))
    assert cmd.module == "avoid" and not d.state.avoid_mirrored and cmd.rudder_sign == 1.0


# ----------------------------------------------------------------------------- whole missions
@pytest.fixture(scope="module")
def policies():
    from runtime.policy import load_policies
    return load_policies()


@pytest.mark.slow
def test_a_head_on_vessel_met_in_a_clockwise_orbit_no_longer_puts_the_boat_on_the_buoy(policies):
    """The hazard exists with the policy unchecked (no keep-out, no stand-off: so this test can
    fail), and the keep-out removes it, over a sweep of spawn times across the orbit."""
    from sitl.closed_loop import Encounter, fly
    plan = MissionPlan.of([(0.0, 60.0), (50.0, 90.0)], (0.0, 0.0))
    size = policies["avoid"].image_size_px
    unchecked, shipped = [], []
    for t_s in (27.0, 31.0, 35.0, 39.0):
        for way, cfg in ((unchecked, DecideConfig(image_size_px=size, keep_out=False, avoid_mirror=False,
                                                  stand_off=False)),
                         (shipped, DecideConfig(image_size_px=size))):
            f = fly(plan, policies, cfg, encounter=Encounter(t_s, "head_on"))
            assert f.completed
            way.append(f)
    assert sum(f.closest_buoy_m["B1"] < C.SAFETY_RADIUS_M for f in unchecked) >= 2
    assert all(min(f.closest_buoy_m.values()) >= C.SAFETY_RADIUS_M for f in shipped)
    assert sum(f.keep_out_turns for f in shipped) >= 1
    assert all(f.mirrored_avoidances == 0 for f in shipped)      # mirroring is off by default


@pytest.mark.slow
def test_the_keep_out_holds_through_blind_spells_and_clutter(policies):
    """The fault model of the world simulator's ``radar`` setting: with the range trigger and no
    keep-out, clutter starts avoidance beside an inspected buoy and the boat hits it in some
    missions; with the keep-out (asked on blind ticks too) none does; with the tracks trigger
    clutter confirms no track and starts no avoidance at all."""
    from sitl.closed_loop import fly
    from sitl.radar_faults import RadarFaults
    plan = MissionPlan.of([(0.0, 60.0), (50.0, 90.0)], (0.0, 0.0))
    size = policies["avoid"].image_size_px
    spec = "dropout=0.2,freeze=0.01+2,nan=0.01+1.5,spurious=0.005+0.3,beams=100+720,seed={}"
    seeds = (28, 29)     # the two of seeds 0–59 where the unchecked policy touches a buoy
    for seed in seeds:
        faults = RadarFaults.parse(spec.format(seed))
        unchecked = fly(plan, policies, DecideConfig(image_size_px=size, keep_out=False, avoid_trigger="range"),
                        radar_faults=faults)
        shipped = fly(plan, policies, DecideConfig(image_size_px=size, avoid_trigger="range"), radar_faults=faults)
        tracks = fly(plan, policies, DecideConfig(image_size_px=size, keep_out=False), radar_faults=faults)
        assert unchecked.completed and shipped.completed and tracks.completed
        assert min(unchecked.closest_buoy_m.values()) < C.SAFETY_RADIUS_M
        assert min(shipped.closest_buoy_m.values()) >= C.SAFETY_RADIUS_M
        assert any(m == "blind" for _, _, _, m in shipped.track)
        assert not any(m == "avoid" for _, _, _, m in tracks.track)
        assert min(tracks.closest_buoy_m.values()) >= C.SAFETY_RADIUS_M


def test_a_buoy_dead_ahead_inside_the_turn_is_turned_away_from_not_circled():
    """Heading east at 2 m/s, turning to port at 1 rad/s: a 2 m circle centred at (0, 2). A buoy
    dead ahead (0.45 m abeam) at (1, 0.45) lies 1.84 m from that centre — inside the circle, so
    going on turning would only go round it: the keep-out turns to starboard (−1). The same
    buoy at (3, 0.45), 3.4 m from the centre, is outside: keep swinging to port (+1)."""
    from runtime.decide.keep_out import inside_turn

    assert inside_turn((0.0, 0.0), (2.0, 0.0), 1.0, (1.0, 0.45))
    assert not inside_turn((0.0, 0.0), (2.0, 0.0), 1.0, (3.0, 0.45))
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), 1.0, [(1.0, 0.45)], 2.8, 6.0) == (0, -1.0)
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), 1.0, [(3.0, 0.45)], 2.8, 6.0) == (0, 1.0)
    assert keep_out_turn((0.0, 0.0), (2.0, 0.0), -1.0, [(1.0, -0.45)], 2.8, 6.0) == (0, 1.0)   # the mirror image


def test_a_boat_barely_making_way_is_going_where_its_bow_points():
    from runtime.decide.geometry import HEADING_LEADS_BELOW_MPS, course_after_lag
    from runtime.decide.plan import BoatState
    # heading north, drifting east at 0.3 m/s (the wind): the keep-out's course is north at 0.3 m/s
    drifting = BoatState(0.0, 0.0, 0.0, math.pi / 2, 0.3, 0.0, 0.0)
    (_, v), = course_after_lag(drifting, 0.0)
    assert v == pytest.approx((0.0, 0.3), abs=1e-12)
    # making way at the threshold: the velocity is the course
    under_way = BoatState(0.0, 0.0, 0.0, math.pi / 2, HEADING_LEADS_BELOW_MPS, 0.0, 0.0)
    (_, v), = course_after_lag(under_way, 0.0)
    assert v == pytest.approx((HEADING_LEADS_BELOW_MPS, 0.0))
