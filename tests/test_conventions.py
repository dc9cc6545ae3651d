"""Conventions: hand-computed angles, frames and geodesy."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from runtime import conventions as cv

PI = math.pi


@pytest.mark.parametrize("angle, expected", [
    (0.0, 0.0), (PI, -PI), (-PI, -PI), (3 * PI / 2, -PI / 2), (-3 * PI / 2, PI / 2),
    (2 * PI + 0.1, 0.1), (-2 * PI - 0.1, -0.1), (PI - 1e-9, PI - 1e-9), (-PI + 1e-9, -PI + 1e-9),
    (7 * PI, -PI), (101.0, 101.0 - 32 * PI),
])
def test_wrap_angle_hand_values(angle, expected):
    assert cv.wrap_angle(angle) == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_arrays_keep_shape():
    a = np.array([[0.0, PI], [-PI / 2, 5 * PI / 2]])
    np.testing.assert_allclose(cv.wrap_angle(a), [[0.0, -PI], [-PI / 2, PI / 2]], atol=1e-12)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a):
    w = cv.wrap_angle(a)
    assert -PI <= w < PI
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


# yaw clockwise from north (NED) vs heading counter-clockwise from east (ENU), every quadrant
@pytest.mark.parametrize("yaw_ned_deg, heading_enu_deg", [
    (0, 90), (45, 45), (90, 0), (135, -45), (180, -90), (225, -135), (270, -180), (315, 135), (-45, 135),
])
def test_heading_ned_enu_quadrants(yaw_ned_deg, heading_enu_deg):
    got = cv.heading_ned_to_enu(math.radians(yaw_ned_deg))
    assert got == pytest.approx(math.radians(heading_enu_deg), abs=1e-12)
    back = cv.heading_enu_to_ned(got)
    assert cv.wrap_angle(back - math.radians(yaw_ned_deg)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("vn, ve, vd, enu", [
    (1.0, 0.0, 0.0, (0.0, 1.0, 0.0)),     # northwards
    (0.0, 2.0, 0.0, (2.0, 0.0, -0.0)),    # eastwards
    (-1.0, -1.0, 0.5, (-1.0, -1.0, -0.5)),  # south-west and sinking
    (3.0, -4.0, 0.0, (-4.0, 3.0, 0.0)),   # north-west
])
def test_velocity_ned_enu(vn, ve, vd, enu):
    assert cv.velocity_ned_to_enu(vn, ve, vd) == pytest.approx(enu)
    assert cv.velocity_enu_to_ned(*enu) == pytest.approx((vn, ve, vd))


def test_yaw_rate_sign():
    # clockwise turn in NED (+0.3 rad/s) is a negative ENU yaw rate
    assert cv.yaw_rate_ned_to_enu(0.3) == pytest.approx(-0.3)
    assert cv.yaw_rate_enu_to_ned(-0.3) == pytest.approx(0.3)


def test_geodetic_round_trip_within_a_centimetre():
    lat0, lon0 = 22.25, 113.53
    rng = np.random.default_rng(1)
    for x, y in rng.uniform(-2000, 2000, size=(50, 2)):
        lat, lon = cv.enu_to_geodetic(x, y, lat0, lon0)
        x2, y2 = cv.geodetic_to_enu(lat, lon, lat0, lon0)
        assert math.hypot(x2 - x, y2 - y) < 0.01


def test_geodetic_small_offsets_match_the_ellipsoid_radii():
    # independent: WGS-84 meridian and prime-vertical radii of curvature at the origin
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    lat0 = math.radians(22.25)
    m_radius = a * (1 - e2) / (1 - e2 * math.sin(lat0) ** 2) ** 1.5
    n_radius = a / math.sqrt(1 - e2 * math.sin(lat0) ** 2)
    d = 1e-4  # degrees, about 11 m
    x, y = cv.geodetic_to_enu(22.25 + d, 113.53, 22.25, 113.53)
    assert y == pytest.approx(m_radius * math.radians(d), rel=1e-4) and abs(x) < 1e-3
    x, y = cv.geodetic_to_enu(22.25, 113.53 + d, 22.25, 113.53)
    assert x == pytest.approx(n_radius * math.cos(lat0) * math.radians(d), rel=1e-4) and abs(y) < 1e-3


def test_rudder_sign_and_normalisation():
    # + rudder = port turn = ArduRover negative steering (left)
    assert cv.rudder_to_steering(PI / 2) == pytest.approx(-1.0)
    assert cv.rudder_to_steering(-PI / 4) == pytest.approx(0.5)
    assert cv.rudder_to_steering(3.0) == pytest.approx(-1.0)  # saturates
    assert cv.steering_to_rudder(0.5) == pytest.approx(-PI / 4)
    assert cv.clip_rudder(-2.0) == pytest.approx(-PI / 2)


def test_pwm_mapping():
    assert cv.normalised_to_pwm(0.0) == 1500
    assert cv.normalised_to_pwm(1.0) == 1900
    assert cv.normalised_to_pwm(-0.5) == 1300
    assert cv.normalised_to_pwm(0.25, 1000, 1500, 2000) == 1625
    assert cv.pwm_to_normalised(1700) == pytest.approx(0.5)
    assert cv.pwm_to_normalised(900) == pytest.approx(-1.0)


@given(st.floats(-1, 1))
def test_pwm_round_trip(v):
    assert cv.pwm_to_normalised(cv.normalised_to_pwm(v)) == pytest.approx(v, abs=1.0 / 400 + 1e-9)
