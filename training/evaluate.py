"""``usv-eval``: evaluation of the navigation policies and the LOS baseline (paper §4.2).

::

    usv-eval {goal,circle,all} [--checkpoint PATH | --checkpoints DIR (default runs/)]
             [--episodes 500] [--seed 0] [--json out/eval/results.json] [--out out/eval]
             [--scenarios-only | --random-only] [--no-randomise]
             [--vessel-override KEY=VALUE ...] [--los-direction auto|ccw|cw]
             [--policy-action mode|mean] [--max-steps 500] [--scenario-steps 1000]
    python -m training.evaluate ...        # the same

Exit codes: 0 done, 2 usage error or a missing / wrong-module checkpoint.

Two kinds of evaluation per module:

**Randomised batches** (``--episodes N --seed S``): N episodes of the module's training
distribution (:class:`training.nav_env.NavVecEnv`, §3.2.1 start states, hull and wind
randomisation; ``--no-randomise`` keeps the nominal hull and no wind), all N stepped in
parallel in one batched environment with the training step limit (500 steps, Table 2).
Each episode counts once, up to its *first* end: the environment restarts finished
episodes in the same call, and those restarts are stepped along but never recorded.
``--vessel-override yaw_time_constant_s=1.95`` sets a :class:`sitl.vessel.VesselParams`
field for every episode after the draw (the draws themselves are unchanged, so the same
seed gives the same starts with and without an override — a robustness check on the same
episodes; an override of ``hull_speed_mps`` rescales the initial surge speed with it).
Overrides apply to the validation scenarios too. Circle batches redraw hulls that cannot
hold the orbit with a quarter of the rudder to spare (``--orbit-rudder-limit``, as in
training); an override of the rudder gain, hull speed, wind or leeway switches that off,
since the drawn figures it judges are then replaced (the record says so).

**Validation scenarios** (§4.2.1, §4.2.2): fixed starts, nominal hull, a constant
1.0 m/s wind blowing towards the east ("to the right", §4.2), initial surge speed = the
hull speed, and a step limit of 1000 steps (200 s) instead of 500 so that the 100 m goal
run and the 10 m orbit cannot be cut short by the training limit (:data:`SCENARIOS`).

Whenever a circle evaluation runs, the LOS baseline (:mod:`training.los`, Table 3) runs in
the same invocation on the same episodes (same seeds, same starts, same hulls), so the
PPO and LOS rows of the table compare like with like. ``--los-direction auto`` (default)
lets LOS orbit in the direction the boat is already turned towards — counter-clockwise
when the buoy lies to port of its heading at the start, clockwise otherwise — because
the PPO policy chooses its direction freely (§3.2.1: both are valid).

The PPO policy acts deterministically: ``--policy-action mean`` (default) is the Beta
mean, ``model.deterministic_rudder``, what the exported ONNX graph computes;
``--policy-action mode`` evaluates the Beta mode instead. Where the trained Beta has
α or β near 1 the mode sits on the rudder stop, so the two can differ a lot.

Metrics (per episode, then summarised over the batch)
====================================================

===================  ==================================================================
success / collision  the environment's own terminations: goal d_g < E_g; circle
/ truncation         |θ_total| ≥ 2π − E_c, collision d_g < R_buoy; truncated at the limit
time_s               steps × 0.2 s of the successful episodes (median, p95); for circle
                     the approach is included (start → end of the lap)
steady window        circle: from the first step at which the boat has been within
                     D_t = 0.5 m of the orbit *and* |θ_total| ≥ π/2 (so it has held the
                     band for a quarter lap) to the end of the episode. θ_total
                     accumulates only inside the band, so the window starts after a
                     quarter lap on the orbit and ends at success, ≈ ¾ lap later
cross_track_rms_m    √mean(d_e²) over the steady window, d_e = distance to buoy − R
cross_track_max_m    max |d_e| over the steady window
yaw_osc_rps          RMS of r − r̄ over the steady window, r the yaw rate and r̄ its
                     centred 2-s moving average (11 samples; shrinking at the window's
                     edges). A steady turn at any radius gives 0; a ripple faster than
                     ≈ 2 s (the LOS waypoint switching, an oscillating rudder) gives about
                     its amplitude/√2. Needs ≥ 11 steady samples, else undefined
min_dist_m           closest approach to the buoy (circle) / goal (goal) centre over the
                     episode
===================  ==================================================================

Episodes without a steady window (failed before a quarter lap) have no orbit metrics;
their count is reported (``n_steady``). Summaries give median, p95 (max-type metrics) or
p5 (``min_dist_m``), mean and the worst value.

Outputs: a readable table on stdout (progress lines on stderr), ``--json`` with every
figure, the command line and each checkpoint's path, sha256 and training steps; PNGs in
``--out``: ``fig17_goal.png`` / ``fig18_circle.png`` (scenario trajectories: track,
buoy/goal, desired orbit, start, wind arrow, as the paper's Figures 17–18) and
``fig19_<scenario>.png`` (PPO vs LOS on the same start: trajectories and lateral error
d_e over time, Figure 19).

Extension point: :data:`EVALUATORS` maps a module name to a function
``evaluate(ctx: EvalContext) -> list[dict]`` returning result records; the CLI's module
choices and ``all`` come from it, and the checkpoint of module ``m`` is
``<checkpoints>/m/checkpoint.pt``. An avoidance evaluator registers itself there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from runtime.policy import file_sha256

from runtime import constants as C
from runtime.conventions import clip_rudder
from sitl import vessel as V
from training.los import LOSCircleController, LOSParams
from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION, NavVecEnv, parse_orbit_rudder_limit
from training.evaluate_avoid import evaluate_avoid, format_avoid

SCENARIO_MAX_STEPS = 1000
"""Step limit of the validation scenarios (200 s; training uses 500)."""
DEFAULT_RESULTS = Path("out/eval/results.json")
"""Where ``usv-eval`` writes its results without ``--json``; an earlier file there is kept."""
YAW_OSC_WINDOW_S = 2.0
"""Width of the centred moving average that :func:`yaw_oscillation_rms` removes."""
STEADY_MIN_ANGLE_RAD = math.pi / 2
"""|θ_total| the boat must have accumulated before the steady-orbit window starts."""


# =========================================================================== controllers
class Controller(Protocol):
    """What the harness drives: ``act(env) -> rudder (N,)`` on a :class:`NavVecEnv`."""

    name: str

    def reset(self, env: NavVecEnv) -> None: ...

    def act(self, env: NavVecEnv) -> np.ndarray: ...


class PolicyController:
    """A trained PPO checkpoint: the deterministic rudder of ``env.observe()``.

    ``action="mean"`` (default) is ``model.deterministic_rudder`` — the Beta mean, what the
    exported ONNX graph returns; ``action="mode"`` uses the Beta mode instead (DESIGN.md
    allows either). They differ where the policy's Beta has α or β close to 1: the mode
    then sits on the rudder limit while the mean stays inside it.
    """

    name = "ppo"

    def __init__(self, checkpoint_path: str | Path, action: str = "mean", rudder_filter_s: float = 0.0):
        import torch

        from training.ppo import load_policy

        if action not in ("mode", "mean"):
            raise ValueError(f"action must be 'mode' or 'mean', got {action!r}")
        self._torch, self.action = torch, action
        self.path = Path(checkpoint_path)
        self.model, self.cfg, ckpt = load_policy(self.path)
        self.task = self.cfg.task
        self.global_step = int(ckpt.get("global_step", 0))
        self.rudder_filter_s = rudder_filter_s
        self._filter = None
        self.update = int(ckpt.get("update", 0))

    def info(self) -> dict:
        return {"path": str(self.path), "sha256": file_sha256(self.path), "task": self.task, "action": self.action,
                "global_step": self.global_step, "update": self.update,
                "config_total_steps": self.cfg.total_steps, "config_seed": self.cfg.seed}

    def reset(self, env: NavVecEnv) -> None:
        if env.task != self.task:
            raise ValueError(f"checkpoint {self.path} is a {self.task!r} policy, the environment is {env.task!r}")
        from runtime.actuation import RudderFilter

        self._filter = RudderFilter(self.rudder_filter_s, env.dt_s, np.zeros(env.n_envs))

    def act(self, env: NavVecEnv) -> np.ndarray:
        obs = self._torch.as_tensor(env.observe())
        with self._torch.no_grad():
            if self.action == "mean":
                rudder = self.model.deterministic_rudder(obs)[:, 0].numpy().astype(float)
            else:
                from training import networks as N

                alpha, beta = N.beta_params(self.model.actor(self.model.norm(obs)))
                rudder = N.unit_to_rudder(N.beta_mode(alpha, beta)).numpy().astype(float)
        return self._filter(rudder) if self._filter is not None else rudder


def buoy_to_port(env: NavVecEnv) -> np.ndarray:
    """True where the buoy lies to port of the boat's heading (so a ccw orbit is the natural turn)."""
    rel = env.goal_xy - env.state[:, :2]
    psi = env.state[:, V.PSI]
    return np.cos(psi) * rel[:, 1] - np.sin(psi) * rel[:, 0] >= 0.0


class LOSController:
    """Adapter of :class:`training.los.LOSCircleController` to the harness.

    ``direction``: "ccw", "cw", or "auto" (per episode: ccw when the buoy is to port of the
    boat's heading when the controller is reset, cw otherwise). Centres and radius are read
    from the environment; an episode whose buoy moved (an auto-reset) is reset.
    """

    name = "los"

    def __init__(self, params: LOSParams | None = None, direction: str = "auto"):
        if direction not in ("auto", "ccw", "cw"):
            raise ValueError(f"direction must be auto, ccw or cw, got {direction!r}")
        self.params, self.direction = params or LOSParams(), direction
        self.ctrl: LOSCircleController | None = None

    def _directions(self, env: NavVecEnv, idx=None):
        if self.direction != "auto":
            return self.direction
        port = buoy_to_port(env)
        port = port if idx is None else port[idx]
        return ["ccw" if p else "cw" for p in np.atleast_1d(port)]

    def reset(self, env: NavVecEnv) -> None:
        self.ctrl = LOSCircleController(env.n_envs, env.goal_xy.copy(), env.orbit_radius_m, self.params,
                                        self._directions(env), dt_s=env.dt_s)

    def act(self, env: NavVecEnv) -> np.ndarray:
        if self.ctrl is None or self.ctrl.n != env.n_envs:
            self.reset(env)
        moved = np.flatnonzero(np.any(self.ctrl.centers_xy != env.goal_xy, axis=1))
        for i in moved:
            d = self._directions(env, i)
            self.ctrl.set_target(i, env.goal_xy[i], env.orbit_radius_m, d if isinstance(d, str) else d[0])
        return self.ctrl.act(env.state, V.world_velocity(env.state, env.params))

    def info(self) -> dict:
        return {"params": dataclasses.asdict(self.params), "direction": self.direction}


# =========================================================================== rollouts
@dataclass
class Rollout:
    """Recorded episodes of one batch, each up to its first end; NaN after it.

    ``state`` (T+1, N, 6) starts with the initial state; ``rudder`` (T, N) is the command
    applied between sample k and k+1; ``dist`` the distance to the goal/buoy centre,
    ``theta_total`` the accumulated orbit angle after each step (0 for goal).
    """

    task: str
    dt_s: float
    orbit_radius_m: float
    goal_xy: np.ndarray
    state: np.ndarray
    rudder: np.ndarray
    dist: np.ndarray
    theta_total: np.ndarray
    steps: np.ndarray
    success: np.ndarray
    collision: np.ndarray
    truncated: np.ndarray

    @property
    def n(self) -> int:
        return self.steps.size

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """Time series of episode ``i`` (length steps+1, rudder length steps)."""
        k = int(self.steps[i]) + 1
        return {"t": np.arange(k) * self.dt_s, "x": self.state[:k, i, V.X], "y": self.state[:k, i, V.Y],
                "psi": self.state[:k, i, V.PSI], "r": self.state[:k, i, V.R], "dist": self.dist[:k, i],
                "d_e": self.dist[:k, i] - self.orbit_radius_m, "theta_total": self.theta_total[:k, i],
                "rudder": self.rudder[:k - 1, i]}


def run_episodes(env: NavVecEnv, controller: Controller, label: str = "", progress: bool = False) -> Rollout:
    """Step every episode of ``env`` (already reset or placed) under ``controller`` to its first end."""
    n, t_max = env.n_envs, env.max_steps
    goal_xy = env.goal_xy.copy()
    state = np.full((t_max + 1, n, 6), np.nan)
    rudder_log = np.full((t_max, n), np.nan)
    dist = np.full((t_max + 1, n), np.nan)
    theta = np.full((t_max + 1, n), np.nan)
    state[0] = env.state
    dist[0] = np.hypot(*(goal_xy - env.state[:, :2]).T)
    theta[0] = env.theta_total
    steps = np.full(n, t_max)
    success, collision, truncated = (np.zeros(n, dtype=bool) for _ in range(3))
    running = np.ones(n, dtype=bool)
    controller.reset(env)
    t_report = time.time()
    for t in range(t_max):
        rudder = clip_rudder(np.asarray(controller.act(env), dtype=float).reshape(n))
        # The next state of every boat, before the environment restarts the finished ones
        # (vessel.step is pure; checked against the environment below).
        nxt = env.advance(rudder)
        _obs, _rew, term, trunc, info = env.step(rudder)
        done = term | trunc
        if not np.allclose(nxt[~done], env.state[~done], rtol=0, atol=1e-9):
            raise RuntimeError("trajectory recorder out of step with NavVecEnv.step (throttle/substeps changed?)")
        final = info.get("final_obs", _obs)
        rec = running
        state[t + 1, rec] = nxt[rec]
        rudder_log[t, rec] = rudder[rec]
        dist[t + 1, rec] = np.hypot(*(goal_xy[rec] - nxt[rec, :2]).T)
        theta[t + 1, rec] = final[rec, 3] if env.task == "circle" else 0.0
        ended = running & done
        if ended.any():
            steps[ended] = t + 1
            success[ended] = info["success"][ended]
            collision[ended] = info["collision"][ended]
            truncated[ended] = trunc[ended]
            running &= ~done
        if progress and (time.time() - t_report > 2.0 or not running.any()):
            t_report = time.time()
            print(f"  [{label}] step {t + 1}/{t_max}: {n - running.sum()}/{n} episodes finished",
                  file=sys.stderr, flush=True)
        if not running.any():
            break
    return Rollout(env.task, env.dt_s, env.orbit_radius_m, goal_xy, state, rudder_log, dist, theta, steps,
                   success, collision, truncated)


# =========================================================================== metrics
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


HULL_LABELS = {"hull_speed_mps": "hull speed (m/s)", "yaw_time_constant_s": "Nomoto T (s)",
               "rudder_gain_per_m": "rudder gain K (1/(m·rad))", "wind_speed_mps": "wind (m/s)"}


def plot_success_by_hull(episodes: list[dict], ctx, path: Path, n_bins: int = 5, outcome: str = "success",
                         label: str = "success rate") -> str:
    """The rate of ``outcome`` (success, or for avoidance no collision) over a randomised batch per
    quintile of each randomised vessel figure: which boats (and winds) a policy is reliable on."""
    plt = _plt()
    bins = success_by_hull(episodes, n_bins, outcome)
    fig, axes = plt.subplots(1, len(HULL_FIELDS), figsize=(3.4 * len(HULL_FIELDS), 3.2), sharey=True)
    for ax, key in zip(axes, HULL_FIELDS):
        for b in bins.get(key, []):
            rate = b["success_rate"]
            ax.bar((b["lo"] + b["hi"]) / 2, rate, width=(b["hi"] - b["lo"]) * 0.9,
                   color="tab:green" if rate >= 0.98 else ("tab:orange" if rate >= 0.9 else "tab:red"))
            ax.text((b["lo"] + b["hi"]) / 2, min(rate, 1.0) + 0.01, f"{rate:.0%}\nn={b['episodes']}",
                    ha="center", va="bottom", fontsize=7)
        ax.set_xlabel(HULL_LABELS[key])
        ax.set_ylim(0, 1.15)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel(label)
    fig.suptitle(f"{ctx.module}: {label} by randomised vessel ({len(episodes)} episodes, seed {ctx.seed}; "
                 f"bins of equal count)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


# =========================================================================== scenarios
@dataclass(frozen=True)
class Scenario:
    """A fixed validation start (§4.2): boat pose, goal/buoy, orbit radius, wind."""

    name: str
    module: str
    description: str
    start_xy_psi: tuple[float, float, float]
    goal_xy: tuple[float, float]
    orbit_radius_m: float = C.ORBIT_RADIUS_M
    wind_speed_mps: float = 1.0
    wind_direction_rad: float = 0.0
    """Direction the wind blows towards (0 = east, 'to the right' on a north-up chart)."""


SCENARIOS: dict[str, list[Scenario]] = {
    "goal": [
        Scenario("goal_far_100m", "goal", "goal 100 m away (training: 50–70 m), boat heading east, goal due north "
                 "(a 90° turn, then a cross wind) — §4.2.1 scenario 1",
                 (0.0, 0.0, 0.0), (0.0, 100.0)),
        Scenario("goal_behind_3m", "goal", "goal 3 m astern: boat heading north, goal due south — §4.2.1 scenario 2",
                 (0.0, 0.0, math.pi / 2), (0.0, -3.0)),
    ],
    "circle": [
        Scenario("circle_inside_2m", "circle", "start inside the 5 m orbit, 2 m south of the buoy, heading east "
                 "(tangential) — §4.2.2 scenario 1", (0.0, -2.0, 0.0), (0.0, 0.0)),
        Scenario("circle_r10", "circle", "orbit radius 10 m (training: 5 m), start 50 m south-west of the buoy "
                 "heading north — §4.2.2 scenario 2", (-40.0, -30.0, math.pi / 2), (0.0, 0.0), orbit_radius_m=10.0),
        Scenario("circle_approach_r5", "circle", "training radius 5 m, start 50 m south-west heading north: the "
                 "PPO/LOS comparison of Figure 19 at the training radius", (-40.0, -30.0, math.pi / 2), (0.0, 0.0)),
    ],
}


def _delay(actuation_delay_s: float):
    return (actuation_delay_s, actuation_delay_s) if actuation_delay_s else None


def scenario_env(sc: Scenario, overrides: dict[str, float], max_steps: int = SCENARIO_MAX_STEPS,
                 seed: int = 0, actuation_delay_s: float = 0.0) -> NavVecEnv:
    """A one-boat environment placed at the scenario's start (nominal hull + wind + overrides)."""
    env = NavVecEnv(sc.module, 1, seed=seed, randomisation=V.NO_RANDOMISATION, orbit_radius_m=sc.orbit_radius_m,
                    max_steps=max_steps, actuation_delay_range_s=_delay(actuation_delay_s))
    env.reset()
    params = V.VesselParams(wind_speed_mps=sc.wind_speed_mps, wind_direction_rad=sc.wind_direction_rad).replace(**overrides)
    x, y, psi = sc.start_xy_psi
    env.set_state(0, V.make_state(x, y, psi, float(params.hull_speed_mps), n=1)[0], sc.goal_xy, params=params)
    return env


# =========================================================================== randomised batches
ORBIT_LIMIT_FIELDS = ("rudder_gain_per_m", "hull_speed_mps", "wind_speed_mps", "leeway")
"""The vessel figures :meth:`VesselParams.orbit_hold_rudder_rad` reads."""


def orbit_limit_applies(overrides: dict[str, float]) -> bool:
    """False where ``--vessel-override`` replaces a figure the orbit rudder limit is computed from."""
    return not any(k in ORBIT_LIMIT_FIELDS for k in overrides)


def random_env(task: str, n: int, seed: int, randomise: bool, overrides: dict[str, float],
               max_steps: int = 500, actuation_delay_s: float = 0.0,
               orbit_rudder_limit_fraction: float | None = ORBIT_RUDDER_LIMIT_FRACTION) -> NavVecEnv:
    """N episodes of the training distribution, reset under ``seed``, overrides applied after the draw.

    The orbit rudder limit judges the drawn hull, so it is not applied where an override
    replaces a figure it depends on (:func:`orbit_limit_applies`)."""
    if not orbit_limit_applies(overrides):
        orbit_rudder_limit_fraction = None
    env = NavVecEnv(task, n, seed=seed, randomisation=None if randomise else V.NO_RANDOMISATION, max_steps=max_steps,
                    actuation_delay_range_s=_delay(actuation_delay_s),
                    orbit_rudder_limit_fraction=orbit_rudder_limit_fraction)
    env.reset()
    apply_overrides(env, overrides)
    return env


def apply_overrides(env: NavVecEnv, overrides: dict[str, float]) -> None:
    for key, value in overrides.items():
        arr = getattr(env.params, key)
        if key == "hull_speed_mps":
            env.state[:, V.U] *= value / np.asarray(arr, float)
        arr[...] = value


def parse_overrides(pairs: list[str]) -> dict[str, float]:
    """``["key=value", ...]`` → {field: float}; unknown VesselParams fields raise ValueError."""
    fields = {f.name for f in dataclasses.fields(V.VesselParams)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise ValueError(f"bad --vessel-override {pair!r}: expected KEY=VALUE with KEY one of {sorted(fields)}")
        try:
            out[key] = float(value)
        except ValueError:
            raise ValueError(f"bad --vessel-override {pair!r}: {value!r} is not a number") from None
    return out


# =========================================================================== module evaluators
@dataclass
class EvalContext:
    """Everything an evaluator needs; it returns result records and may add figure paths."""

    module: str
    checkpoint: Path
    episodes: int = 500
    seed: int = 0
    randomise: bool = True
    overrides: dict[str, float] = field(default_factory=dict)
    random: bool = True
    scenarios: bool = True
    max_steps: int = 500
    scenario_max_steps: int = SCENARIO_MAX_STEPS
    los_direction: str = "auto"
    policy_action: str = "mean"
    rudder_filter_s: float = 0.0
    actuation_delay_s: float = 0.0
    """Navigation: the previous rudder holds this long into every step (link latency)."""
    orbit_rudder_limit_fraction: float | None = ORBIT_RUDDER_LIMIT_FRACTION
    """Circle: hulls whose orbit takes more than this share of full rudder are redrawn (None: kept)."""
    contact_guard_s: float | None = None
    """Avoid: also play the policy with a radar contact guard of this trigger (evaluate_avoid.RadarContactGuard)."""
    out_dir: Path = Path("out/eval")
    figures: bool = True
    progress: bool = True
    figure_paths: list[str] = field(default_factory=list)
    checkpoint_info: dict = field(default_factory=dict)


def _trajectory_record(ro: Rollout, i: int = 0, decimals: int = 3) -> dict:
    ep = ro.episode(i)
    keys = ("t", "x", "y", "psi", "r", "d_e" if ro.task == "circle" else "dist", "theta_total", "rudder")
    return {k: np.round(ep[k], decimals).tolist() for k in keys if not (k == "theta_total" and ro.task == "goal")}


def _random_records(ctx: EvalContext, controllers: list[Controller]) -> list[dict]:
    records = []
    for ctrl in controllers:
        env = random_env(ctx.module, ctx.episodes, ctx.seed, ctx.randomise, ctx.overrides, ctx.max_steps,
                         ctx.actuation_delay_s, ctx.orbit_rudder_limit_fraction)
        hulls = [hull_record(env.params, i) for i in range(env.n_envs)]  # finished slots redraw theirs
        ro = run_episodes(env, ctrl, label=f"{ctx.module} random {ctrl.name}", progress=ctx.progress)
        eps = [dict(episode_metrics(ro, i), hull=hulls[i]) for i in range(ro.n)]
        if ctx.figures and ctx.randomise and ctrl is controllers[0]:
            ctx.figure_paths.append(plot_success_by_hull(eps, ctx, Path(ctx.out_dir) / f"hull_{ctx.module}.png"))
        records.append({"module": ctx.module, "kind": "random", "scenario": "random", "controller": ctrl.name,
                        "seed": ctx.seed, "randomise": ctx.randomise, "max_steps": ctx.max_steps,
                        "actuation_delay_s": ctx.actuation_delay_s,
                        **({"orbit_rudder_limit_fraction": ctx.orbit_rudder_limit_fraction
                            if orbit_limit_applies(ctx.overrides) else None}
                           if ctx.module == "circle" else {}),
                        "metrics": summarise(eps, ctx.module), "episodes": eps})
    return records


def _scenario_records(ctx: EvalContext, controllers: list[Controller]) -> tuple[list[dict], dict]:
    records, rollouts = [], {}
    for sc in SCENARIOS[ctx.module]:
        for ctrl in controllers:
            env = scenario_env(sc, ctx.overrides, ctx.scenario_max_steps, ctx.seed, ctx.actuation_delay_s)
            ro = run_episodes(env, ctrl, label=f"{sc.name} {ctrl.name}", progress=False)
            rollouts[(sc.name, ctrl.name)] = ro
            m = episode_metrics(ro, 0)
            records.append({"module": ctx.module, "kind": "scenario", "scenario": sc.name, "controller": ctrl.name,
                            "description": sc.description, "setup": dataclasses.asdict(sc),
                            "max_steps": ctx.scenario_max_steps, "metrics": m, "trajectory": _trajectory_record(ro)})
    return records, rollouts


def evaluate_navigation(ctx: EvalContext) -> list[dict]:
    """Goal or circle: randomised batch and/or scenarios; the circle module adds the LOS baseline."""
    policy = PolicyController(ctx.checkpoint, ctx.policy_action, ctx.rudder_filter_s)
    if policy.task != ctx.module:
        raise CheckpointError(f"{ctx.checkpoint} holds a {policy.task!r} policy, not {ctx.module!r}")
    ctx.checkpoint_info = policy.info()
    controllers: list[Controller] = [policy]
    if ctx.module == "circle":
        controllers.append(LOSController(direction=ctx.los_direction))
    records = _random_records(ctx, controllers) if ctx.random else []
    if ctx.scenarios:
        recs, rollouts = _scenario_records(ctx, controllers)
        records += recs
        if ctx.figures:
            ctx.figure_paths += plot_scenarios(ctx, rollouts)
    return records


EVALUATORS: dict[str, Callable[[EvalContext], list[dict]]] = {
    "goal": evaluate_navigation,
    "circle": evaluate_navigation,
    "avoid": evaluate_avoid,
}
"""Module name → evaluator. Register further modules (e.g. ``"avoid"``) here."""


# =========================================================================== figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_scene(ax, sc: Scenario, ro: Rollout, label: str, color: str, draw_static: bool = True):
    from matplotlib.patches import Circle

    ep = ro.episode(0)
    gx, gy = sc.goal_xy
    if draw_static:
        if sc.module == "circle":
            ax.add_patch(Circle((gx, gy), sc.orbit_radius_m, fill=False, ls="--", lw=1.2, color="tab:green",
                                label=f"desired orbit R = {sc.orbit_radius_m:g} m"))
            ax.add_patch(Circle((gx, gy), C.BUOY_RADIUS_M, color="tab:orange", label="buoy"))
        else:
            ax.add_patch(Circle((gx, gy), C.GOAL_TOLERANCE_M, color="tab:orange", alpha=0.8, label="goal area"))
        x0, y0, psi0 = sc.start_xy_psi
        ax.plot([x0], [y0], "ks", ms=6, label="start")
        ax.annotate("", xy=(x0 + 3 * math.cos(psi0), y0 + 3 * math.sin(psi0)), xytext=(x0, y0),
                    arrowprops=dict(arrowstyle="->", color="k"))
    ax.plot(ep["x"], ep["y"], "-", color=color, lw=1.6, label=label)
    ax.plot(ep["x"][-1:], ep["y"][-1:], "o", color=color, ms=5)


def _wind_arrow(ax, sc: Scenario):
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    span = max(x1 - x0, y1 - y0)
    length = 0.12 * span
    bx, by = x0 + 0.06 * (x1 - x0), y1 - 0.08 * (y1 - y0)
    dx, dy = length * math.cos(sc.wind_direction_rad), length * math.sin(sc.wind_direction_rad)
    ax.annotate("", xy=(bx + dx, by + dy), xytext=(bx, by), arrowprops=dict(arrowstyle="-|>", color="tab:blue", lw=2))
    ax.text(bx, by - 0.05 * (y1 - y0), f"wind {sc.wind_speed_mps:g} m/s", color="tab:blue", fontsize=8)


def _outcome(m: dict) -> str:
    what = "success" if m["success"] else ("collision" if m["collision"] else "truncated")
    return f"{what} in {m['time_s']:.1f} s"


def _frame(ax, ro_list, sc: Scenario, pad: float = 4.0):
    xs = np.concatenate([r.episode(0)["x"] for r in ro_list] + [[sc.goal_xy[0] - sc.orbit_radius_m,
                                                                 sc.goal_xy[0] + sc.orbit_radius_m]])
    ys = np.concatenate([r.episode(0)["y"] for r in ro_list] + [[sc.goal_xy[1] - sc.orbit_radius_m,
                                                                 sc.goal_xy[1] + sc.orbit_radius_m]])
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    half = max(xs.max() - xs.min(), ys.max() - ys.min()) / 2 + pad
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")


def plot_scenarios(ctx: EvalContext, rollouts: dict) -> list[str]:
    """Figures 17/18 (PPO per scenario) and 19 (PPO vs LOS, circle scenarios); returns the paths."""
    plt = _plt()
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    scs = SCENARIOS[ctx.module]
    fig, axes = plt.subplots(1, len(scs), figsize=(5.2 * len(scs), 5.2), squeeze=False)
    for ax, sc in zip(axes[0], scs):
        ro = rollouts[(sc.name, "ppo")]
        _draw_scene(ax, sc, ro, "PPO", "tab:red")
        _frame(ax, [ro], sc)
        _wind_arrow(ax, sc)
        ax.set_title(f"{sc.name}\nPPO: {_outcome(episode_metrics(ro, 0))}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{ctx.module} navigation, validation scenarios (checkpoint step "
                 f"{ctx.checkpoint_info.get('global_step', '?')})", fontsize=10)
    fig.tight_layout()
    path = ctx.out_dir / ("fig17_goal.png" if ctx.module == "goal" else "fig18_circle.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(str(path))
    if ctx.module == "circle":
        for sc in scs:
            ppo, los = rollouts[(sc.name, "ppo")], rollouts[(sc.name, "los")]
            fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.5, 5.0), gridspec_kw={"width_ratios": [1, 1.2]})
            _draw_scene(a1, sc, ppo, "PPO", "tab:red")
            _draw_scene(a1, sc, los, "LOS", "tab:blue", draw_static=False)
            _frame(a1, [ppo, los], sc)
            _wind_arrow(a1, sc)
            a1.legend(fontsize=7, loc="lower right")
            a1.set_title(f"{sc.name}: PPO {_outcome(episode_metrics(ppo, 0))}, "
                         f"LOS {_outcome(episode_metrics(los, 0))}", fontsize=9)
            for ro, name, color in ((ppo, "PPO", "tab:red"), (los, "LOS", "tab:blue")):
                ep = ro.episode(0)
                m = episode_metrics(ro, 0)
                a2.plot(ep["t"], ep["d_e"], color=color, lw=1.3,
                        label=f"{name} (steady RMS {_fmt(m['cross_track_rms_m'])} m)")
            a2.axhspan(-C.ORBIT_TOLERANCE_M, C.ORBIT_TOLERANCE_M, color="tab:green", alpha=0.12, label="±D_t")
            a2.axhline(0.0, color="k", lw=0.6)
            lo = min(-2.0, np.nanmin(np.concatenate([ppo.episode(0)["d_e"], los.episode(0)["d_e"]])))
            a2.set_ylim(max(lo, -sc.orbit_radius_m) - 0.3, 3.0)
            a2.set_xlabel("time (s)")
            a2.set_ylabel("lateral error d_e = d_g − R (m)")
            a2.grid(True, alpha=0.3)
            a2.legend(fontsize=8)
            a2.set_title("lateral error (clipped at +3 m during the approach)", fontsize=9)
            fig.tight_layout()
            path = ctx.out_dir / f"fig19_{sc.name}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            paths.append(str(path))
    return paths


# =========================================================================== table
def _fmt(x, spec=".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def format_table(records: list[dict]) -> str:
    avoid = [r for r in records if r["module"] == "avoid"]
    records = [r for r in records if r["module"] != "avoid"]
    if avoid:
        return (format_table(records) + "\n\n" if records else "") + format_avoid(avoid)
    head = (f"{'module':<7}{'set':<20}{'ctrl':<5}{'n':>5}{'succ':>7}{'coll':>7}{'trunc':>7}{'t_med':>7}"
            f"{'t_p95':>7}{'xt_rms':>8}{'xt_max':>8}{'yaw_osc':>8}{'min_d':>7}")
    lines = [head, "-" * len(head)]
    for r in records:
        m = r["metrics"]
        if r["kind"] == "random":
            n, succ, coll, trunc = m["episodes"], m["success_rate"], m["collision_rate"], m["truncation_rate"]
            t_med, t_p95 = m["time_s"].get("median"), m["time_s"].get("p95")
            xt = m.get("cross_track_rms_m", {}).get("median")
            xm = m.get("cross_track_max_m", {}).get("p95")
            yo = m.get("yaw_osc_rps", {}).get("median")
            md = m["min_dist_m"].get("p5")
        else:
            n, succ, coll, trunc = 1, float(m["success"]), float(m["collision"]), float(m["truncated"])
            t_med, t_p95 = m["time_s"], None
            xt, xm, yo, md = m.get("cross_track_rms_m"), m.get("cross_track_max_m"), m.get("yaw_osc_rps"), m["min_dist_m"]
        lines.append(f"{r['module']:<7}{r['scenario'][:19]:<20}{r['controller']:<5}{n:>5}{_fmt(succ, '.3f'):>7}"
                     f"{_fmt(coll, '.3f'):>7}{_fmt(trunc, '.3f'):>7}{_fmt(t_med, '.1f'):>7}{_fmt(t_p95, '.1f'):>7}"
                     f"{_fmt(xt, '.3f'):>8}{_fmt(xm, '.3f'):>8}{_fmt(yo, '.3f'):>8}{_fmt(md, '.2f'):>7}")
    lines.append("random rows: rates over the batch; t_med/t_p95 of successes (s); xt_rms = median per-episode steady "
                 "cross-track RMS (m); xt_max = p95 of per-episode max |d_e| (m); yaw_osc = median (rad/s); "
                 "min_d = p5 of closest approach (m). Scenario rows: the single episode.")
    return "\n".join(lines)


# =========================================================================== CLI
class CheckpointError(Exception):
    pass


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def build_parser() -> argparse.ArgumentParser:
    modules = list(EVALUATORS)
    p = argparse.ArgumentParser(prog="usv-eval", description="Evaluate trained policies (paper §4.2): navigation "
                                "against the LOS baseline (Table 3), avoidance per COLREGs encounter.")
    p.add_argument("module", choices=modules + ["all"], help="module to evaluate")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--checkpoint", type=Path, help="checkpoint of the one module evaluated")
    g.add_argument("--checkpoints", type=Path, default=Path("runs"),
                   help="directory holding <module>/checkpoint.pt (default: runs/)")
    p.add_argument("--episodes", type=int, default=500, help="episodes of the randomised batch (default 500)")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomised batch (default 0)")
    p.add_argument("--json", type=Path, help=f"results file (default {DEFAULT_RESULTS}; an earlier one at that path is "
                   "kept beside it under its time stamp)")
    p.add_argument("--out", type=Path, default=Path("out/eval"), help="directory for the PNG figures")
    only = p.add_mutually_exclusive_group()
    only.add_argument("--scenarios-only", action="store_true", help="only the §4.2 validation scenarios")
    only.add_argument("--random-only", action="store_true", help="only the randomised batch")
    p.add_argument("--no-randomise", action="store_true", help="randomised batch on the nominal hull, no wind")
    p.add_argument("--vessel-override", action="append", default=[], metavar="KEY=VALUE", nargs="+",
                   help="set a VesselParams field for every episode, e.g. yaw_time_constant_s=1.95")
    p.add_argument("--max-steps", type=int, default=500, help="step limit of the randomised batch (default 500)")
    p.add_argument("--scenario-steps", type=int, default=SCENARIO_MAX_STEPS,
                   help=f"step limit of the scenarios (default {SCENARIO_MAX_STEPS})")
    p.add_argument("--los-direction", choices=("auto", "ccw", "cw"), default="auto",
                   help="orbit direction of the LOS baseline (default auto: towards the side the buoy is on)")
    p.add_argument("--policy-action", choices=("mode", "mean"), default="mean",
                   help="deterministic action of the PPO policy: the Beta mean (default, as exported) or its mode")
    p.add_argument("--rudder-filter", type=float, default=0.0, metavar="TAU_S",
                   help="first-order rudder filter of the PPO policy (runtime.actuation; default 0: none)")
    p.add_argument("--actuation-delay", type=float, default=0.0, metavar="S",
                   help="navigation: hold the previous rudder S seconds into every step (latency; default 0)")
    p.add_argument("--orbit-rudder-limit", type=parse_orbit_rudder_limit, default=ORBIT_RUDDER_LIMIT_FRACTION,
                   metavar="FRACTION|none",
                   help="circle batches: redraw hulls whose orbit takes more than FRACTION of full rudder in "
                   f"steady state (default {ORBIT_RUDDER_LIMIT_FRACTION:g}, as training; none keeps every draw; off when "
                   "--vessel-override sets rudder_gain_per_m, hull_speed_mps, wind_speed_mps or leeway)")
    p.add_argument("--contact-guard", type=float, metavar="S",
                   help="avoid: also play the policy with a radar-only guard that takes over with a hard starboard "
                   "turn once the scan predicts contact within S seconds (row 'ppo+guard')")
    p.add_argument("--no-figures", action="store_true", help="skip the PNGs")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def resolve_checkpoints(args, modules: list[str]) -> dict[str, Path]:
    if args.checkpoint is not None:
        if len(modules) != 1:
            raise CheckpointError("--checkpoint takes one module; use --checkpoints DIR with 'all'")
        paths = {modules[0]: args.checkpoint}
    else:
        paths = {m: args.checkpoints / m / "checkpoint.pt" for m in modules}
    missing = [f"{m}: {p}" for m, p in paths.items() if not p.is_file()]
    if missing:
        raise CheckpointError("checkpoint not found — " + "; ".join(missing)
                              + " (train one with usv-train, or point --checkpoint/--checkpoints at it)")
    return paths


def keep_earlier_results(path: Path) -> Path | None:
    """Rename an earlier results file at ``path`` to ``<stem>.<its UTC mtime>.json``; the new name."""
    if not path.exists():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(path.stat().st_mtime))
    kept = path.with_name(f"{path.stem}.{stamp}{path.suffix}")
    n = 1
    while kept.exists():
        kept, n = path.with_name(f"{path.stem}.{stamp}-{n}{path.suffix}"), n + 1
    path.replace(kept)
    return kept


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    argv_list = sys.argv[1:] if argv is None else list(argv)
    try:
        overrides = parse_overrides([kv for group in args.vessel_override for kv in group])
    except ValueError as e:
        parser.error(str(e))
    if args.episodes < 1:
        parser.error("--episodes must be ≥ 1")
    if args.contact_guard is not None and not 0 < args.contact_guard <= 10:
        parser.error(f"--contact-guard must lie in (0, 10] seconds, got {args.contact_guard:g}")
    modules = list(EVALUATORS) if args.module == "all" else [args.module]
    try:
        checkpoints = resolve_checkpoints(args, modules)
    except CheckpointError as e:
        print(f"usv-eval: error: {e}", file=sys.stderr)
        return 2
    try:
        import torch

        torch.set_num_threads(1)  # small batched MLPs; also keeps the figures independent of the core count
    except ImportError:
        pass

    records, figures, ckpt_info = [], [], {}
    t0 = time.time()
    for module in modules:
        ctx = EvalContext(module=module, checkpoint=checkpoints[module], episodes=args.episodes, seed=args.seed,
                          randomise=not args.no_randomise, overrides=overrides, random=not args.scenarios_only,
                          scenarios=not args.random_only, max_steps=args.max_steps,
                          scenario_max_steps=args.scenario_steps, los_direction=args.los_direction,
                          policy_action=args.policy_action, rudder_filter_s=args.rudder_filter,
                          actuation_delay_s=args.actuation_delay,
                          orbit_rudder_limit_fraction=args.orbit_rudder_limit, contact_guard_s=args.contact_guard,
                          out_dir=args.out, figures=not args.no_figures,
                          progress=not args.quiet)
        if not args.quiet:
            print(f"usv-eval: {module} ← {ctx.checkpoint}", file=sys.stderr, flush=True)
        try:
            records += EVALUATORS[module](ctx)
        except CheckpointError as e:
            print(f"usv-eval: error: {e}", file=sys.stderr)
            return 2
        figures += ctx.figure_paths
        ckpt_info[module] = ctx.checkpoint_info

    print(format_table(records))
    result = {
        "command": "usv-eval " + shlex.join(argv_list), "argv": argv_list, "modules": modules,
        "checkpoints": ckpt_info, "episodes": args.episodes, "seed": args.seed,
        "randomise": not args.no_randomise, "vessel_overrides": overrides,
        "max_steps": args.max_steps, "scenario_max_steps": args.scenario_steps,
        "policy_action": args.policy_action, "orbit_rudder_limit_fraction": args.orbit_rudder_limit,
        "los": {"params": dataclasses.asdict(LOSParams()), "direction": args.los_direction},
        "metric_definitions": {
            "steady_window": "from the first step within D_t=0.5 m of the orbit with |theta_total| >= pi/2 "
                             "to the episode end",
            "cross_track": "d_e = distance to buoy - R over the steady window (RMS, max |d_e|)",
            "yaw_osc_rps": f"RMS of yaw rate minus its centred {YAW_OSC_WINDOW_S:g}-s moving average, steady window",
            "min_dist_m": "closest approach to the buoy/goal centre",
            "time_s": "episode length of successful episodes (s)"},
        "results": records, "figures": figures, "wall_s": round(time.time() - t0, 2),
    }
    if args.json is None:
        args.json = DEFAULT_RESULTS
    if args.json.resolve() == DEFAULT_RESULTS.resolve():  # the default file: a rerun must not lose the last results
        kept = keep_earlier_results(args.json)
        if kept:
            print(f"usv-eval: kept the earlier {args.json} as {kept}", file=sys.stderr)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    with open(args.json, "w") as f:
        json.dump(_json_safe(result), f, indent=1)
    print(f"results: {args.json}" + (f"; figures: {', '.join(figures)}" if figures else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
