"""Navigation environments (paper §3.2): goal-directed and circular, batched over N boats.

One class steps N independent episodes in one numpy call; the gymnasium classes in
:mod:`training.envs` are this class with N = 1.

=================  =======================================================================
Observation        circle: [θ_e, d_e, r, θ_total] (rad, m, rad/s, rad); goal: [θ_e, d_g, r]
                   built by :mod:`runtime.observations` (§3.2.3), float32
Action             rudder δ ∈ [-π/2, π/2] rad, + turns to port (§3.2.2); throttle held at 1
Reward             circle: r1 + 2·r2 + r3, +1000 on success, −1000 on hitting the buoy;
                   goal: r4 + r5, +1000 on success (§3.2.4, :mod:`training.rewards`)
Orbit radius       R_r = 5 m (§3.2.1), or per episode U(lo, hi) with ``orbit_radius_range_m``
                   (our training uses 3–12 m so one policy holds 5 m and 10 m orbits);
                   ``orbit_radius_nominal_fraction`` of the episodes keep R_r = 5 m
Start state        (x0, y0) ~ U(−12, 12)², ψ0 ~ U(0, 2π), r_g0 ~ U(50, 70), ψ_g0 ~ U(0, 2π),
                   goal = (x0, y0) + r_g0·(cos ψ_g0, sin ψ_g0) (§3.2.1); surge speed
                   U(0.5, 1)·hull speed; hull and wind drawn from the randomisation ranges
                   (circle: redrawn while the orbit would take more than 75 % of full
                   rudder, :data:`ORBIT_RUDDER_LIMIT_FRACTION`)
Episode end        terminated: goal d_g < E_g = 0.5 m; circle |θ_total| ≥ 2π − E_c, or
                   d_g < R_buoy = 0.8 m (collision); truncated after 500 steps (PPO bootstraps)
Control period     0.2 s (:data:`sitl.vessel.CONTROL_PERIOD_S`)
=================  =======================================================================

Every episode has its own random generator, spawned from the seed, so episode ``i`` of a
batch is the same episode a single environment seeded with the i-th spawned seed plays.
Finished episodes restart in the same call; the observation they ended on is returned in
``info["final_obs"]`` for bootstrapping.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from runtime import constants as C
from runtime import observations as ob
from sitl import vessel as V
from training import rewards as rw

TASKS = ("goal", "circle")


MAX_DELAY_STEPS = 2
"""Actuation delays up to (not including) this many control periods."""

ORBIT_RUDDER_LIMIT_FRACTION = 0.75
"""Circle: a drawn hull (with its wind) is redrawn while holding the episode's orbit would take
more than this share of full rudder in steady state (:meth:`VesselParams.orbit_hold_rudder_rad`).
A boat that needs more has too little rudder left to correct the lag and the drift: with
R_r = 5 m a slow-turning hull (K = 0.2) at 1.5 m/s in a 0.6 m/s drift needs 1.96 rad, more than
the stop. 4.3 % of the full ranges' draws at R_r = 5 m are redrawn. The formula leaves out the
speed lost in the turn, so the real margin is a little smaller than the quarter it reads as.
A circle policy's success falls steeply on hulls that need more than about 1.2 rad, which is
where this share puts the limit; ``None`` keeps every draw."""

MAX_HULL_DRAWS = 100


def parse_orbit_rudder_limit(text: str) -> float | None:
    """Command-line value of an orbit rudder limit: a fraction in (0, 1], or ``none``."""
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction in (0, 1] or 'none', got {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1] or be 'none', got {text}")
    return value


class NavVecEnv:
    def __init__(self, task: str, n_envs: int = 1, seed: int | None = None,
                 randomisation: V.VesselRandomisation | None = None,
                 orbit_radius_m: float = C.ORBIT_RADIUS_M, max_steps: int = 500,
                 dt_s: float = V.CONTROL_PERIOD_S, nominal: V.VesselParams | None = None,
                 orbit_radius_range_m: tuple[float, float] | None = None,
                 orbit_radius_nominal_fraction: float = 0.0,
                 actuation_delay_range_s: tuple[float, float] | None = None,
                 orbit_rudder_limit_fraction: float | None = ORBIT_RUDDER_LIMIT_FRACTION):
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        self.task, self.n_envs, self.max_steps, self.dt_s = task, n_envs, max_steps, dt_s
        self.orbit_radius_m = orbit_radius_m
        self.orbit_radius_range_m = orbit_radius_range_m
        if not 0.0 <= orbit_radius_nominal_fraction <= 1.0:
            raise ValueError(f"orbit_radius_nominal_fraction must lie in [0, 1], got {orbit_radius_nominal_fraction}")
        self.orbit_radius_nominal_fraction = float(orbit_radius_nominal_fraction)
        self.orbit_radii_m = np.full(n_envs, float(orbit_radius_m))
        if actuation_delay_range_s is not None and not \
                0.0 <= actuation_delay_range_s[0] <= actuation_delay_range_s[1] < MAX_DELAY_STEPS * dt_s:
            raise ValueError(f"actuation_delay_range_s must satisfy 0 ≤ lo ≤ hi < {MAX_DELAY_STEPS} × dt = "
                             f"{MAX_DELAY_STEPS * dt_s:g} s, got {actuation_delay_range_s}")
        self.actuation_delay_range_s = actuation_delay_range_s
        if orbit_rudder_limit_fraction is not None and not 0.0 < orbit_rudder_limit_fraction <= 1.0:
            raise ValueError(f"orbit_rudder_limit_fraction must lie in (0, 1] or be None, got {orbit_rudder_limit_fraction}")
        self.orbit_rudder_limit_fraction = orbit_rudder_limit_fraction if task == "circle" else None
        self.actuation_delay_s = np.zeros(n_envs)
        """Per episode: each command acts this long after it is given (link both ways + loop)."""
        self.past_rudder = np.zeros((n_envs, MAX_DELAY_STEPS))
        """Commands of the last steps, newest first (column k: k + 1 steps ago)."""
        self.randomisation = V.VesselRandomisation() if randomisation is None else randomisation
        self.nominal = nominal or V.VesselParams()
        self.obs_dim = 4 if task == "circle" else 3
        self.obs_names = ob.CIRCLE_OBS_NAMES if task == "circle" else ob.GOAL_OBS_NAMES
        self.state = np.zeros((n_envs, 6))
        self.params = self.randomisation.sample(np.random.default_rng(0), n_envs, self.nominal)
        self.goal_xy = np.zeros((n_envs, 2))
        self.theta_total = np.zeros(n_envs)
        self.bearing_prev = np.zeros(n_envs)
        self.steps = np.zeros(n_envs, dtype=int)
        self.seed(seed)

    # ----------------------------------------------------------------- seeding
    def seed(self, seed) -> None:
        """An int (or None) spawns one child seed per episode slot; a list gives each slot its own."""
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.n_envs:
                raise ValueError(f"need {self.n_envs} seeds, got {len(seed)}")
            children = seed
        else:
            children = np.random.SeedSequence(seed).spawn(self.n_envs)
        self.rngs = [np.random.default_rng(c) for c in children]

    # ----------------------------------------------------------------- reset
    def _reset_envs(self, idx: np.ndarray) -> None:
        for i in idx:
            rng = self.rngs[i]
            x0, y0 = rng.uniform(-12.0, 12.0, size=2)
            psi0 = rng.uniform(0.0, 2 * math.pi)
            r_g0 = rng.uniform(50.0, 70.0)
            psi_g0 = rng.uniform(0.0, 2 * math.pi)
            p, u0 = self._draw_hull(rng)
            V.put_params(self.params, i, p)
            if self.orbit_radius_range_m is not None:
                nominal = self.orbit_radius_nominal_fraction > 0 and rng.uniform() < self.orbit_radius_nominal_fraction
                self.orbit_radii_m[i] = self.orbit_radius_m if nominal else rng.uniform(*self.orbit_radius_range_m)
            if self.orbit_rudder_limit_fraction is not None:
                p, u0 = self._holdable_hull(rng, p, u0, self.orbit_radii_m[i])
                V.put_params(self.params, i, p)
            self.goal_xy[i] = (x0 + r_g0 * math.cos(psi_g0), y0 + r_g0 * math.sin(psi_g0))
            self.state[i] = (x0, y0, psi0, u0, 0.0, 0.0)
            if self.actuation_delay_range_s is not None:
                self.actuation_delay_s[i] = rng.uniform(*self.actuation_delay_range_s)
        self.past_rudder[idx] = 0.0
        self.steps[idx] = 0
        self.theta_total[idx] = 0.0
        bearing, _ = ob.goal_bearing(self.state[idx, V.X], self.state[idx, V.Y], self.goal_xy[idx, 0], self.goal_xy[idx, 1])
        self.bearing_prev[idx] = bearing

    def _draw_hull(self, rng) -> tuple[V.VesselParams, float]:
        """One hull (and wind) from the ranges, and a start speed of U(0.5, 1)·its hull speed."""
        p = self.randomisation.sample(rng, 1, self.nominal)
        return p, rng.uniform(0.5, 1.0) * float(p.hull_speed_mps[0])

    def _holdable_hull(self, rng, p: V.VesselParams, u0: float, radius_m: float):
        """Redraw hull and start speed until the orbit takes at most the limit's share of full rudder."""
        limit_rad = self.orbit_rudder_limit_fraction * V.RUDDER_LIMIT_RAD
        for _ in range(MAX_HULL_DRAWS):
            if float(p.orbit_hold_rudder_rad(radius_m)[0]) <= limit_rad:
                return p, u0
            p, u0 = self._draw_hull(rng)
        where = "the randomisation ranges" if self.randomisation != V.NO_RANDOMISATION else "the (fixed) nominal hull"
        raise ValueError(f"no hull of {where} holds a {radius_m:g} m orbit with at most "
                         f"{self.orbit_rudder_limit_fraction:.0%} of full rudder in {MAX_HULL_DRAWS} draws "
                         f"(the last draw needs {float(p.orbit_hold_rudder_rad(radius_m)[0]):.2f} rad, the limit is "
                         f"{limit_rad:.2f} rad); choose a stronger rudder or a larger orbit, or pass "
                         "orbit_rudder_limit_fraction=None")

    def reset_envs(self, idx) -> np.ndarray:
        """Start new episodes in slots ``idx``; returns every slot's observation."""
        self._reset_envs(np.asarray(idx))
        return self.observe()

    def set_state(self, i: int, state, goal_xy, params: V.VesselParams | None = None) -> np.ndarray:
        """Place episode ``i`` in a chosen start (validation scenarios); returns its observation."""
        self.state[i] = state
        self.goal_xy[i] = goal_xy
        if params is not None:
            V.put_params(self.params, i, params)
        self.steps[i] = 0
        self.past_rudder[i] = 0.0
        self.theta_total[i] = 0.0
        self.bearing_prev[i] = ob.goal_bearing(self.state[i, V.X], self.state[i, V.Y], *self.goal_xy[i])[0]
        return self.observe()[i]

    def reset(self, seed: int | None = None):
        if seed is not None:
            self.seed(seed)
        self._reset_envs(np.arange(self.n_envs))
        return self.observe(), {}

    # ----------------------------------------------------------------- observe
    def geometry(self):
        """(θ_e, d_g, d_e, bearing) of every boat."""
        vx, vy = V.world_velocity(self.state, self.params)
        course = ob.course_over_ground(vx, vy, self.state[:, V.PSI])
        bearing, d_g = ob.goal_bearing(self.state[:, V.X], self.state[:, V.Y], self.goal_xy[:, 0], self.goal_xy[:, 1])
        return ob.heading_error(course, bearing), d_g, d_g - self.orbit_radii_m, bearing

    def observe(self) -> np.ndarray:
        theta_e, d_g, d_e, _ = self.geometry()
        if self.task == "circle":
            return ob.circle_observation(theta_e, d_e, self.state[:, V.R], self.theta_total)
        return ob.goal_observation(theta_e, d_g, self.state[:, V.R])

    # ----------------------------------------------------------------- step
    def advance(self, rudder_rad) -> np.ndarray:
        """The next state under ``rudder_rad`` (pure). With an actuation delay d = k·dt + f
        (0 ≤ f < dt) the command given k + 1 steps ago acts for the first f seconds of the
        step and the one given k steps ago (k = 0: this one) for the rest."""
        rudder = np.broadcast_to(np.asarray(rudder_rad, dtype=float).reshape(-1), (self.n_envs,))
        if self.actuation_delay_range_s is None:
            return V.step(self.state, self.params, rudder, 1.0, self.dt_s)
        history = np.concatenate([rudder[:, None], self.past_rudder], axis=1)   # column j: j steps ago
        k = np.minimum((self.actuation_delay_s // self.dt_s).astype(int), MAX_DELAY_STEPS - 1)
        frac = self.actuation_delay_s - k * self.dt_s
        rows = np.arange(self.n_envs)
        mid = V.step(self.state, self.params, history[rows, k + 1], 1.0, frac, substeps=2)
        return V.step(mid, self.params, history[rows, k], 1.0, self.dt_s - frac)

    def step(self, rudder_rad):
        rudder = np.broadcast_to(np.asarray(rudder_rad, dtype=float).reshape(-1), (self.n_envs,))
        self.state = self.advance(rudder)
        self.past_rudder = np.concatenate([np.clip(rudder, -V.RUDDER_LIMIT_RAD, V.RUDDER_LIMIT_RAD)[:, None],
                                           self.past_rudder[:, :-1]], axis=1)
        self.steps += 1
        theta_e, d_g, d_e, bearing = self.geometry()
        if self.task == "circle":
            self.theta_total = ob.update_orbit_angle(self.theta_total, self.bearing_prev, bearing, d_e)  # eq. 11
            success = np.abs(self.theta_total) >= C.ORBIT_COMPLETE_RAD
            collision = d_g < C.BUOY_RADIUS_M
            reward = rw.circle_reward(theta_e, d_e, self.theta_total)
            reward = reward + np.where(success, rw.SUCCESS_REWARD_CIRCLE, 0.0) + np.where(collision, rw.COLLISION_REWARD_CIRCLE, 0.0)
            terminated = success | collision
        else:
            success = d_g < C.GOAL_TOLERANCE_M
            collision = np.zeros(self.n_envs, dtype=bool)
            reward = rw.goal_reward(theta_e, d_g) + np.where(success, rw.SUCCESS_REWARD_GOAL, 0.0)
            terminated = success
        self.bearing_prev = bearing
        truncated = (self.steps >= self.max_steps) & ~terminated
        obs = self.observe()
        done = terminated | truncated
        info = {"success": success, "collision": collision, "episode_steps": self.steps.copy()}
        if done.any():
            info["final_obs"] = obs.copy()
            idx = np.flatnonzero(done)
            self._reset_envs(idx)
            obs[idx] = self.observe()[idx]
        return obs, reward.astype(np.float32), terminated, truncated, info
