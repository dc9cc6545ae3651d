"""LOS (line-of-sight) baseline for circular navigation (paper §4.2.2, Table 3).

The paper compares its PPO circle policy with "the traditional LOS navigation algorithm"
(§4.2.2, Figure 19) and gives only the parameters of Table 3. This module is the
textbook scheme those parameters describe (Fossen, *Handbook of Marine Craft
Hydrodynamics and Motion Control*, ch. 10 & 12: waypoint LOS guidance with a PD course
autopilot), batched over N boats and in pure numpy.

How Table 3 maps to the implementation
======================================

=========================  ======  =========================================================
Table 3                    value   here
=========================  ======  =========================================================
Number of waypoints        24      the orbit of radius R around the buoy is the closed
                                   polygon through 24 waypoints ``c + R·(cos φ_k, sin φ_k)``,
                                   15° apart (:func:`orbit_waypoints`), visited in the
                                   orbit direction (ccw: increasing φ, cw: decreasing)
Lookahead distance Δ       10 m    lookahead-based LOS on the active leg p_{k−1} → p_k:
                                   χ_d = α_k + atan(−e/Δ), α_k the leg direction and e the
                                   cross-track error, positive to the left of the leg
Path following tolerance   1.0 m   acceptance radius R_a of the waypoint switch: go to the
                                   next waypoint when the boat is within R_a of the active
                                   one, or when its along-track distance still to go on the
                                   leg is ≤ R_a (Fossen's two switching tests; the second
                                   implies the first and also catches a boat that passes
                                   wide of a waypoint, which would otherwise hold on to a
                                   leg for ever)
K_P                        3.0     rudder δ = K_P·χ̃ + K_D·dχ̃/dt (filtered, see below),
                                   χ̃ = wrap(χ_d − χ),
K_D                        1.8     χ the course over ground atan2(ẏ, ẋ) (the same velocity
                                   direction the PPO policies see, §3.2.3); δ is clipped
                                   to the rudder range ±π/2 (§3.2.2); positive δ turns to
                                   port (docs/interfaces.md, frames)
=========================  ======  =========================================================

Choices the paper leaves open (written down here and in the evaluation report):

* **Derivative.** dχ̃/dt is the backward difference of the course error over one
  control period, *including* the step of χ_d at each waypoint switch, passed through a
  first-order low-pass filter of time constant ``derivative_filter_s`` = 0.4 s (two
  control periods; not in Table 3 — the usual filtered derivative of a PD autopilot,
  Fossen §12.2). Why this reading:

  - On a polygon the desired course is piecewise constant, so a kick-free derivative —
    or the yaw rate as the derivative, −K_D·r — is a pure damping term that opposes the
    steady turn of the orbit (−1.8·0.4 rad/s ≈ −0.7 rad of rudder on a 5 m orbit at
    2 m/s): on the nominal hull it holds the boat ≈ 1.5 m outside a 5 m orbit.
  - The unfiltered difference carries the turn through the kicks at the switches, but
    a 15° step over 0.2 s asks for 1.8·0.26/0.2 ≈ 2.4 rad, which the ±π/2 rudder clips
    every leg; the clipped part of the kick is lost and the boat settles ≈ 0.7 m
    outside the orbit — beyond D_t = 0.5 m, so it never completes the θ_total lap.
  - Filtered, the kick is spread over a few periods and not clipped; the derivative
    then averages to zero on the steady orbit and the boat stays within ≈ 0.1 m
    (nominal hull, no wind) of the circle. The residual ripple of the switching — a yaw
    rate that pulses at every waypoint — is the "trajectory oscillation" the paper
    reports for waypoint-discretised LOS (§1, §4.2.2).

  ``derivative_filter_s = 0`` gives the plain difference. The first act after a reset
  has no previous error and uses a zero derivative.
* **Entry waypoint.** The boat joins the polygon at the waypoint nearest to the point
  where a straight line from the boat meets the circle most tangentially in the orbit
  direction: from outside (d > R) the tangent point φ_T = α ± acos(R/d), from inside
  (d < R) the exit point of the chord perpendicular to the radius, φ_T = α ± acos(d/R)
  (α the boat's bearing seen from the buoy, + for ccw, − for cw; both meet at φ_T = α on
  the circle). The first leg runs from the boat's position at reset to that waypoint;
  after it the legs follow the polygon. A boat on the buoy's centre uses its heading.
* **Waypoint-switch lead.** With the along-track test the desired course switches to the
  next leg R_a before each waypoint, so on average it leads the boat's position on the
  orbit by about R_a/R rad. For a P-dominated course loop that lead is what cancels the
  steady course lag K_P·χ̃ = δ_orbit ≈ 1/(K·R) of a Nomoto hull; with the nominal hull
  (K = 0.35 /(m·rad)) both are ≈ 0.2 rad at R = 5 m and ≈ 0.1 rad at R = 10 m, so the
  baseline orbits close to the circle. Hulls with a weaker rudder orbit outside it (the
  baseline has no integral action).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.conventions import clip_rudder, wrap_angle
from sitl.vessel import CONTROL_PERIOD_S, PSI

DIRECTIONS = ("ccw", "cw")


@dataclass(frozen=True)
class LOSParams:
    """The paper's Table 3 (§4.2.2)."""

    lookahead_m: float = 10.0
    """Δ: lookahead distance of the LOS guidance law."""
    n_waypoints: int = 24
    """Waypoints on the orbit circle."""
    tolerance_m: float = 1.0
    """R_a: path-following tolerance, the acceptance radius of the waypoint switch."""
    kp: float = 3.0
    """Proportional gain on the course error (rad of rudder per rad)."""
    kd: float = 1.8
    """Derivative gain on the course error (rad of rudder per rad/s)."""
    derivative_filter_s: float = 0.4
    """Time constant of the first-order filter on the derivative (not in Table 3; 0 = none)."""


def orbit_waypoints(center_xy, radius_m: float, n_waypoints: int = 24, phase_rad: float = 0.0) -> np.ndarray:
    """The ``n`` waypoints ``c + R·(cos φ_k, sin φ_k)``, φ_k = phase + 2πk/n, counter-clockwise order.

    ``center_xy`` (2,) gives an (n, 2) array; (N, 2) centres give (N, n, 2).
    """
    c = np.asarray(center_xy, dtype=float)
    phi = phase_rad + 2.0 * math.pi * np.arange(n_waypoints) / n_waypoints
    ring = np.stack([np.cos(phi), np.sin(phi)], axis=-1) * radius_m
    return c[..., None, :] + ring


def direction_sign(direction, n: int | None = None) -> np.ndarray:
    """"ccw" → +1, "cw" → −1; a sequence of them (one per boat) → an int array."""
    names = [direction] if isinstance(direction, str) else list(direction)
    bad = [d for d in names if d not in DIRECTIONS]
    if bad:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {bad[0]!r}")
    sign = np.array([1 if d == "ccw" else -1 for d in names], dtype=int)
    if n is not None:
        if sign.size not in (1, n):
            raise ValueError(f"need one direction or {n}, got {sign.size}")
        sign = np.broadcast_to(sign, (n,)).copy()
    return sign if not isinstance(direction, str) or n is not None else sign[0]


def entry_angle(boat_xy, center_xy, radius_m, heading_rad, direction="ccw"):
    """Angle φ_T on the orbit (seen from the buoy) where the boat joins it (module docstring).

    ``direction`` is "ccw", "cw", or a ±1 array (one sign per boat).
    """
    sign = direction_sign(direction) if isinstance(direction, str) else np.asarray(direction, dtype=float)
    boat_xy, center_xy = np.asarray(boat_xy, float), np.asarray(center_xy, float)
    rel = boat_xy - center_xy
    d = np.hypot(rel[..., 0], rel[..., 1])
    radius = np.broadcast_to(np.asarray(radius_m, float), d.shape)
    at_centre = d < 1e-6
    # on the centre: the chord straight ahead along the heading
    alpha = np.where(at_centre, np.asarray(heading_rad, float) - sign * math.pi / 2, np.arctan2(rel[..., 1], rel[..., 0]))
    ratio = np.where(d > radius, radius / np.maximum(d, 1e-12), d / np.maximum(radius, 1e-12))
    return wrap_angle(alpha + sign * np.arccos(np.clip(ratio, 0.0, 1.0)))


class LOSCircleController:
    """Batched waypoint-LOS + PD course controller orbiting N buoys (see the module docstring).

    ``act(state, velocity_xy)`` takes the (N, 6) vessel state (x, y, ψ, u, v, r) and the
    velocity over ground (N, 2) — or the ``(vx, vy)`` tuple of
    :func:`sitl.vessel.world_velocity` — and returns the rudder (N,) in rad. The
    controller keeps per-boat state (active waypoint, start of the active leg, previous
    course error); ``reset(i)`` forgets it so that the next ``act`` picks a new entry
    waypoint from where boat ``i`` then is.
    """

    def __init__(self, n: int, centers_xy, radius_m, params: LOSParams | None = None,
                 direction="ccw", dt_s: float = CONTROL_PERIOD_S):
        self.n, self.params, self.dt_s = n, params or LOSParams(), dt_s
        self.sign = direction_sign(direction, n)      # +1 ccw, −1 cw, per boat
        self.centers_xy = np.broadcast_to(np.asarray(centers_xy, dtype=float), (n, 2)).copy()
        self.radius_m = np.broadcast_to(np.asarray(radius_m, dtype=float), (n,)).copy()
        self.target = np.zeros(n, dtype=int)          # index of the active waypoint p_k
        self.leg_start = np.zeros((n, 2))             # p_{k−1} (the boat's position on the entry leg)
        self.prev_error = np.full(n, np.nan)          # course error of the previous act, NaN after a reset
        self.d_error = np.zeros(n)                    # filtered derivative of the course error
        self.started = np.zeros(n, dtype=bool)
        self.switches = np.zeros(n, dtype=int)        # waypoint switches since the reset (diagnostics)

    # ------------------------------------------------------------------ set-up
    def waypoints(self, i: int | None = None) -> np.ndarray:
        """Waypoints of boat ``i`` (24, 2), or of all boats (N, 24, 2); counter-clockwise order."""
        n_wp = self.params.n_waypoints
        if i is None:
            return self._wp(np.arange(self.n)[:, None], np.arange(n_wp)[None, :])
        return self._wp(np.full(n_wp, i), np.arange(n_wp))

    def _wp(self, i, k) -> np.ndarray:
        phi = 2.0 * math.pi * np.mod(k, self.params.n_waypoints) / self.params.n_waypoints
        ring = np.stack([np.cos(phi), np.sin(phi)], axis=-1) * self.radius_m[i][..., None]
        return self.centers_xy[i] + ring

    @property
    def direction(self) -> list[str]:
        return ["ccw" if s > 0 else "cw" for s in self.sign]

    def set_target(self, i, center_xy, radius_m: float | None = None, direction: str | None = None) -> None:
        """Move boat(s) ``i``'s orbit (new buoy, radius or direction) and reset them."""
        self.centers_xy[i] = center_xy
        if radius_m is not None:
            self.radius_m[i] = radius_m
        if direction is not None:
            self.sign[i] = direction_sign(direction)
        self.reset(i)

    def reset(self, i=None) -> None:
        """Forget the controller state of boat(s) ``i`` (all when None)."""
        idx = np.arange(self.n) if i is None else np.atleast_1d(i)
        self.started[idx] = False
        self.prev_error[idx] = np.nan
        self.d_error[idx] = 0.0
        self.switches[idx] = 0

    def _start(self, idx: np.ndarray, state: np.ndarray) -> None:
        n_wp = self.params.n_waypoints
        phi = entry_angle(state[idx, :2], self.centers_xy[idx], self.radius_m[idx], state[idx, PSI], self.sign[idx])
        self.target[idx] = np.mod(np.rint(phi / (2.0 * math.pi / n_wp)).astype(int), n_wp)
        self.leg_start[idx] = state[idx, :2]
        self.started[idx] = True

    # ------------------------------------------------------------------ control
    def guidance(self, state: np.ndarray):
        """Advance the waypoint switching; returns (desired course χ_d, cross-track e, leg direction)."""
        tol = self.params.tolerance_m
        all_idx = np.arange(self.n)
        pos = state[:, :2]
        # Switch (possibly several waypoints in one period, at most one lap) while the active
        # waypoint is accepted: within R_a of it, or at most R_a of along-track distance to go.
        for _ in range(self.params.n_waypoints):
            start, end = self.leg_start, self._wp(all_idx, self.target)
            leg = end - start
            length = np.hypot(leg[:, 0], leg[:, 1])
            unit = leg / np.maximum(length, 1e-9)[:, None]
            rel = pos - start
            along = rel[:, 0] * unit[:, 0] + rel[:, 1] * unit[:, 1]
            dist = np.hypot(*(end - pos).T)
            accept = (dist <= tol) | (length - along <= tol)
            if not accept.any():
                break
            idx = np.flatnonzero(accept)
            self.leg_start[idx] = end[idx]
            self.target[idx] = np.mod(self.target[idx] + self.sign[idx], self.params.n_waypoints)
            self.switches[idx] += 1
        start, end = self.leg_start, self._wp(all_idx, self.target)
        leg = end - start
        alpha = np.arctan2(leg[:, 1], leg[:, 0])
        rel = pos - start
        # cross-track error: positive to the left of the leg
        cross = -rel[:, 0] * np.sin(alpha) + rel[:, 1] * np.cos(alpha)
        chi_d = wrap_angle(alpha + np.arctan(-cross / self.params.lookahead_m))
        return chi_d, cross, alpha

    def act(self, state: np.ndarray, velocity_xy) -> np.ndarray:
        """Rudder (N,) rad for every boat, clipped to ±π/2; advances the controller state."""
        state = np.asarray(state, dtype=float)
        if isinstance(velocity_xy, tuple):
            velocity_xy = np.stack([np.asarray(v, float) for v in velocity_xy], axis=-1)
        vel = np.asarray(velocity_xy, dtype=float).reshape(self.n, 2)
        new = np.flatnonzero(~self.started)
        if new.size:
            self._start(new, state)
        chi_d, _, _ = self.guidance(state)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        course = np.where(speed >= 0.1, np.arctan2(vel[:, 1], vel[:, 0]), state[:, PSI])
        error = wrap_angle(chi_d - course)
        fresh = np.isnan(self.prev_error)
        raw = np.where(fresh, 0.0, wrap_angle(error - np.nan_to_num(self.prev_error)) / self.dt_s)
        tau = self.params.derivative_filter_s
        a = math.exp(-self.dt_s / tau) if tau > 0 else 0.0
        self.d_error = np.where(fresh, 0.0, a * self.d_error + (1.0 - a) * raw)
        self.prev_error = error
        rudder = self.params.kp * error + self.params.kd * self.d_error
        return clip_rudder(rudder)


__all__ = ["LOSParams", "LOSCircleController", "orbit_waypoints", "entry_angle", "direction_sign", "DIRECTIONS"]
