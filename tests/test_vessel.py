"""Vessel dynamics against closed-form expectations of the model."""

import math

import numpy as np
import pytest

from sitl import vessel as V

PI = math.pi


def run(state, params, rudder, throttle=1.0, seconds=30.0, dt=V.CONTROL_PERIOD_S):
    for _ in range(int(round(seconds / dt))):
        state = V.step(state, params, rudder, throttle, dt)
    return state


def test_full_rudder_settles_to_predicted_yaw_rate():
    p = V.VesselParams()
    s = run(V.make_state(n=2), p, np.array([PI / 2, -PI / 2]), seconds=40)
    # hand value: K·u·δ with u = 2.0·(1 − 0.1) = 1.8 m/s → 0.35·1.8·π/2
    expected = 0.35 * 1.8 * PI / 2
    assert s[0, V.R] == pytest.approx(expected, rel=1e-6)
    assert s[1, V.R] == pytest.approx(-expected, rel=1e-6)
    assert s[0, V.U] == pytest.approx(1.8, rel=1e-6)
    # sway outwards of the turn: port turn → starboard (negative) sway of k_v·u·r
    assert s[0, V.V] == pytest.approx(-0.15 * 1.8 * expected, rel=1e-6)


def test_positive_rudder_turns_to_port():
    s = run(V.make_state(psi=PI / 2, u=2.0, n=1), V.VesselParams(), 0.3, seconds=1.0)
    assert s[0, V.R] > 0 and s[0, V.PSI] > PI / 2 and s[0, V.X] < 0  # heading north, bow swings west


def test_yaw_lags_rudder_by_the_nomoto_time_constant():
    # constant speed (no speed loss, started at hull speed): r(t) = r_ss (1 − e^{−t/T})
    p = V.VesselParams(turn_speed_loss=0.0, yaw_time_constant_s=0.8)
    s = run(V.make_state(u=2.0, n=1), p, 0.5, seconds=0.8)
    r_ss = 0.35 * 2.0 * 0.5
    assert s[0, V.R] == pytest.approx(r_ss * (1 - math.exp(-1.0)), rel=1e-9)


def test_zero_time_constant_turns_without_lag():
    p = V.VesselParams(turn_speed_loss=0.0, yaw_time_constant_s=0.0, sway_gain_s=0.0)
    s = V.step(V.make_state(u=2.0, n=1), p, 0.5)
    assert s[0, V.R] == pytest.approx(0.35 * 2.0 * 0.5)


def test_steady_turn_circle_radius():
    # no sway, no wind: ground track radius = u / r = 1/(K δ)
    p = V.VesselParams(sway_gain_s=0.0)
    delta = 0.6
    s = run(V.make_state(n=1), p, delta, seconds=30)
    xs, ys = [], []
    for _ in range(200):
        s = V.step(s, p, delta, dt_s=0.05, substeps=1)
        xs.append(s[0, V.X]); ys.append(s[0, V.Y])
    xs, ys = np.array(xs), np.array(ys)
    # algebraic circle fit
    A = np.c_[2 * xs, 2 * ys, np.ones_like(xs)]
    cx, cy, c = np.linalg.lstsq(A, xs**2 + ys**2, rcond=None)[0]
    radius = math.sqrt(c + cx**2 + cy**2)
    assert radius == pytest.approx(1 / (0.35 * delta), rel=2e-3)


def test_nominal_hull_can_fly_5m_and_10m_orbits():
    p = V.VesselParams()
    assert p.min_turn_radius_m() < 2.5  # 5 m orbit needs a third of full rudder, leaving margin for wind


@pytest.mark.parametrize("direction, sign_x, sign_y", [(0.0, 1, 0), (PI / 2, 0, 1), (PI, -1, 0)])
def test_wind_drift_direction(direction, sign_x, sign_y):
    p = V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=direction, leeway=0.3)
    s = run(V.make_state(n=1), p, 0.0, throttle=0.0, seconds=10)
    assert s[0, V.X] == pytest.approx(3.0 * sign_x, abs=1e-9)
    assert s[0, V.Y] == pytest.approx(3.0 * sign_y, abs=1e-9)
    vx, vy = V.world_velocity(s, p)
    assert (vx[0], vy[0]) == pytest.approx((0.3 * sign_x, 0.3 * sign_y), abs=1e-9)


def test_batch_step_matches_per_vessel_loop():
    rng = np.random.default_rng(3)
    n = 32
    params = V.VesselRandomisation().sample(rng, n)
    state = V.make_state(x=rng.uniform(-10, 10, n), y=rng.uniform(-10, 10, n), psi=rng.uniform(-PI, PI, n),
                         u=rng.uniform(0, 3, n), v=rng.uniform(-0.3, 0.3, n), r=rng.uniform(-1, 1, n))
    rudder = rng.uniform(-2, 2, n)
    throttle = rng.uniform(0, 1, n)
    for _ in range(5):
        a = V.step(state, params, rudder, throttle)
        b = V.step_loop(state, params, rudder, throttle)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
        state = a


def test_randomisation_covers_ardupilot_motorboat_at_cruise():
    # SIM_Sailboat.cpp: yaw rate = 2 v sin(35° s)/(1.8 sin 35°); small-s slope per unit speed
    # is 2/1.8 per unit steering = (2/1.8)/(π/2) per radian of our rudder
    k_motorboat = (2 / 1.8) / (PI / 2)
    r = V.VesselRandomisation()
    assert r.rudder_gain_per_m[0] <= k_motorboat <= r.rudder_gain_per_m[1]
    assert r.yaw_time_constant_s[0] == 0.0  # lag-free hull included
    assert r.hull_speed_mps[0] <= 2.0 <= r.hull_speed_mps[1]


def test_randomised_sample_within_ranges_and_seeded():
    rz = V.VesselRandomisation()
    a = rz.sample(np.random.default_rng(5), 100)
    b = rz.sample(np.random.default_rng(5), 100)
    np.testing.assert_array_equal(a.rudder_gain_per_m, b.rudder_gain_per_m)
    assert a.hull_speed_mps.min() >= 1.5 and a.hull_speed_mps.max() <= 3.0
    assert np.all(a.leeway == V.VesselParams().leeway)


def _orbit_rudder_numeric(speed_mps, gain, drift_mps, radius_m, n=4000):
    """Second implementation: walk a ground circle in the drift, crab so that the ground track
    stays tangent, differentiate the heading numerically, take the worst yaw rate."""
    phi = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    tangent = np.stack([-np.sin(phi), np.cos(phi)], 1)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    w = np.array([drift_mps, 0.0])
    crab = np.arcsin(-(normal @ w) / speed_mps)
    ground_speed = speed_mps * np.cos(crab) + tangent @ w
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]) + crab)
    yaw_rate = np.gradient(heading, phi) * ground_speed / radius_m
    return np.max(np.abs(yaw_rate)) / (gain * speed_mps)


@pytest.mark.parametrize("speed, gain, wind, radius", [(2.0, 0.35, 0.0, 5.0), (1.5, 0.2, 2.0, 5.0),
                                                       (3.0, 0.7, 1.0, 10.0), (1.7, 0.45, 1.3, 3.0)])
def test_orbit_hold_rudder_matches_a_numeric_crab_walk(speed, gain, wind, radius):
    p = V.VesselParams(hull_speed_mps=speed, rudder_gain_per_m=gain, wind_speed_mps=wind)
    expected = _orbit_rudder_numeric(speed, gain, wind * p.leeway, radius)
    assert float(p.orbit_hold_rudder_rad(radius)) == pytest.approx(expected, rel=1e-4)


def test_orbit_hold_rudder_by_hand():
    # no drift: the steady turn of radius R needs δ = 1/(K·R) (radius 1/(K·δ), module docstring)
    assert float(V.VesselParams(rudder_gain_per_m=0.35).orbit_hold_rudder_rad(5.0)) == pytest.approx(1 / 1.75)
    # 2 m/s wind × leeway 0.3 = 0.6 m/s drift on a 1.5 m/s hull: (1 + 0.4)² / (0.2 · 5) = 1.96 rad, past the stop
    p = V.VesselParams(hull_speed_mps=1.5, rudder_gain_per_m=0.2, wind_speed_mps=2.0, leeway=0.3)
    assert float(p.orbit_hold_rudder_rad(5.0)) == pytest.approx(1.96)
