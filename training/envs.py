"""Gymnasium environments over the batched simulators, and the factory the trainer uses.

``gymnasium.make("usv/GoalNav-v0")``, ``"usv/CircleNav-v0"`` and ``"usv/Avoid-v0"`` give
single environments for third-party trainers; each is the batched class with N = 1, so
the two cannot drift apart. See :mod:`training.nav_env` and :mod:`training.avoid_env`
for the tables of observation, action, reward, start state and episode end.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from runtime.conventions import RUDDER_LIMIT_RAD
from training.avoid_env import AvoidVecEnv
from training.nav_env import NavVecEnv


def make_vec_env(task: str, n_envs: int, seed: int | None = None, image_size_px: int = 64, **kwargs):
    """The batched environment for ``task`` in {goal, circle, avoid}."""
    if task in ("goal", "circle"):
        return NavVecEnv(task, n_envs, seed=seed, **kwargs)
    if task == "avoid":
        return AvoidVecEnv(n_envs, seed=seed, image_size_px=image_size_px, **kwargs)
    raise ValueError(f"unknown task {task!r}; expected goal, circle or avoid")


class _SingleEnv(gym.Env):
    """A batched environment with N = 1 behind the gymnasium single-env API."""

    metadata = {"render_modes": []}
    action_space = spaces.Box(-RUDDER_LIMIT_RAD, RUDDER_LIMIT_RAD, shape=(1,), dtype=np.float32)

    def __init__(self, vec):
        self.vec = vec
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None or self._needs_reset:
            obs, info = self.vec.reset(seed=seed)
        else:  # subsequent episodes continue the env's own random stream
            obs, info = self.vec.reset_envs(np.arange(1)), {}
        self._needs_reset = False
        return self._one(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(action, dtype=float).reshape(1))
        if terminated[0] or truncated[0]:  # report the final observation, not the auto-reset one
            obs = info["final_obs"]
        one = {k: (v[0] if isinstance(v, np.ndarray) and v.shape[:1] == (1,) else v) for k, v in info.items() if k != "final_obs"}
        return self._one(obs), float(reward[0]), bool(terminated[0]), bool(truncated[0]), one

    @staticmethod
    def _one(obs):
        return {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0]


class GoalNavEnv(_SingleEnv):
    observation_space = spaces.Box(np.array([-math.pi, 0.0, -10.0], np.float32), np.array([math.pi, np.inf, 10.0], np.float32))

    def __init__(self, **kwargs):
        super().__init__(NavVecEnv("goal", 1, **kwargs))


class CircleNavEnv(_SingleEnv):
    observation_space = spaces.Box(np.array([-math.pi, -np.inf, -10.0, -4 * math.pi], np.float32),
                                   np.array([math.pi, np.inf, 10.0, 4 * math.pi], np.float32))

    def __init__(self, **kwargs):
        super().__init__(NavVecEnv("circle", 1, **kwargs))


class AvoidEnv(_SingleEnv):
    """``usv/Avoid-v0``: one encounter; observation ``{"radar_image": uint8 [1, H, W], "motion": float32 [6]}``."""

    def __init__(self, image_size_px: int = 64, **kwargs):
        super().__init__(AvoidVecEnv(1, image_size_px=image_size_px, **kwargs))
        self.observation_space = spaces.Dict({
            "radar_image": spaces.Box(0, 255, shape=(1, image_size_px, image_size_px), dtype=np.uint8),
            "motion": spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32),
        })
