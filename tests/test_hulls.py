"""Hull presets of the mock autopilot against hand-computed values (sitl/hulls.py, ArduRover SITL facts in docs/interfaces.md)."""

import math

import numpy as np
import pytest

from runtime.conventions import RUDDER_LIMIT_RAD, heading_enu_to_ned
from sitl import hulls as H
from sitl.vessel import PSI, R, U, V, X, Y, VesselParams


def run(hull, servo1, servo3, seconds, state=None, dt=0.02):
    state = hull.make_state() if state is None else state
    trace = [state]
    for _ in range(int(round(seconds / dt))):
        state = hull.step(state, servo1, servo3, dt)
        trace.append(state)
    return state, np.concatenate(trace)


# ------------------------------------------------------------- RC -> servo arithmetic
def test_dead_zone_at_rc_1549_gives_servo_1520():
    # hand: 1500 + 500·(49 − 30)/470 = 1520.2 → 1520, on the steering and the throttle channel
    assert H.manual_rc_to_servo(1549, H.STEERING_HIGH) == 1520
    assert H.manual_rc_to_servo(1549, H.THROTTLE_HIGH) == 1520
    assert H.manual_rc_to_servo(1451, H.STEERING_HIGH) == 1480


def test_dead_zone_band_and_ends():
    for rc in (1471, 1500, 1529, 1530, 1470):
        assert H.manual_rc_to_servo(rc) == 1500
    assert H.manual_rc_to_servo(2000) == 2000 and H.manual_rc_to_servo(1000) == 1000
    assert H.manual_rc_to_servo(2200) == 2000          # RC input is clamped to RC_MAX


def test_truncation_rounds_towards_trim_like_arduPilot():
    # hand: 1500 ± 500·170/470 = 1500 ± 180.85; control_in int16 then uint16 offset → 1680 / 1320
    assert H.manual_rc_to_servo(1700) == 1680
    assert H.manual_rc_to_servo(1300) == 1320
    # throttle percent: int(100·70/470) = 14 % → 1500 + 14·5 = 1570
    assert H.rc_to_control_in(1600, H.THROTTLE_HIGH) == 14
    assert H.manual_rc_to_servo(1600, H.THROTTLE_HIGH) == 1570


def test_rc_arithmetic_accepts_arrays():
    out = H.manual_rc_to_servo(np.array([1000, 1549, 1700]))
    assert list(out) == [1000, 1520, 1680]


# ------------------------------------------------------------- ArduPilot SITL motorboat
def test_ardurover_settles_to_3_7_mps_at_servo3_1570():
    hull = H.make_hull("ardurover")
    state, _ = run(hull, 1500, 1570, 20.0)
    assert state[0, U] == pytest.approx(math.sqrt(0.2 * 70), rel=1e-4)     # hand: sqrt(14) = 3.742
    assert H.ardurover_steady_speed_mps(1570) == pytest.approx(3.7417, abs=1e-4)
    assert H.ardurover_steady_speed_mps(1785) == pytest.approx(math.sqrt(57.0), rel=1e-9)  # 7.55
    assert H.ardurover_steady_speed_mps(1520) == pytest.approx(2.0)


def test_ardurover_full_steering_circle_is_1_8_m():
    hull = H.make_hull("ardurover")
    state, trace = run(hull, 2000, 1570, 20.0)
    v, r = state[0, U], state[0, R]
    assert 2.0 * v / abs(r) == pytest.approx(1.8, rel=1e-6)               # diameter = 2·v/|ψ̇|
    last = trace[-300:]                                                    # 6 s: several laps
    assert np.ptp(last[:, X]) == pytest.approx(1.8, rel=0.02)
    assert np.ptp(last[:, Y]) == pytest.approx(1.8, rel=0.02)
    assert H.ardurover_turn_circle_m(1.0) == pytest.approx(1.8)
    # half steering: 1.8·sin 35°/sin 17.5° = 3.433 m
    assert H.ardurover_turn_circle_m(0.5) == pytest.approx(1.8 * math.sin(math.radians(35)) /
                                                           math.sin(math.radians(17.5)))


def test_ardurover_yaw_rate_sign_positive_steering_turns_clockwise():
    hull = H.make_hull("ardurover")
    moving, _ = run(hull, 1500, 1570, 10.0)             # heading north (MAVLink yaw 0) at 3.7 m/s
    assert heading_enu_to_ned(moving[0, PSI]) == pytest.approx(0.0, abs=1e-12)
    state, _ = run(hull, 1750, 1570, 0.6, state=moving)   # 0.6 s: 7.5 of the yaw lag's 0.08 s time constants
    assert state[0, R] < 0                                # ENU: clockwise is negative
    assert 0 < heading_enu_to_ned(state[0, PSI]) < 1.5    # NED yaw grows: turned right, towards east
    assert state[0, X] > 0                                # ... and moved east of the track
    # yaw rate 360·v/(π·d) °/s at s = 0.5
    speed = state[0, U]
    d = 1.8 * math.sin(math.radians(35)) / math.sin(math.radians(17.5))
    assert -state[0, R] == pytest.approx(math.radians(360 * speed / (math.pi * d)), rel=1e-3)
    assert H.ardurover_yaw_rate_ned_rps(-0.5, speed) == pytest.approx(-H.ardurover_yaw_rate_ned_rps(0.5, speed))


def test_ardurover_turns_after_its_measured_lag_and_does_not_turn_at_rest():
    hull = H.make_hull("ardurover")
    state, _ = run(hull, 2000, 1500, 2.0)
    assert state[0, R] == 0 and state[0, PSI] == pytest.approx(hull.make_state()[0, PSI])
    moving, _ = run(hull, 1500, 1570, 20.0)
    turned = hull.step(moving, 2000, 1570, 0.02)
    steady_r = 2.0 * turned[0, U] / 1.8                  # full steering: the 1.8 m circle, 2·v/d
    # first order with T = 0.08 s (fitted to ArduRover SITL traces): 1 − e^(−0.02/0.08) after 0.02 s
    assert abs(turned[0, R]) / steady_r == pytest.approx(1.0 - math.exp(-0.02 / 0.08), rel=1e-3)
    settled, _ = run(hull, 2000, 1570, 1.0, state=turned)
    assert 2.0 * settled[0, U] / abs(settled[0, R]) == pytest.approx(1.8, rel=1e-4)
    at_once = H.ardurover_step(moving, 2000, 1570, 0.02, H.ArduRoverBoatParams(yaw_lag_s=0.0))
    assert 2.0 * at_once[0, U] / abs(at_once[0, R]) == pytest.approx(1.8, rel=1e-6)   # the source's equations


def test_ardurover_quadratic_coast_down():
    hull = H.make_hull("ardurover")
    v0 = math.sqrt(14.0)
    state = hull.make_state()
    state[0, U] = v0
    state, _ = run(hull, 1500, 1500, 4.0, state=state)
    # m·dv/dt = −0.5·v² → v(t) = v0/(1 + v0·t/4)
    assert state[0, U] == pytest.approx(v0 / (1 + v0 * 4.0 / 4.0), rel=0.01)


def test_ardurover_ignores_wind_and_never_slips():
    calm, windy = H.make_hull("ardurover"), H.make_hull("ardurover", wind_speed_mps=5.0, wind_direction_rad=1.0)
    a, _ = run(calm, 1800, 1600, 10.0)
    b, trace = run(windy, 1800, 1600, 10.0)
    np.testing.assert_array_equal(a, b)
    assert np.all(trace[:, V] == 0)


def test_ardurover_step_is_batched():
    states = np.repeat(H.ArduRoverHull().make_state(), 3, axis=0)
    out = H.ardurover_step(states, np.array([1500, 1750, 1250]), 1570, 1.0)
    assert out.shape == (3, 6)
    assert out[1, R] < 0 < out[2, R] and out[0, R] == 0
    assert out[1, R] == pytest.approx(-out[2, R])


# ------------------------------------------------------------- ours (sitl.vessel)
def test_ours_maps_servos_to_rudder_and_speed_matched_throttle():
    hull = H.make_hull("ours")
    rudder, thr = hull.controls(2000, 1520)
    assert rudder == pytest.approx(-RUDDER_LIMIT_RAD) and thr == pytest.approx(1.0)   # 1520 µs = 2 m/s = full
    rudder, thr = hull.controls(1500, 1500)
    assert rudder == 0 and thr == 0
    assert hull.controls(1000, 1505)[1] == pytest.approx(math.sqrt(0.2 * 5) / 2.0)       # 1 m/s of 2
    assert hull.controls(1500, 1200)[1] == 0                                              # no astern
    linear = H.make_hull("ours", throttle_map="linear")
    assert linear.controls(1500, 1750)[1] == pytest.approx(0.5)


def test_ours_turns_right_with_servo1_above_trim_and_reaches_hull_speed():
    hull = H.make_hull("ours")
    straight, _ = run(hull, 1500, 1600, 20.0)
    assert straight[0, U] == pytest.approx(VesselParams().hull_speed_mps, rel=1e-3)
    turning, _ = run(hull, 1750, 1600, 5.0)
    assert turning[0, R] < 0


def test_ours_feels_the_wind():
    hull = H.make_hull("ours", wind_speed_mps=1.0, wind_direction_rad=0.0)   # blowing towards east
    state, _ = run(hull, 1500, 1500, 10.0)
    assert state[0, X] == pytest.approx(0.3 * 10.0, rel=1e-6) and state[0, Y] == pytest.approx(0.0, abs=1e-9)


def test_make_hull_rejects_unknown_names():
    with pytest.raises(ValueError):
        H.make_hull("catamaran")
