"""Observation builders shared by training and the runtime (paper §3.2.3, §3.3.3, §3.4).

Pure functions on scalars or numpy arrays, so the same code builds one observation on
the boat and thousands in the batched training environments.
"""

from __future__ import annotations

import math

import numpy as np

from runtime.conventions import wrap_angle
from runtime.constants import ORBIT_TOLERANCE_M

MIN_SPEED_FOR_COURSE_MPS = 0.1
"""Below this speed over ground the velocity direction is noise; the heading stands in (the
policies' θ_v, as they were trained)."""

CIRCLE_OBS_NAMES = ("theta_e", "d_e", "yaw_rate", "theta_total")
GOAL_OBS_NAMES = ("theta_e", "d_g", "yaw_rate")
MOTION_NAMES = ("x_local", "y_local", "psi_local", "vx_local", "vy_local", "yaw_rate")


def course_over_ground(vx_mps, vy_mps, heading_rad, min_speed_mps: float = MIN_SPEED_FOR_COURSE_MPS):
    """θ_v = atan2(ẏ, ẋ), the direction of the velocity over ground (§3.2.3).

    Falls back to the heading where the boat is slower than ``min_speed_mps`` (almost stopped,
    by default), where atan2 would return an arbitrary angle.
    """
    vx, vy = np.asarray(vx_mps, dtype=float), np.asarray(vy_mps, dtype=float)
    course = np.where(np.hypot(vx, vy) >= min_speed_mps, np.arctan2(vy, vx), heading_rad)
    return float(course) if course.ndim == 0 else course


def goal_bearing(x_m, y_m, goal_x_m, goal_y_m):
    """ψ_goal: azimuth of the goal seen from the boat, ENU, and the distance d_g (eq. 9–10)."""
    dx, dy = np.subtract(goal_x_m, x_m), np.subtract(goal_y_m, y_m)
    return np.arctan2(dy, dx), np.hypot(dx, dy)


def heading_error(course_rad, bearing_rad):
    """θ_e = (θ_v − ψ_goal + π) mod 2π − π: directed angle from the goal line to the course (eq. 9)."""
    return wrap_angle(np.subtract(course_rad, bearing_rad))


def update_orbit_angle(theta_total_rad, bearing_prev_rad, bearing_rad, d_e_m, tolerance_m=ORBIT_TOLERANCE_M):
    """θ_total accumulation of eq. 11.

    θ_total(t) = θ_total(t−1) + Δψ_goal(t) while |d_e(t)| ≤ D_t, else 0, with
    Δψ_goal = wrap(ψ_goal(t) − ψ_goal(t−1)). The paper's condition lost its absolute
    value bars in print; |d_e| is the reading that matches "within the tolerance range".
    Counter-clockwise orbits give a positive θ_total, clockwise ones negative.
    """
    delta = wrap_angle(np.subtract(bearing_rad, bearing_prev_rad))
    inside = np.abs(d_e_m) <= tolerance_m
    out = np.where(inside, np.add(theta_total_rad, delta), 0.0)
    return float(out) if out.ndim == 0 else out


def circle_observation(theta_e_rad, d_e_m, yaw_rate_rps, theta_total_rad):
    """[θ_e, d_e, r, θ_total] (§3.2.3), last axis."""
    return np.stack(np.broadcast_arrays(theta_e_rad, d_e_m, yaw_rate_rps, theta_total_rad), axis=-1).astype(np.float32)


def goal_observation(theta_e_rad, d_g_m, yaw_rate_rps):
    """[θ_e, d_g, r] (§3.2.3), last axis."""
    return np.stack(np.broadcast_arrays(theta_e_rad, d_g_m, yaw_rate_rps), axis=-1).astype(np.float32)


class OrbitProgress:
    """θ_total bookkeeping for one buoy (a small state machine around :func:`update_orbit_angle`),
    and the orbit's radial trim (:meth:`update_trim`)."""

    def __init__(self, tolerance_m: float = ORBIT_TOLERANCE_M):
        self.tolerance_m = tolerance_m
        self.theta_total_rad = 0.0
        self._bearing_prev_rad: float | None = None
        self.trim_m = 0.0
        """Added to d_e in the circle policy's observation: the integral of the cross-track error."""
        self._trim_t_s: float | None = None

    def update_trim(self, t_s: float, d_e_m: float, time_constant_s: float, limit_m: float,
                    band_m: float, settled: bool) -> float:
        """Integral action around the circle policy: trim += d_e·dt / time_constant_s, within ±limit_m.

        The policy was trained at one speed, with no wind and no waves. On a boat that runs
        faster or is set off, it holds a circle a steady distance off the orbit. The policy is
        then fed d_e + trim, and the trim grows until the boat's mean cross-track error is zero.
        The trim integrates only while ``settled`` (the orbit is under way, no avoidance), and
        d_e clipped to ±band_m. Otherwise it holds its value, so an entry or an avoidance
        manoeuvre does not wind it up. ``time_constant_s`` 0 turns the trim off."""
        if time_constant_s <= 0:
            return self.trim_m
        t_prev, self._trim_t_s = self._trim_t_s, float(t_s)
        if t_prev is None or not settled:
            return self.trim_m
        dt = min(max(float(t_s) - t_prev, 0.0), 1.0)   # a gap in the ticks is not integrated over
        error = min(max(float(d_e_m), -band_m), band_m)
        self.trim_m = float(np.clip(self.trim_m + error * dt / time_constant_s, -limit_m, limit_m))
        return self.trim_m

    def forget_bearing(self) -> None:
        """Start the next Δψ_goal afresh (after a gap in observation): θ_total is kept."""
        self._bearing_prev_rad = None

    def update(self, bearing_rad: float, d_e_m: float) -> float:
        if self._bearing_prev_rad is None:
            self._bearing_prev_rad = bearing_rad
        self.theta_total_rad = update_orbit_angle(self.theta_total_rad, self._bearing_prev_rad, bearing_rad,
                                                  d_e_m, self.tolerance_m)
        self._bearing_prev_rad = bearing_rad
        return self.theta_total_rad


# ------------------------------------------------------------ §3.4 local frame
def local_frame_rotation(theta_ref_rad):
    """Rotation angle φ = π/2 − θ_ref that turns the reference heading onto the local +y axis."""
    return math.pi / 2.0 - np.asarray(theta_ref_rad, dtype=float)


def rotate(x, y, angle_rad):
    """Rotate the vector (x, y) counter-clockwise by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return x * c - y * s, x * s + y * c


def to_local_frame(x_m, y_m, psi_rad, vx_mps, vy_mps, yaw_rate_rps, x_ref_m, y_ref_m, theta_ref_rad):
    """World motion vector → the avoidance module's local frame (§3.4, eq. 28–29).

    The local origin is the reference position and its +y axis the reference heading,
    which is how the avoidance environment starts every episode (origin, heading north).
    Returns [x', y', ψ', ẋ', ẏ', ψ̇'] on the last axis (float32); ψ' is wrapped to [-π, π)
    (the paper's "mod 2π" read with the project's single wrapping convention).
    """
    phi = local_frame_rotation(theta_ref_rad)
    xl, yl = rotate(np.subtract(x_m, x_ref_m), np.subtract(y_m, y_ref_m), phi)
    vxl, vyl = rotate(np.asarray(vx_mps, dtype=float), np.asarray(vy_mps, dtype=float), phi)
    psil = wrap_angle(np.asarray(psi_rad) + phi)
    return np.stack(np.broadcast_arrays(xl, yl, psil, vxl, vyl, yaw_rate_rps), axis=-1).astype(np.float32)


def mirror_local_motion(motion_local):
    """[x', y', ψ', ẋ', ẏ', ψ̇'] of :func:`to_local_frame` in the world mirrored about the
    reference axis (the local y axis): port and starboard swap, so a policy that turns to
    starboard here turns to port in the real world once its rudder is negated."""
    m = np.array(motion_local, dtype=np.float32, copy=True)
    m[..., 0] *= -1.0
    m[..., 2] = wrap_angle(np.pi - m[..., 2].astype(float))
    m[..., 3] *= -1.0
    m[..., 5] *= -1.0
    return m


def from_local_frame(motion_local, x_ref_m, y_ref_m, theta_ref_rad):
    """Inverse of :func:`to_local_frame`: [x', y', ψ', ẋ', ẏ', ψ̇'] → world (x, y, ψ, ẋ, ẏ, ψ̇)."""
    m = np.asarray(motion_local, dtype=float)
    phi = local_frame_rotation(theta_ref_rad)
    x, y = rotate(m[..., 0], m[..., 1], -phi)
    vx, vy = rotate(m[..., 3], m[..., 4], -phi)
    return x + x_ref_m, y + y_ref_m, wrap_angle(m[..., 2] - phi), vx, vy, m[..., 5]
