"""LOS baseline (paper §4.2.2, Table 3): geometry, guidance, PD law and a full orbit."""

import math

import numpy as np
import pytest

from runtime import constants as C
from runtime.conventions import RUDDER_LIMIT_RAD
from sitl import vessel as V
from training.los import LOSCircleController, LOSParams, entry_angle, orbit_waypoints
from training.nav_env import NavVecEnv


def test_table_3_parameters():
    p = LOSParams()
    assert (p.lookahead_m, p.n_waypoints, p.tolerance_m, p.kp, p.kd) == (10.0, 24, 1.0, 3.0, 1.8)


def test_24_waypoints_on_the_circle_at_hand_checked_positions():
    wp = orbit_waypoints((1.0, 2.0), 5.0)
    assert wp.shape == (24, 2)
    np.testing.assert_allclose(np.hypot(wp[:, 0] - 1.0, wp[:, 1] - 2.0), 5.0)
    np.testing.assert_allclose(wp[0], (6.0, 2.0), atol=1e-12)                          # 0°
    np.testing.assert_allclose(wp[2], (1.0 + 5.0 * math.sqrt(3) / 2, 4.5), atol=1e-12)  # 30°
    np.testing.assert_allclose(wp[6], (1.0, 7.0), atol=1e-12)                          # 90°
    np.testing.assert_allclose(wp[12], (-4.0, 2.0), atol=1e-12)                        # 180°
    np.testing.assert_allclose(wp[18], (1.0, -3.0), atol=1e-12)                        # 270°
    # consecutive waypoints are 15° apart: chord 2R·sin(7.5°)
    chords = np.hypot(*(np.roll(wp, -1, axis=0) - wp).T)
    np.testing.assert_allclose(chords, 2 * 5.0 * math.sin(math.radians(7.5)))
    ctrl = LOSCircleController(2, [[1.0, 2.0], [-3.0, 0.0]], [5.0, 10.0])
    np.testing.assert_allclose(ctrl.waypoints(0), wp, atol=1e-12)
    np.testing.assert_allclose(ctrl.waypoints()[1], orbit_waypoints((-3.0, 0.0), 10.0), atol=1e-12)


def test_entry_point_is_the_tangent_point_from_outside():
    boat = np.array([-40.0, 0.0])
    for direction, tangent_dir_sign in (("ccw", 1.0), ("cw", -1.0)):
        phi = entry_angle(boat, (0.0, 0.0), 5.0, 0.0, direction)
        t = 5.0 * np.array([math.cos(phi), math.sin(phi)])
        assert np.dot(t - boat, t) == pytest.approx(0.0, abs=1e-9)        # the line boat→T touches the circle
        along = tangent_dir_sign * np.array([-math.sin(phi), math.cos(phi)])  # orbit direction at T
        assert np.dot((t - boat) / np.linalg.norm(t - boat), along) == pytest.approx(1.0)
    assert entry_angle(boat, (0, 0), 5.0, 0.0, "ccw") == pytest.approx(-(math.pi - math.acos(5 / 40)))


def test_entry_point_from_inside_is_the_chord_perpendicular_to_the_radius():
    boat = np.array([0.0, -2.0])
    phi = entry_angle(boat, (0.0, 0.0), 5.0, 0.0, "ccw")
    t = 5.0 * np.array([math.cos(phi), math.sin(phi)])
    assert np.dot(t - boat, boat) == pytest.approx(0.0, abs=1e-9)
    assert phi == pytest.approx(-math.pi / 2 + math.acos(2 / 5))
    # on the circle both readings agree: the entry is where the boat is
    assert entry_angle((5.0, 0.0), (0, 0), 5.0, 0.0, "cw") == pytest.approx(0.0, abs=1e-7)


def on_leg(start_xy, target):
    """A ccw controller around (0, 0), R = 5, whose active leg runs from ``start_xy`` to waypoint ``target``."""
    ctrl = LOSCircleController(1, (0.0, 0.0), 5.0)
    ctrl.leg_start[0], ctrl.target[0], ctrl.started[0] = start_xy, target, True
    return ctrl


def test_entry_leg_runs_from_the_boat_to_the_waypoint_nearest_the_tangent_point():
    ctrl = LOSCircleController(1, (0.0, 0.0), 5.0)
    ctrl.act(V.make_state(-40.0, 0.0, 0.0, 2.0, n=1), np.array([[2.0, 0.0]]))
    phi_t = entry_angle((-40.0, 0.0), (0.0, 0.0), 5.0, 0.0, "ccw")           # ≈ −97.2°
    assert ctrl.target[0] == round(math.degrees(phi_t) % 360 / 15) % 24 == 18  # 270°
    np.testing.assert_allclose(ctrl.leg_start[0], (-40.0, 0.0))


def test_waypoint_switch_within_the_tolerance():
    wp = orbit_waypoints((0.0, 0.0), 5.0)
    ctrl = on_leg(wp[4], 5)
    leg = wp[6] - wp[5]
    unit = leg / np.linalg.norm(leg)
    ctrl.guidance(V.make_state(*wp[5], 0.0, 2.0, n=1))          # on the waypoint: accepted
    assert ctrl.target[0] == 6                                  # the next leg is 1.31 m > R_a: one switch only
    np.testing.assert_allclose(ctrl.leg_start[0], wp[5])
    ctrl.guidance(V.make_state(*(wp[6] - 1.2 * unit), 0.0, 2.0, n=1))   # 1.2 m to go: not yet
    assert ctrl.target[0] == 6
    ctrl.guidance(V.make_state(*(wp[6] - 0.9 * unit), 0.0, 2.0, n=1))   # 0.9 m to go: switch
    assert ctrl.target[0] == 7
    # passing wide of a waypoint (3 m outside it) still switches once the leg is run
    ctrl.guidance(V.make_state(*(wp[7] * (8.0 / 5.0)), 0.0, 2.0, n=1))
    assert ctrl.target[0] == 8


def test_lookahead_law_and_pd_by_hand():
    start, target = np.array([-40.0, 0.0]), 18
    end = orbit_waypoints((0.0, 0.0), 5.0)[target]
    alpha = math.atan2(*(end - start)[::-1])
    right = start + 2.0 * np.array([math.sin(alpha), -math.cos(alpha)])   # 2 m to starboard of the leg
    chi_d, cross, leg_dir = on_leg(start, target).guidance(V.make_state(*right, 0.0, 2.0, n=1))
    assert leg_dir[0] == pytest.approx(alpha)
    assert cross[0] == pytest.approx(-2.0)
    assert chi_d[0] == pytest.approx(alpha + math.atan(2.0 / 10.0))      # steer back to port
    # PD on the course error, boat on the leg (χ_d = α): first act after a reset has no derivative
    ctrl = on_leg(start, target)
    state = V.make_state(*start, 0.0, 2.0, n=1)
    vel = lambda course: 2.0 * np.array([[math.cos(course), math.sin(course)]])  # noqa: E731
    assert ctrl.act(state, vel(alpha + 0.1))[0] == pytest.approx(3.0 * -0.1)
    assert ctrl.act(state, vel(alpha + 0.1))[0] == pytest.approx(3.0 * -0.1)   # error unchanged: derivative 0
    d_filtered = (1 - math.exp(-0.2 / 0.4)) * (-0.05 / 0.2)                     # error −0.1 → −0.15 in 0.2 s
    assert ctrl.act(state, vel(alpha + 0.15))[0] == pytest.approx(3.0 * -0.15 + 1.8 * d_filtered)
    assert ctrl.act(state, vel(alpha + 2.0))[0] == -RUDDER_LIMIT_RAD          # saturates


def test_rudder_is_clipped_and_batch_matches_single_boats():
    rng = np.random.default_rng(0)
    n = 6
    centers = rng.uniform(-20, 20, (n, 2))
    dirs = ["ccw", "cw", "ccw", "cw", "cw", "ccw"]
    batch = LOSCircleController(n, centers, 5.0, direction=dirs)
    singles = [LOSCircleController(1, centers[i], 5.0, direction=dirs[i]) for i in range(n)]
    for _ in range(50):
        state = V.make_state(*rng.uniform(-30, 30, (2, n)), rng.uniform(-math.pi, math.pi, n), 2.0, n=n)
        vel = rng.normal(size=(n, 2))
        out = batch.act(state, vel)
        assert np.all(np.abs(out) <= RUDDER_LIMIT_RAD)
        for i, s in enumerate(singles):
            assert s.act(state[i:i + 1], vel[i:i + 1])[0] == pytest.approx(out[i])


def fly(direction, radius=5.0, start=(-40.0, -30.0, math.pi / 2), wind=0.0, steps=1000):
    env = NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, orbit_radius_m=radius, max_steps=steps)
    env.reset()
    env.set_state(0, V.make_state(*start, 2.0, n=1)[0], (0.0, 0.0), params=V.VesselParams(wind_speed_mps=wind))
    ctrl = LOSCircleController(1, env.goal_xy, radius, direction=direction)
    d_e, theta = [], []
    for _ in range(steps):
        rudder = ctrl.act(env.state, V.world_velocity(env.state, env.params))
        _, _, term, trunc, info = env.step(rudder)
        final = info.get("final_obs")
        obs = final if final is not None else env.observe()
        d_e.append(float(obs[0, 1]))
        theta.append(float(obs[0, 3]))
        if term[0] or trunc[0]:
            return info, np.array(d_e), np.array(theta)
    raise AssertionError("episode did not end")


@pytest.mark.parametrize("direction", ["ccw", "cw"])
@pytest.mark.parametrize("radius", [5.0, 10.0])
def test_los_flies_a_full_orbit_with_the_nominal_hull(direction, radius):
    info, d_e, theta = fly(direction, radius)
    assert info["success"][0] and not info["collision"][0]
    assert abs(theta[-1]) >= C.ORBIT_COMPLETE_RAD
    assert np.sign(theta[-1]) == (1 if direction == "ccw" else -1)
    steady = np.flatnonzero(np.abs(theta) >= math.pi / 2)
    rms = float(np.sqrt(np.mean(d_e[steady[0]:] ** 2)))
    assert rms < 1.0
    assert rms < C.ORBIT_TOLERANCE_M


def test_los_recovers_from_inside_the_orbit_in_wind():
    info, d_e, _ = fly("ccw", 5.0, start=(0.0, -2.0, 0.0), wind=1.0)
    assert info["success"][0] and not info["collision"][0]


def test_reset_picks_a_new_entry_waypoint():
    ctrl = LOSCircleController(1, (0.0, 0.0), 5.0)
    ctrl.act(V.make_state(-40.0, 0.0, 0.0, 2.0, n=1), np.array([[2.0, 0.0]]))
    west = int(ctrl.target[0])
    ctrl.reset(0)
    ctrl.act(V.make_state(40.0, 0.0, math.pi, 2.0, n=1), np.array([[-2.0, 0.0]]))
    assert int(ctrl.target[0]) == (west + 12) % 24
