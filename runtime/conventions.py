"""Frames, angles and the rudder: the one implementation of each conversion.

World frame: local ENU in metres (x east, y north), heading ψ counter-clockwise from
east (ψ = π/2 is north), as in the paper (§2.1). MAVLink is NED with yaw clockwise
from north; the conversion happens here and only here (docs/interfaces.md, Conventions).

Rudder: policies output δ ∈ [-π/2, π/2] rad (paper §3.2.2); positive δ turns the
bow to port (positive yaw rate in ENU). ArduRover's normalised steering is the
opposite sign (positive = turn right), handled by :func:`rudder_to_steering`.

Every function accepts scalars or numpy arrays (broadcasting).
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d

TWO_PI = 2.0 * math.pi
RUDDER_LIMIT_RAD = math.pi / 2.0
"""Rudder saturation of the policies, §3.2.2."""


def wrap_angle(angle_rad):
    """Wrap an angle to [-π, π). The paper's ``(a + π) mod 2π − π`` (eq. 9)."""
    wrapped = np.mod(np.asarray(angle_rad, dtype=float) + math.pi, TWO_PI) - math.pi
    # np.mod can return exactly 2π for tiny negative inputs through rounding.
    wrapped = np.where(wrapped >= math.pi, wrapped - TWO_PI, wrapped)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


# ---------------------------------------------------------------- ENU <-> NED
def heading_ned_to_enu(yaw_ned_rad):
    """MAVLink yaw (clockwise from north) → ENU heading ψ (counter-clockwise from east)."""
    return wrap_angle(math.pi / 2.0 - np.asarray(yaw_ned_rad, dtype=float))


def heading_enu_to_ned(heading_enu_rad):
    """ENU heading ψ → MAVLink yaw (clockwise from north), wrapped to [-π, π)."""
    return wrap_angle(math.pi / 2.0 - np.asarray(heading_enu_rad, dtype=float))


def yaw_rate_ned_to_enu(yaw_rate_ned_rps):
    """Yaw rate about NED down (clockwise positive) → about ENU up (counter-clockwise positive)."""
    return -yaw_rate_ned_rps


yaw_rate_enu_to_ned = yaw_rate_ned_to_enu  # the map is its own inverse


def velocity_ned_to_enu(v_north, v_east, v_down=0.0):
    """NED velocity components → ENU (east, north, up)."""
    return v_east, v_north, -v_down


def velocity_enu_to_ned(v_east, v_north, v_up=0.0):
    """ENU velocity components → NED (north, east, down)."""
    return v_north, v_east, -v_up


# ------------------------------------------------------- geodetic <-> local ENU
def geodetic_to_enu(lat_deg, lon_deg, origin_lat_deg, origin_lon_deg, alt_m=0.0, origin_alt_m=0.0):
    """WGS-84 latitude/longitude (degrees) → local ENU (x east, y north) metres around an origin.

    Returns ``(x, y)``; the up component is dropped (the boat lives on the water plane).
    """
    e, n, _u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, origin_lat_deg, origin_lon_deg, origin_alt_m)
    return e, n


def enu_to_geodetic(x_m, y_m, origin_lat_deg, origin_lon_deg, origin_alt_m=0.0):
    """Local ENU (x east, y north) metres → WGS-84 ``(lat_deg, lon_deg)``."""
    lat, lon, _alt = pymap3d.enu2geodetic(x_m, y_m, 0.0, origin_lat_deg, origin_lon_deg, origin_alt_m)
    return lat, lon


def heading_to_quaternion(heading_rad) -> tuple[float, float, float, float]:
    """ENU heading ψ (a rotation about +z, counter-clockwise from east) → unit quaternion (x, y, z, w)."""
    half = 0.5 * float(heading_rad)
    return 0.0, 0.0, math.sin(half), math.cos(half)


# ------------------------------------------------------------------- rudder
def clip_rudder(rudder_rad):
    """Saturate a rudder angle to the policies' range [-π/2, π/2]."""
    return np.clip(rudder_rad, -RUDDER_LIMIT_RAD, RUDDER_LIMIT_RAD)


def rudder_to_steering(rudder_rad):
    """Policy rudder δ (rad, + = port) → ArduRover normalised steering in [-1, 1] (+ = starboard)."""
    return -np.clip(np.asarray(rudder_rad, dtype=float) / RUDDER_LIMIT_RAD, -1.0, 1.0)


def steering_to_rudder(steering):
    """ArduRover normalised steering (+ = starboard) → rudder δ (rad, + = port). Inverse of the above."""
    return -np.clip(np.asarray(steering, dtype=float), -1.0, 1.0) * RUDDER_LIMIT_RAD


def normalised_to_pwm(value, pwm_min_us=1100, pwm_trim_us=1500, pwm_max_us=1900):
    """Normalised channel value in [-1, 1] → RC PWM (µs), asymmetric ranges around trim allowed."""
    value = np.clip(np.asarray(value, dtype=float), -1.0, 1.0)
    pwm = np.where(value >= 0, pwm_trim_us + value * (pwm_max_us - pwm_trim_us),
                   pwm_trim_us + value * (pwm_trim_us - pwm_min_us))
    pwm = np.rint(pwm).astype(int)
    return int(pwm) if pwm.ndim == 0 else pwm


def pwm_to_normalised(pwm_us, pwm_min_us=1100, pwm_trim_us=1500, pwm_max_us=1900):
    """RC PWM (µs) → normalised channel value in [-1, 1]. Inverse of :func:`normalised_to_pwm`."""
    pwm = np.asarray(pwm_us, dtype=float)
    value = np.where(pwm >= pwm_trim_us, (pwm - pwm_trim_us) / (pwm_max_us - pwm_trim_us),
                     (pwm - pwm_trim_us) / (pwm_trim_us - pwm_min_us))
    value = np.clip(value, -1.0, 1.0)
    return float(value) if value.ndim == 0 else value


def parse_pwm(text: str) -> tuple[int, int, int]:
    """``MIN,TRIM,MAX`` in µs, as ``--pwm`` takes it; ValueError with the reason otherwise."""
    try:
        pwm = tuple(int(v) for v in text.split(","))
    except ValueError:
        pwm = ()
    if len(pwm) != 3 or not pwm[0] < pwm[1] < pwm[2]:
        raise ValueError(f"--pwm expects min,trim,max with min < trim < max, got {text!r}")
    return pwm
