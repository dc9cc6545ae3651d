"""Decide-and-encode (runtime/decide/) on synthetic boats and scans (no sockets, no policies).

Scans come from the simulator's ray caster (sitl/radar.py), an implementation independent
of the unit under test.
"""

import math

import numpy as np
import pytest

from runtime import constants as C
from runtime.decide import BoatState, DecideAndEncode, DecideConfig, MissionPlan, RadarScan, mask_known_buoy
from sitl.radar import beam_angles, cast_radar

ANGLES = beam_angles(360)


def scan_at(t, xy, heading, objects):
    """objects: list of (x, y, radius)."""
    if objects:
        c = np.array([[o[0], o[1]] for o in objects])
        r = np.array([o[2] for o in objects])
        ranges = cast_radar(np.array([xy]), np.array([heading]), c, r)[0]
    else:
        ranges = np.full(360, C.RADAR_RANGE_M)
    return RadarScan(t, ranges, ANGLES)


def orbit_boat(t, centre, radius, omega, phase0=0.0):
    """A boat flying a counter-clockwise circle exactly (kinematics by hand)."""
    a = phase0 + omega * t
    x, y = centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a)
    v = radius * omega
    return BoatState(t, x, y, a + math.pi / 2, -v * math.sin(a), v * math.cos(a), omega)


def unit(buoys=((0.0, 50.0),), home=(0.0, 0.0), **cfg):
    return DecideAndEncode(MissionPlan.of(buoys, home), DecideConfig(image_size_px=64, **cfg))


def test_circles_each_buoy_then_goes_home_then_stops():
    u = unit(buoys=((0.0, 50.0), (40.0, 80.0)))
    omega = 2.0 / 5.0
    modules, t = [], 0.0
    # one lap around B1 (with the buoy itself in the radar: masked, so no avoidance)
    while u.state.buoy_index == 0 and t < 40:
        b = orbit_boat(t, (0.0, 50.0), 5.0, omega)
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, [(0.0, 50.0, C.BUOY_RADIUS_M)]))
        modules.append(cmd.module)
        t += 0.2
    # a full lap at 0.4 rad/s takes 2π/0.4 = 15.7 s
    assert 15.4 <= t <= 16.2 and set(modules) == {"circle"}
    assert cmd.buoy_index == 1 and any("B1 inspected" in e for e in cmd.events)
    # second buoy
    t0 = t
    while u.state.buoy_index == 1 and t < t0 + 40:
        b = orbit_boat(t - t0, (40.0, 80.0), 5.0, -omega)   # clockwise this time
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, [(40.0, 80.0, 0.8)]))
        t += 0.2
    assert cmd.phase == "home" and cmd.module == "goal"
    # approaching home: the goal observation's distance is the distance to home
    b = BoatState(t, 3.0, 4.0, 0.0, -1.0, 0.0, 0.0)
    cmd = u.update(b, scan_at(t, (3.0, 4.0), 0.0, []))
    assert cmd.module == "goal" and cmd.inputs["obs"][0, 1] == pytest.approx(5.0)
    cmd = u.update(BoatState(t + 0.2, 0.3, 0.2, 0.0, -1.0, 0.0, 0.0), None)
    assert cmd.module == "hold" and cmd.phase == "done"
    assert cmd.mission_complete and cmd.safety_stop is None
    assert [s[2] for s in u.state.switches] == ["circle", "goal", "hold"]


def test_circle_observation_matches_hand_geometry():
    u = unit(buoys=((10.0, 0.0),))
    # boat at the origin moving north: buoy due east 10 m, θ_e = π/2 − 0, d_e = 10 − 5
    cmd = u.update(BoatState(0.0, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.1), None)
    np.testing.assert_allclose(cmd.inputs["obs"][0], [math.pi / 2, 5.0, 0.1, 0.0], atol=1e-6)


def test_target_buoy_is_masked_but_other_buoys_are_obstacles():
    boat = (0.0, 0.0)
    buoy_target, buoy_other = (0.0, 6.0), (6.0, 0.0)
    sc = scan_at(0.0, boat, math.pi / 2, [(*buoy_target, 0.8), (*buoy_other, 0.8)])
    masked = mask_known_buoy(sc.ranges_m, sc.angles_rad, boat, math.pi / 2, buoy_target, 1.3, 10.0)
    # beam 0 (bow, north) looked at the target: cleared; the eastern buoy (beam 270 when heading north) stays
    assert masked[0] == 10.0 and sc.ranges_m[0] == pytest.approx(5.2)
    assert masked[270] == pytest.approx(5.2)
    assert np.all(masked[(masked < 10.0)] == sc.ranges_m[(masked < 10.0)])


def test_obstacle_appearing_mid_orbit_triggers_avoidance_and_orbit_resumes():
    u = unit(buoys=((0.0, 50.0),))
    omega, t = 0.4, 0.0
    for _ in range(10):
        b = orbit_boat(t, (0.0, 50.0), 5.0, omega)
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, []))
        t += 0.2
    theta_before = cmd.theta_total_rad
    assert cmd.module == "circle" and theta_before > 0.5
    # an obstacle closing head-on at 3 m/s from 9 m ahead
    b = orbit_boat(t, (0.0, 50.0), 5.0, omega)
    ahead = np.array([math.cos(b.heading_rad), math.sin(b.heading_rad)])
    start = np.array([b.x_m, b.y_m]) + 9.0 * ahead
    locked = None
    for k in range(8):
        b = orbit_boat(t, (0.0, 50.0), 5.0, omega)
        obstacle = start - 3.0 * ahead * (k * 0.2)
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, [(*obstacle, 0.75)]))
        if cmd.module == "avoid" and locked is None:
            locked = b
            # the transform at the lock: at the origin, heading "north" in the local frame
            np.testing.assert_allclose(cmd.inputs["motion"][0, :3], [0.0, 0.0, math.pi / 2], atol=1e-5)
            assert cmd.inputs["radar_image"].shape == (1, 1, 64, 64)
            assert u.state.reference == pytest.approx((b.x_m, b.y_m, b.heading_rad))
        t += 0.2
    assert locked is not None and cmd.module == "avoid" and u.state.switches[-1][2] == "avoid"
    assert cmd.avoid_track == "T1" and cmd.tracks[0].track_id == "T1"
    # the vessel gone from the scan while its track still closes: avoidance goes on (it coasts)
    b = orbit_boat(t, (0.0, 50.0), 5.0, omega)
    cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, []))
    assert cmd.module == "avoid"
    # it runs on past the boat: once its track opens, avoidance ends; the boat stands off while the
    # vessel is still inside the orbit (runtime/decide/stand_off.py), then circles the same buoy
    events, modules = [], []
    for k in range(8, 60):
        t += 0.2
        b = orbit_boat(t, (0.0, 50.0), 5.0, omega)
        obstacle = start - 3.0 * ahead * (k * 0.2)
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, [(*obstacle, 0.75)]))
        events += cmd.events
        modules.append(cmd.module)
        if cmd.module == "circle":
            break
    assert cmd.module == "circle" and cmd.buoy_index == 0
    assert any("tracks clear" in e for e in events)
    assert set(modules[:-1]) <= {"avoid", "goal", "hold"}
    assert ("goal" in modules or "hold" in modules) == (u.state.stand_offs == 1)
    assert cmd.theta_total_rad > theta_before  # still in the band: the count went on


def test_opening_returns_do_not_trigger_but_imminent_ones_do():
    u = unit(buoys=((0.0, 100.0),))
    # an obstacle abeam at 8 m, moving away: no manoeuvre
    for k in range(10):
        t = 0.2 * k
        cmd = u.update(BoatState(t, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0),
                       scan_at(t, (0.0, 0.0), math.pi / 2, [(8.0 + 0.2 * k, 0.0, 0.75)]))
        assert cmd.module == "circle" and cmd.obstacle
    # a still object 2 m away, on two scans in a row, is imminent
    for t in (2.2, 2.4):
        cmd = u.update(BoatState(t, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0),
                       scan_at(t, (0.0, 0.0), math.pi / 2, [(2.75, 0.0, 0.75)]))
    assert cmd.module == "avoid"


def test_obstacle_during_return_home_and_the_inspected_buoy_stays_an_obstacle():
    u = unit(buoys=(), home=(0.0, 0.0))
    assert u.state.phase == "home"
    # heading home (south) towards an already inspected buoy 8 m ahead, closing at 2 m/s
    for k in range(8):
        t = 0.2 * k
        cmd = u.update(BoatState(t, 0.0, 40.0 - 0.4 * k, -math.pi / 2, 0.0, -2.0, 0.0),
                       scan_at(t, (0.0, 40.0 - 0.4 * k), -math.pi / 2, [(0.0, 31.2, 0.8)]))
    assert cmd.module == "avoid"
    # local frame: θ_ref = −π/2 (south); the image is drawn with south up
    x_ref, y_ref, theta_ref = u.state.reference
    assert theta_ref == pytest.approx(-math.pi / 2)
    cmd = u.update(BoatState(2.0, 5.0, 30.0, -math.pi / 2, 0.0, -2.0, 0.0), scan_at(2.0, (5.0, 30.0), -math.pi / 2, []))
    assert cmd.module == "goal"


@pytest.mark.parametrize("trigger, scans", [("range", 2), ("tracks", 3)])
def test_a_return_in_a_single_scan_is_confirmed_before_avoiding(trigger, scans):
    u = unit(buoys=((0.0, 100.0),), avoid_trigger=trigger)
    boat = lambda t: BoatState(t, 0.0, 2.0 * t, math.pi / 2, 0.0, 2.0, 0.0)
    clutter = [(0.0, 2.5, 0.3)]       # 2.2 m ahead: "imminent" if it were real
    assert u.update(boat(0.0), scan_at(0.0, (0.0, 0.0), math.pi / 2, [])).module == "circle"
    assert u.update(boat(0.2), scan_at(0.2, (0.0, 0.4), math.pi / 2, clutter)).module == "circle"   # one scan only
    assert u.update(boat(0.4), scan_at(0.4, (0.0, 0.8), math.pi / 2, [])).module == "circle"        # gone again
    # a real obstacle, closing: avoidance once confirmed (range: two scans; tracks: three of four)
    modules = [u.update(boat(t), scan_at(t, (0.0, 2.0 * t), math.pi / 2, [(0.0, 11.1 - t, 0.75)])).module
               for t in (0.6, 0.8, 1.0)]
    assert modules == ["circle"] * (scans - 1) + ["avoid"] * (4 - scans)



def test_untracked_returns_close_by_start_avoidance_only_at_one_place_on_two_scans():
    u = unit(buoys=((0.0, 100.0),))
    boat = lambda t: BoatState(t, 0.0, 2.0 * t, math.pi / 2, 0.0, 2.0, 0.0)   # noqa: E731
    scene = [[(1.8, 1.5, 0.3)], [(-1.8, 1.9, 0.3)],     # sea clutter: 2.3 m off, 3.6 m apart, two scans
             [], [], [],
             [(0.3, 4.5, 0.3)], [(0.3, 4.5, 0.3)]]      # an object at rest ahead: 2.5 m, then 2.1 m off
    modules = []
    for k, objects in enumerate(scene):
        t = 0.2 * k
        modules.append(u.update(boat(t), scan_at(t, (0.0, 2.0 * t), math.pi / 2, objects)).module)
    # the clutter starts nothing; the object, on its second scan (no track yet: 2 hits), does
    assert modules == ["circle"] * 6 + ["avoid"] and u.state.avoid_track == "untracked"

def test_radar_blind_during_avoidance_stops():
    u = unit(buoys=((0.0, 100.0),))
    u.update(BoatState(0.0, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0), scan_at(0.0, (0.0, 0.0), math.pi / 2, [(0.0, 3.0, 0.75)]))
    cmd = u.update(BoatState(0.2, 0.0, 0.4, math.pi / 2, 0.0, 2.0, 0.0), scan_at(0.2, (0.0, 0.4), math.pi / 2, [(0.0, 3.0, 0.75)]))
    assert cmd.module == "avoid"
    cmd = u.update(BoatState(0.4, 0.0, 0.8, math.pi / 2, 0.0, 2.0, 0.0), None)
    assert cmd.module == "hold" and cmd.safety_stop == "radar blind during avoidance"
    assert not cmd.mission_complete   # a safety stop is never the mission's end


def test_orbit_entry_point_geometry_by_hand():
    from runtime.decide import orbit_entry_point
    # boat 10 m south of a 5 m orbit: tangent points at ±60° from the boat's bearing
    c = (0.0, 10.0)
    ccw = orbit_entry_point((0.0, 0.0), c, 5.0, "ccw")
    cw = orbit_entry_point((0.0, 0.0), c, 5.0, "cw")
    # flying north, the ccw entry is on the east side (buoy to port), the cw on the west
    np.testing.assert_allclose(ccw, [5 * math.sin(math.radians(60)), 10 - 5 * math.cos(math.radians(60))], atol=1e-9)
    np.testing.assert_allclose(cw, [-5 * math.sin(math.radians(60)), 10 - 5 * math.cos(math.radians(60))], atol=1e-9)
    assert orbit_entry_point((0.0, 8.0), c, 5.0, "ccw") is None      # inside the orbit


def test_requested_direction_flies_to_the_entry_then_counts_only_that_sense():
    u = DecideAndEncode(MissionPlan.of([(0.0, 30.0)], (0.0, 0.0), directions=("cw",)), DecideConfig(image_size_px=64))
    cmd = u.update(BoatState(0.0, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0), None)
    assert cmd.module == "goal" and "cw entry" in u.state.switches[-1][3]
    entry = np.array([-5 * math.sin(math.acos(5 / 30)), 30 - 5 * math.cos(math.acos(5 / 30))])
    assert cmd.inputs["obs"][0, 1] == pytest.approx(np.hypot(*entry), abs=1e-4)
    # near the entry: the circle policy takes over
    cmd = u.update(BoatState(0.2, entry[0] + 1.0, entry[1] - 1.0, math.pi / 2, 0.0, 2.0, 0.0), None)
    assert cmd.module == "circle"
    # a counter-clockwise lap does not finish a clockwise inspection until a full lap (then with a warning)
    t = 1.0
    for k in range(120):
        b = orbit_boat(t, (0.0, 30.0), 5.0, 0.4)
        cmd = u.update(b, None)
        t += 0.2
        if cmd.phase != "circle":
            break
    assert u.state.preferred_sense == "ccw"   # it tried the mirrored world once and learned the preference
    assert any("warning: cw was requested" in e for e in cmd.events)


def test_a_lap_off_the_orbit_band_sends_the_boat_out_to_re_approach():
    """A boat settled on a 4 m circle around a 5 m orbit (|d_e| = 1 m > D_t) never makes progress:
    after one lap the unit flies the goal policy to a point 10 m outside the orbit, then circles again."""
    u = unit(buoys=((0.0, 50.0),))
    omega, t, k = 0.5, 0.0, 0
    modules = []
    while t < 2 * math.pi / omega + 1.0:            # a little over one lap at 4 m
        b = orbit_boat(t, (0.0, 50.0), 4.0, omega)
        cmd = u.update(b, None)
        modules.append(cmd.module)
        t += 0.2
    assert cmd.theta_total_rad == 0.0
    assert modules[0] == "circle" and modules[-1] == "goal" and u.state.reapproaches == 1
    p = u.state.reapproach_xy
    assert math.hypot(p[0] - 0.0, p[1] - 50.0) == pytest.approx(5.0 + 10.0)
    # on the way out the progress count stays where it was; at the point, circling resumes
    cmd = u.update(BoatState(t, p[0] + 1.0, p[1], math.pi, 0.0, 0.0, 0.0), None)
    assert cmd.module == "circle" and u.state.reapproach_xy is None
    assert any("re-approach point reached" in e for e in cmd.events)


def test_no_re_approach_while_the_orbit_makes_progress():
    u = unit(buoys=((0.0, 50.0),))
    omega, t = 0.4, 0.0
    while t < 0.95 * 2 * math.pi / omega:
        cmd = u.update(orbit_boat(t, (0.0, 50.0), 5.0, omega), None)
        assert cmd.module == "circle"
        t += 0.2
    assert u.state.reapproaches == 0


def test_a_known_buoy_beside_the_course_is_passed_one_ahead_is_avoided():
    """B1 inspected (so a known obstacle), the boat heading for B2: by hand, a buoy 3.9 m away
    70° to starboard of the course passes 3.66 m abeam (> 2.8 m): no avoidance; one 6 m dead
    ahead passes 0 m abeam in 3 s: avoidance."""
    def run(buoy_rel_deg, dist):
        u = unit(buoys=((0.0, 60.0), (50.0, 90.0)))
        u.state.buoy_index = 1                           # B1 done; B2 the (masked) target
        heading = math.pi / 2
        a = heading + math.radians(buoy_rel_deg)
        b1 = (0.0, 60.0)
        boat_xy = (b1[0] - dist * math.cos(a), b1[1] - dist * math.sin(a))
        modules = []
        for k in range(3):
            t = 0.2 * k
            xy = (boat_xy[0], boat_xy[1] + 2.0 * t)
            boat = BoatState(t, *xy, heading, 0.0, 2.0, 0.0)
            modules.append(u.update(boat, scan_at(t, xy, heading, [(*b1, 0.8)])).module)
        return modules
    assert run(-70.0, 3.9 + 0.8) == ["circle"] * 3
    assert run(0.0, 6.0 + 0.8)[-1] == "avoid"


def test_the_boat_goes_on_round_the_buoy_when_the_next_target_lies_beyond_it():
    """B2 due east of B1: finishing B1's ccw orbit at its west point, the line to B2 crosses B1;
    the unit keeps circling B1 (masked) until the line clears it — by hand, on a 5 m orbit,
    the line to a far target clears a 2.8 m pass at about ±34° of B1's far side."""
    u = unit(buoys=((0.0, 50.0), (200.0, 50.0)))
    omega, t = 0.4, 0.0
    # fly one ccw lap from the west point (phase π) so that it completes near the west point again
    cmd = None
    while True:
        b = orbit_boat(t, (0.0, 50.0), 5.0, omega, phase0=math.pi)
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, [(0.0, 50.0, 0.8)]))
        t += 0.2
        if u.state.buoy_index == 1:
            break
    assert u.state.departing == 0 and any("leaving buoy B1" in e for e in cmd.events)
    assert cmd.module == "circle" and not cmd.obstacle    # B1 still masked while circled
    # going on round: the unit lets go once the line to B2 clears B1
    while u.state.departing is not None:
        b = orbit_boat(t, (0.0, 50.0), 5.0, omega, phase0=math.pi)
        cmd = u.update(b, scan_at(t, (b.x_m, b.y_m), b.heading_rad, [(0.0, 50.0, 0.8)]))
        t += 0.2
        assert t < 40.0
    phase = (math.pi + omega * (t - 0.2)) % (2 * math.pi)
    # released once (a) the line to B2 clears B1 by 2.8 m, where 5·|sin φ| first reaches 2.8 m
    # past the west point, φ = π + asin(2.8 / 5), and (b) the turn towards B2 (to port, B1's
    # side on a ccw orbit) is at most 45°: course φ + 90° against the bearing to B2
    def turn_deg(phi):
        x, y = 5.0 * math.cos(phi), 50.0 + 5.0 * math.sin(phi)
        d = math.atan2(50.0 - y, 200.0 - x) - (phi + math.pi / 2)
        return math.degrees(math.atan2(math.sin(d), math.cos(d)))
    line_clear = math.pi + math.asin(2.8 / 5.0)
    phis = np.arange(line_clear, 2 * math.pi, 1e-4)
    expected = next(p for p in phis if abs(turn_deg(p)) <= 45.0)
    assert expected > line_clear + 0.15                   # here the turn, not the line, decides
    assert phase == pytest.approx(expected, abs=0.09)     # to within one 0.2 s step of 0.4 rad/s
    assert any("clear of buoy B1" in e for e in cmd.events)


def test_departure_keeps_circling_while_the_next_target_needs_a_turn_across_the_buoy():
    """Boat at the buoy's west point on a cw orbit (heading north, buoy 5 m to starboard).
    Targets 30 m away at bearing β from the boat: the straight line passes the buoy at
    5·sin β (clear of 2.8 m for β > 34°), and the turn to them is β − 90°."""
    def departing(bearing_deg, **cfg):
        b = math.radians(bearing_deg)
        target = (-5.0 + 30.0 * math.cos(b), 50.0 + 30.0 * math.sin(b))
        u = unit(buoys=((0.0, 50.0), target), **cfg)
        boat = BoatState(0.0, -5.0, 50.0, math.pi / 2, 0.0, 2.0, -0.4)
        u.state.buoy_index = 1                                  # B1 just inspected, the target is B2
        u.state.last_inspected, u.state.departing_sign = 0, 1.0
        u.update(boat, scan_at(0.0, (-5.0, 50.0), math.pi / 2, [(0.0, 50.0, 0.8)]))
        return u.state.departing
    assert departing(40.0) == 0        # line clear (3.2 m) but a 50° turn towards the buoy: go on round
    assert departing(50.0) is None     # line clear (3.8 m), a 40° turn: leave
    assert departing(140.0) is None    # a 50° turn to port, away from the buoy: leave
    assert departing(20.0) == 0        # the line itself passes 1.7 m from the buoy
    assert departing(40.0, departure_turn_rad=math.pi) is None   # the line test alone would let it go


def test_a_buoy_well_astern_does_not_hold_the_boat_back():
    """Boat 7 m from B1, heading west-south-west away from it (B1 on the port quarter, 150° off
    the bow); the next target lies 50° to port. Same side and a turn over 45°, but turning to
    port swings the hull round a circle on its port beam, which a buoy 150° aft is not on."""
    def departing(buoy_off_bow_deg, **cfg):
        heading = math.radians(200.0)
        off = heading + math.radians(buoy_off_bow_deg)
        boat_xy = (0.0 - 7.0 * math.cos(off), 50.0 - 7.0 * math.sin(off))
        tgt = heading + math.radians(50.0)
        target = (boat_xy[0] + 40.0 * math.cos(tgt), boat_xy[1] + 40.0 * math.sin(tgt))
        u = unit(buoys=((0.0, 50.0), target), **cfg)
        boat = BoatState(0.0, *boat_xy, heading, 2.0 * math.cos(heading), 2.0 * math.sin(heading), 0.0)
        u.state.buoy_index = 1
        u.state.last_inspected, u.state.departing_sign = 0, 1.0
        u.update(boat, scan_at(0.0, boat_xy, heading, [(0.0, 50.0, 0.8)]))
        return u.state.departing
    assert departing(150.0) is None                        # astern: leave
    assert departing(150.0, departure_abaft_rad=math.pi) == 0   # without the rule it would go back round
    assert departing(100.0) == 0                           # just abaft the beam: still in the turn's way
