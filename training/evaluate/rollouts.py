"""Batched navigation episodes recorded step by step, each up to its first end."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from runtime.conventions import clip_rudder
from sitl import vessel as V
from training.evaluate.controllers import Controller
from training.nav_env import NavVecEnv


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
