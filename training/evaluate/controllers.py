"""The controllers ``usv-eval`` drives on a :class:`training.nav_env.NavVecEnv`: the trained
PPO policy (:class:`PolicyController`) and the LOS baseline of Table 3 (:class:`LOSController`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from runtime.actuation import RudderFilter
from runtime.policy import file_sha256
from sitl import vessel as V
from training import networks as N
from training.los import LOSCircleController, LOSParams
from training.nav_env import NavVecEnv
from training.ppo import load_policy


class Controller(Protocol):
    """What the harness drives: ``act(env) -> rudder (N,)`` on a :class:`NavVecEnv`."""

    name: str

    def reset(self, env: NavVecEnv) -> None: ...

    def act(self, env: NavVecEnv) -> np.ndarray: ...


class PolicyController:
    """A trained PPO checkpoint: the deterministic rudder of ``env.observe()``.

    ``action="mean"`` (default) is ``model.deterministic_rudder`` — the Beta mean, what the
    exported ONNX graph returns; ``action="mode"`` uses the Beta mode instead (docs/interfaces.md
    allows either). They differ where the policy's Beta has α or β close to 1: the mode
    then sits on the rudder limit while the mean stays inside it.
    """

    name = "ppo"

    def __init__(self, checkpoint_path: str | Path, action: str = "mean", rudder_filter_s: float = 0.0):
        if action not in ("mode", "mean"):
            raise ValueError(f"action must be 'mode' or 'mean', got {action!r}")
        self.action = action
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
        self._filter = RudderFilter(self.rudder_filter_s, env.dt_s, np.zeros(env.n_envs))

    def act(self, env: NavVecEnv) -> np.ndarray:
        obs = torch.as_tensor(env.observe())
        with torch.no_grad():
            if self.action == "mean":
                rudder = self.model.deterministic_rudder(obs)[:, 0].numpy().astype(float)
            else:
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
