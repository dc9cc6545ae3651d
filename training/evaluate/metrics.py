"""Per-episode navigation metrics (steady orbit window, cross-track error, yaw oscillation,
closest approach), their batch summaries, and the success rate per randomised-hull bin;
the definitions are in :mod:`training.evaluate`'s docstring."""

from __future__ import annotations

import math

import numpy as np

from runtime import constants as C
from sitl import vessel as V
from training.evaluate.rollouts import Rollout


YAW_OSC_WINDOW_S = 2.0
"""Width of the centred moving average that :func:`yaw_oscillation_rms` removes."""


STEADY_MIN_ANGLE_RAD = math.pi / 2
"""|θ_total| the boat must have accumulated before the steady-orbit window starts."""


def steady_orbit_mask(d_e, theta_total, tolerance_m: float = C.ORBIT_TOLERANCE_M,
                      min_angle_rad: float = STEADY_MIN_ANGLE_RAD) -> np.ndarray:
    """Boolean mask of the steady-orbit window of one episode (module docstring).

    True from the first sample at which the boat has already been within ``tolerance_m``
    of the orbit and |θ_total| ≥ ``min_angle_rad`` to the end of the series.
    """
    d_e, theta_total = np.asarray(d_e, float), np.asarray(theta_total, float)
    mask = np.zeros(d_e.shape, dtype=bool)
    within = np.flatnonzero(np.abs(d_e) <= tolerance_m)
    if within.size == 0:
        return mask
    after = np.arange(d_e.size) >= within[0]
    start = np.flatnonzero(after & (np.abs(theta_total) >= min_angle_rad))
    if start.size:
        mask[start[0]:] = True
    return mask


def cross_track_stats(d_e, mask=None) -> tuple[float, float]:
    """(RMS, max |·|) of the cross-track error d_e over ``mask`` (all samples when None); NaN if empty."""
    d = np.asarray(d_e, float)
    d = d if mask is None else d[np.asarray(mask, bool)]
    d = d[np.isfinite(d)]
    if d.size == 0:
        return math.nan, math.nan
    return float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))


def moving_average(x, window: int) -> np.ndarray:
    """Centred moving average of odd width ``window``; the window shrinks at the edges."""
    x = np.asarray(x, float)
    if window < 1 or window % 2 == 0:
        raise ValueError("window must be a positive odd number of samples")
    kernel = np.ones(window)
    return np.convolve(x, kernel, mode="same") / np.convolve(np.ones_like(x), kernel, mode="same")


def yaw_oscillation_rms(yaw_rate, dt_s: float = V.CONTROL_PERIOD_S, window_s: float = YAW_OSC_WINDOW_S) -> float:
    """RMS of the yaw rate minus its centred moving average of ``window_s`` (NaN if too short)."""
    r = np.asarray(yaw_rate, float)
    window = 2 * int(round(window_s / dt_s / 2.0)) + 1
    if r.size < window:
        return math.nan
    dev = r - moving_average(r, window)
    return float(np.sqrt(np.mean(dev * dev)))


def episode_metrics(ro: Rollout, i: int) -> dict:
    """The per-episode figures of the module docstring."""
    ep = ro.episode(i)
    out = {"steps": int(ro.steps[i]), "success": bool(ro.success[i]), "collision": bool(ro.collision[i]),
           "truncated": bool(ro.truncated[i]), "time_s": round(float(ro.steps[i]) * ro.dt_s, 3),
           "min_dist_m": float(np.nanmin(ep["dist"]))}
    if ro.task == "circle":
        mask = steady_orbit_mask(ep["d_e"], ep["theta_total"])
        rms, mx = cross_track_stats(ep["d_e"], mask)
        out.update(steady_samples=int(mask.sum()), cross_track_rms_m=rms, cross_track_max_m=mx,
                   yaw_osc_rps=yaw_oscillation_rms(ep["r"][mask], ro.dt_s) if mask.any() else math.nan,
                   direction=("ccw" if ep["theta_total"][-1] > 0 else "cw") if ep["theta_total"][-1] != 0 else None)
    return out


def _stats(values, worst: str = "max") -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return {"n": 0}
    q = 5 if worst == "min" else 95
    return {"n": int(v.size), "median": float(np.median(v)), f"p{q}": float(np.percentile(v, q)),
            "mean": float(np.mean(v)), worst: float(v.min() if worst == "min" else v.max())}


def summarise(episodes: list[dict], task: str) -> dict:
    """Batch figures from per-episode metrics."""
    n = len(episodes)
    rate = lambda key: float(np.mean([e[key] for e in episodes])) if n else math.nan  # noqa: E731
    ok = [e for e in episodes if e["success"]]
    out = {"episodes": n, "success_rate": rate("success"), "collision_rate": rate("collision"),
           "truncation_rate": rate("truncated"), "time_s": _stats([e["time_s"] for e in ok]),
           "min_dist_m": _stats([e["min_dist_m"] for e in episodes], worst="min")}
    if task == "circle":
        steady = [e for e in episodes if e["steady_samples"] > 0]
        out["n_steady"] = len(steady)
        for key in ("cross_track_rms_m", "cross_track_max_m", "yaw_osc_rps"):
            out[key] = _stats([e[key] for e in steady])
        dirs = [e["direction"] for e in ok]
        out["ccw_fraction_of_successes"] = float(np.mean([d == "ccw" for d in dirs])) if dirs else math.nan
    if episodes and "hull" in episodes[0]:
        out["success_by_hull"] = success_by_hull(episodes)
    return out


HULL_FIELDS = ("hull_speed_mps", "yaw_time_constant_s", "rudder_gain_per_m", "wind_speed_mps")
"""The randomised vessel figures recorded per episode of a randomised batch."""


def hull_record(params: V.VesselParams, i: int) -> dict:
    """Episode ``i``'s vessel: the :data:`HULL_FIELDS` of a batched parameter set (rounded)."""
    one = V.take_params(params, i)
    return {k: round(float(getattr(one, k)), 4) for k in HULL_FIELDS}


def success_by_hull(episodes: list[dict], n_bins: int = 3, outcome: str = "success") -> dict:
    """Success rate per tercile of each :data:`HULL_FIELDS` entry: where in the randomisation
    ranges a policy fails (e.g. the weak-rudder corner). ``{field: [{lo, hi, episodes,
    success_rate}, ...]}`` (the rate of episodes whose ``outcome`` is true); the bin edges are the
    batch's quantiles, so bins hold equal counts."""
    out = {}
    for key in HULL_FIELDS:
        values = np.array([e["hull"][key] for e in episodes], float)
        ok = np.array([e[outcome] for e in episodes], bool)
        if np.ptp(values) == 0:
            continue
        edges = np.quantile(values, np.linspace(0, 1, n_bins + 1))
        which = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, n_bins - 1)
        out[key] = [{"lo": float(edges[b]), "hi": float(edges[b + 1]), "episodes": int((which == b).sum()),
                     "success_rate": float(ok[which == b].mean()) if (which == b).any() else math.nan}
                    for b in range(n_bins)]
    return out
