"""Identification of the boat's steering response (Nomoto K and T, paper §2.1) from what it did.

One fit serves the calibration manoeuvre (``usv-calibrate``) and the runtime's online
identification. On a uniform time grid of step Δt, with the rudder held over each step,
the first-order yaw response T·ṙ + r = K·u·δ is exactly

    r[k+1] = a·r[k] + K·(1 − a)·u[k]·δ[k],   a = e^(−Δt/T).

The fit is by output error: for each T on a grid the response is simulated from the
measured start (unit K), K follows by linear least squares, and the T with the smallest
error wins. Unlike a regression of r[k+1] on r[k], this stays well posed when the yaw rate
follows the rudder with no lag (r[k] already equals K·u·δ[k] between rudder changes),
and a transport delay reads as lag, which is what the controller feels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.conventions import RUDDER_LIMIT_RAD
from runtime.vehicle import VehicleProfile


@dataclass(frozen=True)
class NomotoFit:
    rudder_gain_per_m: float
    yaw_time_constant_s: float
    residual_rms_rps: float
    """RMS of r[k+1] − (a·r[k] + b·u[k]·δ[k])."""
    r_squared: float
    samples: int

    def profile(self, **kw) -> VehicleProfile:
        return VehicleProfile(self.rudder_gain_per_m, self.yaw_time_constant_s, **kw)


T_GRID_S = np.round(np.arange(0.0, 3.0001, 0.02), 6)
"""The yaw time constants tried, s."""


def fit_nomoto(dt_s: float, yaw_rate_rps, speed_mps, rudder_rad) -> NomotoFit:
    """K and T from uniformly sampled yaw rate, speed and the rudder held over each step
    (arrays of one length ≥ 3; ``rudder_rad[k]`` acts from sample k to k+1, + turns to port)."""
    r, u, d = (np.asarray(v, float) for v in (yaw_rate_rps, speed_mps, rudder_rad))
    if not r.shape == u.shape == d.shape or r.size < 3:
        raise ValueError("yaw rate, speed and rudder need one length of at least 3 samples")
    return fit_runs(dt_s, [(r, u * d)])


def fit_runs(dt_s: float, runs) -> NomotoFit:
    """The output-error fit over unbroken runs of (yaw rate r[k], forcing u[k]·δ[k]) arrays."""
    best = None
    for t_s in T_GRID_S:
        a = math.exp(-dt_s / t_s) if t_s > 0 else 0.0
        forced, free, meas = [], [], []
        for r, ud in runs:
            f, z = np.zeros_like(r), np.zeros_like(r)
            z[0] = r[0]
            for k in range(r.size - 1):          # unit-K forced response and the decay of the start
                f[k + 1] = a * f[k] + (1.0 - a) * ud[k]
                z[k + 1] = a * z[k]
            forced.append(f[1:]), free.append(z[1:]), meas.append(r[1:])
        f, z, y = np.concatenate(forced), np.concatenate(free), np.concatenate(meas)
        k_gain = float(f @ (y - z) / (f @ f)) if f @ f > 0 else 0.0
        err = float(np.sum((y - z - k_gain * f) ** 2))
        if best is None or err < best[0]:
            best = (err, float(t_s), k_gain, y)
    err, t_s, k_gain, y = best
    spread = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - err / spread if spread > 0 else 0.0
    return NomotoFit(k_gain, t_s, math.sqrt(err / y.size), r2, int(y.size))


def effective_rudder(rudder_rad, dead_zone: float = 0.0):
    """The rudder that acts, given a steering dead zone (a fraction of the full rudder): zero
    inside it, linear from its edge to the full rudder (ArduPilot's ``pwm_to_angle_dz_trim``)."""
    d = np.asarray(rudder_rad, float)
    if dead_zone <= 0.0:
        return d
    full = RUDDER_LIMIT_RAD
    return np.sign(d) * np.maximum(np.abs(d) - dead_zone * full, 0.0) / (1.0 - dead_zone)


def resample(t_s, values, dt_s: float, hold: bool = False):
    """``values`` at times ``t_s`` on a uniform grid of step ``dt_s`` from the first time:
    linear interpolation, or the last value held (``hold``, for a commanded input)."""
    t = np.asarray(t_s, float)
    grid = np.arange(t[0], t[-1] + 1e-9, dt_s)
    v = np.asarray(values, float)
    if hold:
        idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 1)
        return grid, v[idx]
    return grid, np.interp(grid, t, v)


class SteeringIdentifier:
    """Online identification during a mission: one sample per control tick while a
    navigation module steers; an estimate once the rudder has moved enough to tell.
    ``dead_zone``: the vehicle's steering dead zone as a fraction of the full rudder (a rudder
    inside it does not act, and counts as none). ``settle_s``: the rudder must have moved enough
    this long before the newest tick, so that the boat's answer to it is in the data (a fit
    taken as a turn begins sees the rudder and not yet the yaw rate, and reads any lag)."""

    PLAUSIBLE_K = (0.05, 2.0)
    """/(m·rad): a fit outside is the closed loop fooling the regression (a policy whose rudder
    follows the yaw rate makes a slow, stiff boat and a quick, soft one look alike), not a boat."""
    PLAUSIBLE_T_S = (0.0, 2.0)

    def __init__(self, period_s: float, min_samples: int = 50, min_rudder_std_rad: float = 0.05,
                 min_speed_mps: float = 0.5, min_r_squared: float = 0.8, dead_zone: float = 0.0,
                 settle_s: float = 2.0):
        self.period_s, self.dead_zone = period_s, dead_zone
        self.settle_ticks = int(math.ceil(settle_s / period_s - 1e-9))
        self.min_samples, self.min_rudder_std_rad = min_samples, min_rudder_std_rad
        self.min_speed_mps, self.min_r_squared = min_speed_mps, min_r_squared
        self._run: list[tuple[float, float, float]] = []
        self._runs: list[list[tuple[float, float, float]]] = []
        self._last_t: float | None = None

    def add(self, t_s: float, yaw_rate_rps: float, speed_mps: float, rudder_rad: float | None) -> None:
        """A tick: the yaw rate and speed now, and the rudder sent for the next step (None:
        no navigation module steered, which ends the current unbroken run of ticks)."""
        gap = self._last_t is not None and abs(t_s - self._last_t - self.period_s) > 0.5 * self.period_s
        if rudder_rad is None or speed_mps < self.min_speed_mps or gap:
            self._close_run()
        if rudder_rad is not None and speed_mps >= self.min_speed_mps:
            self._run.append((yaw_rate_rps, speed_mps, float(effective_rudder(rudder_rad, self.dead_zone))))
        self._last_t = t_s

    def _close_run(self) -> None:
        if len(self._run) >= 3:
            self._runs.append(self._run)
        self._run = []

    def estimate(self) -> NomotoFit | None:
        """The fit over every unbroken run so far, once there is enough, the rudder moved enough
        ``settle_s`` before the newest tick, the fit explains the yaw rate (R² ≥ ``min_r_squared``)
        and its K and T are a boat's; else None (ask again later, with more ticks)."""
        runs = self._runs + ([self._run] if len(self._run) >= 3 else [])
        n = sum(len(run) - 1 for run in runs)
        if n < self.min_samples:
            return None
        rudder = np.concatenate([np.asarray(run)[:-1, 2] for run in runs])
        settled = rudder[:rudder.size - self.settle_ticks]
        if settled.size < 2 or float(np.std(settled)) < self.min_rudder_std_rad:
            return None            # not enough rudder, or too recent to have been answered yet
        fit = fit_runs(self.period_s, [(np.asarray(run)[:, 0], np.asarray(run)[:, 1] * np.asarray(run)[:, 2])
                                       for run in runs])
        plausible = (self.PLAUSIBLE_K[0] <= fit.rudder_gain_per_m <= self.PLAUSIBLE_K[1]
                     and self.PLAUSIBLE_T_S[0] <= fit.yaw_time_constant_s <= self.PLAUSIBLE_T_S[1])
        return fit if fit.r_squared >= self.min_r_squared and plausible else None

