"""Obstacle-avoidance environment (paper §3.3), batched over N encounters.

=================  =======================================================================
Observation        ``radar_image`` uint8 [1, H, W]: the §3.3.3 encoding of the 360-beam scan
                   (history decay γ_ri = 0.8, safety disc, heading pointer), in the local
                   frame of the locked reference (north-up here, θ_ref = π/2);
                   ``motion`` float32 [6]: [x', y', ψ', ẋ', ẏ', ψ̇'] (§3.3.3, §3.4);
                   with ``critic_state=True`` also ``critic_state`` float32 [9], simulator
                   truth for an asymmetric critic only (:meth:`AvoidVecEnv.critic_state`)
Action             rudder δ ∈ [-π/2, π/2] rad, + turns to port; throttle held at 1
Reward             r6 + 0.5·r7 + 0.5·r8 + r9 per step (§3.3.4, :mod:`training.rewards`);
                   −250 on collision, 0 on success
Start state        own ship at (0, 0) heading north at its hull speed; reference locked
                   there, (x_ref, y_ref, θ_ref) = (0, 0, π/2). One obstacle vessel (radius
                   U(0.5, 1.0) m, constant course and speed) from one of the four COLREGs
                   encounters, on a collision course (closest approach within ±0.5 m of
                   dead-on if the own ship held its course), its near edge 8–10 m away: just
                   inside the radar, as the runtime first sees an obstacle coming over the
                   radar horizon (paper §4.3: obstacles appear just outside the detection
                   range). Hull and wind drawn from the randomisation ranges (a training
                   curriculum may draw a share of them from the slow-turning corner,
                   ``slow_hull_fraction``, and a share with little time to contact,
                   ``short_contact_fraction``).
Traffic            the obstacle moves by its behaviour (:mod:`sitl.traffic`): ``hold`` (course
                   and speed) unless ``traffic_behaviours`` names several, one drawn per
                   episode (e.g. ``give_way`` gives way where COLREGs make it the give-way
                   vessel: head-on and left-crossing here)
Episode end        terminated: any beam < R_usv = 1 m (collision) or every beam reads
                   R_radar = 10 m (clear); truncated after 100 steps
=================  =======================================================================

Encounters (own ship heading north; obstacle course χ in ENU):

==============  ===========================  ==============  ============================
encounter       obstacle course               obstacle speed  own ship's duty (r9 +1 while)
==============  ===========================  ==============  ============================
head-on         south ± 10°                   0.5–2.0 m/s     give way: not turned to port
overtaking      north ± 10° (own overtakes)   0.2–0.6·v_own   keep clear: always +1
right-crossing  west ± 30° (from starboard)   0.5–2.0 m/s     give way: not turned to port
left-crossing   east ± 30° (from port)        0.5–2.0 m/s     stand on: course within ±10°
==============  ===========================  ==============  ============================

"Not turned to port" means heading deviation ψ − θ_ref ≤ 5° and no lateral offset
to port beyond 0.5 m (COLREGs rules 14–17 read for a single obstacle that holds its course).
The deviation is the heading change accumulated over the episode, not wrapped: a round turn
to starboard stays a starboard manoeuvre past 180°, and a loop to port never reads as one
(a wrapped deviation would count a 280° port loop as compliant).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from runtime import constants as C
from runtime import observations as ob
from runtime.radar_image import BatchRadarImageEncoder
from sitl import traffic as tr
from sitl import vessel as V
from runtime.conventions import wrap_angle
from sitl.radar import beam_angles, cast_radar
from sitl.world import ENCOUNTERS, collision_course_start, encounter_course
from training import rewards as rw

OVERTAKING, HEAD_ON, RIGHT_CROSSING, LEFT_CROSSING = range(4)
REFERENCE_HEADING_RAD = math.pi / 2
PORT_TURN_TOLERANCE_RAD = math.radians(5.0)
PORT_OFFSET_TOLERANCE_M = 0.5
STAND_ON_TOLERANCE_RAD = math.radians(10.0)


def colregs_compliant(encounter, heading_dev_rad, lateral_offset_m):
    """Per-step compliance of the own ship's manoeuvre with its duty in ``encounter`` (table above)."""
    give_way = (encounter == HEAD_ON) | (encounter == RIGHT_CROSSING)
    not_to_port = (heading_dev_rad <= PORT_TURN_TOLERANCE_RAD) & (lateral_offset_m >= -PORT_OFFSET_TOLERANCE_M)
    stand_on = np.abs(heading_dev_rad) <= STAND_ON_TOLERANCE_RAD
    return np.where(give_way, not_to_port, np.where(encounter == LEFT_CROSSING, stand_on, True))


ENCOUNTER_EDGE_DEPTH_M = (0.0, 2.0)
"""How far inside the radar range the obstacle's near edge starts: R_radar − U(0, 2) m. Two
metres is what a 5 m/s closing speed covers in the two 0.2 s scans the runtime's approach
detection needs. A start further inside leaves a head-on encounter too little room for even
a prompt, full 90° starboard turn."""


def encounter_start(rng: np.random.Generator, encounter: int, own_speed_mps: float):
    """Obstacle (position (2,), course, speed, radius) on a collision course with an own ship
    at the origin heading north at ``own_speed_mps`` (ranges in the table above)."""
    if encounter == OVERTAKING:
        offset, speed = rng.uniform(-1, 1) * math.radians(10), rng.uniform(0.2, 0.6) * own_speed_mps
    elif encounter == HEAD_ON:
        offset, speed = rng.uniform(-1, 1) * math.radians(10), rng.uniform(0.5, 2.0)
    elif encounter in (RIGHT_CROSSING, LEFT_CROSSING):
        offset, speed = rng.uniform(-1, 1) * math.radians(30), rng.uniform(0.5, 2.0)
    else:
        raise ValueError(f"unknown encounter {encounter}")
    course = encounter_course(ENCOUNTERS[encounter], REFERENCE_HEADING_RAD, offset)
    radius = rng.uniform(0.5, 1.0)
    centre_range = radius + C.RADAR_RANGE_M - rng.uniform(*ENCOUNTER_EDGE_DEPTH_M)
    miss = rng.uniform(-0.5, 0.5)    # the start lies `miss` off the relative track: range² = along² + miss²
    start = collision_course_start((0.0, 0.0), REFERENCE_HEADING_RAD, own_speed_mps, course, speed,
                                   distance_m=math.sqrt(centre_range ** 2 - miss ** 2), miss_m=miss)
    return start, float(wrap_angle(course)), speed, radius


SLOW_HULL_RANGES = {"rudder_gain_per_m": (0.2, 0.4), "yaw_time_constant_s": (0.75, 1.5)}
"""The slow-turning corner of the hull ranges (weak rudder, long yaw lag): about 18 % of the
draws, and the hulls on which an avoidance manoeuvre most often comes too late, for the policy
and for a hard scripted starboard turn alike (``usv-eval avoid``'s hull figure)."""


CRITIC_STATE_DIM = 9
"""Width of :meth:`AvoidVecEnv.critic_state`."""
SHORT_CONTACT_S = 3.0
"""Time to contact at first sight below which an encounter counts as short for the
``short_contact_fraction`` curriculum: the encounters in which most avoidance collisions
happen, though they are a minority of the draws."""
SHORT_CONTACT_TRIES = 100
"""Redraws allowed to find a short encounter for a hull before the last draw is kept (a slow own
ship overtaking, say, may have none)."""


def time_to_contact_s(own_velocity, offset_m, obstacle_velocity, reach_m) -> np.ndarray:
    """Seconds until an obstacle at ``offset_m`` (K, 2) from the own ship comes within
    ``reach_m`` of it, both holding their velocities over ground (K, 2): the smallest t ≥ 0 with
    |p + w·t| = reach, w the relative velocity; inf where they pass clear, 0 already in contact."""
    p = np.asarray(offset_m, float)
    w = np.asarray(obstacle_velocity, float) - np.asarray(own_velocity, float)
    a = np.sum(w * w, axis=1)
    b = 2.0 * np.sum(p * w, axis=1)
    c = np.sum(p * p, axis=1) - np.asarray(reach_m, float) ** 2
    disc = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        first = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    hits = (a > 0) & (disc >= 0) & (first >= 0)
    return np.where(c <= 0, 0.0, np.where(hits, first, np.inf))


class AvoidVecEnv:
    def __init__(self, n_envs: int = 1, seed=None, randomisation: V.VesselRandomisation | None = None,
                 image_size_px: int = 64, max_steps: int = 100, n_beams: int = C.RADAR_BEAMS,
                 dt_s: float = V.CONTROL_PERIOD_S, nominal: V.VesselParams | None = None,
                 encounter_weights=None, slow_hull_fraction: float = 0.0, short_contact_fraction: float = 0.0,
                 critic_state: bool = False, traffic_behaviours=None):
        self.n_envs, self.max_steps, self.dt_s = n_envs, max_steps, dt_s
        self.image_size_px = image_size_px
        self.randomisation = V.VesselRandomisation() if randomisation is None else randomisation
        if not 0.0 <= slow_hull_fraction <= 1.0:
            raise ValueError(f"slow_hull_fraction must lie in [0, 1], got {slow_hull_fraction}")
        self.slow_hull_fraction = float(slow_hull_fraction)
        """Training curriculum: this share of the encounters draws its hull from
        :data:`SLOW_HULL_RANGES` (other parameters from ``randomisation``); 0 as in evaluation."""
        self.slow_randomisation = dataclasses.replace(self.randomisation, **SLOW_HULL_RANGES)
        if not 0.0 <= short_contact_fraction <= 1.0:
            raise ValueError(f"short_contact_fraction must lie in [0, 1], got {short_contact_fraction}")
        self.short_contact_fraction = float(short_contact_fraction)
        """Training curriculum: this share of the encounters is redrawn (same hull) until its time
        to contact at first sight is under :data:`SHORT_CONTACT_S`; 0 as in evaluation."""
        self.with_critic_state = bool(critic_state)
        """Add ``obs["critic_state"]`` (:meth:`critic_state`) for an asymmetric critic in training."""
        self.traffic_behaviours = tuple(traffic_behaviours or ("hold",))
        """Behaviours of :data:`sitl.traffic.BEHAVIOURS` drawn per episode, equally (one: always it)."""
        for name in self.traffic_behaviours:
            tr.behaviour(name)                     # refuses an unknown name here, not mid-training
        self._presets = tr.BehaviourArrays.of([tr.BEHAVIOURS])
        self.behaviour = np.zeros(n_envs, dtype=int)
        """Per slot, the obstacle's behaviour: an index into :data:`sitl.traffic.BEHAVIOURS`."""
        self.traffic = tr.TrafficState.of(np.zeros((n_envs, 1, 2)))
        self.nominal = nominal or V.VesselParams()
        self.encounter_p = None if encounter_weights is None else np.asarray(encounter_weights) / np.sum(encounter_weights)
        self.beam_angles = beam_angles(n_beams)
        self.encoder = BatchRadarImageEncoder(n_envs, image_size_px)
        self.state = np.zeros((n_envs, 6))
        self.params = self.randomisation.sample(np.random.default_rng(0), n_envs, self.nominal)
        self.obstacle_xy = np.zeros((n_envs, 2))
        self.obstacle_v = np.zeros((n_envs, 2))
        self.obstacle_r = np.ones(n_envs)
        self.encounter = np.zeros(n_envs, dtype=int)
        self.best_advance = np.zeros(n_envs)
        self.heading_change = np.zeros(n_envs)
        """ψ − θ_ref accumulated step by step (unwrapped; + to port), for r9."""
        self.steps = np.zeros(n_envs, dtype=int)
        self.ranges = np.full((n_envs, n_beams), C.RADAR_RANGE_M)
        self._last_images = np.zeros((n_envs, image_size_px, image_size_px), np.uint8)
        self.seed(seed)

    def seed(self, seed) -> None:
        children = seed if isinstance(seed, (list, tuple)) else np.random.SeedSequence(seed).spawn(self.n_envs)
        self.rngs = [np.random.default_rng(c) for c in children]

    def _reset_envs(self, idx) -> None:
        for i in idx:
            rng = self.rngs[i]
            slow = self.slow_hull_fraction > 0 and rng.uniform() < self.slow_hull_fraction
            p = (self.slow_randomisation if slow else self.randomisation).sample(rng, 1, self.nominal)
            V.put_params(self.params, i, p)
            v0 = float(p.hull_speed_mps[0])
            short = self.short_contact_fraction > 0 and rng.uniform() < self.short_contact_fraction
            for _ in range(SHORT_CONTACT_TRIES if short else 1):
                enc = int(rng.choice(4, p=self.encounter_p))
                self.place(i, enc, *encounter_start(rng, enc, v0), own_speed_mps=v0)
                if short and self.time_to_contact_s([i])[0] < SHORT_CONTACT_S:
                    break
            if len(self.traffic_behaviours) > 1:       # no draw otherwise: the random stream stays as it was
                self.behaviour[i] = tr.BEHAVIOURS.index(self.traffic_behaviours[rng.integers(len(self.traffic_behaviours))])
            else:
                self.behaviour[i] = tr.BEHAVIOURS.index(self.traffic_behaviours[0])

    def place(self, i: int, encounter: int, obstacle_xy, course_rad: float, speed_mps: float, radius_m: float,
              own_speed_mps: float | None = None, behaviour: str | None = None) -> None:
        """Start episode ``i`` with a chosen obstacle (validation scenarios); the next
        observation of ``i`` is its first radar frame. ``behaviour``: the obstacle's (None:
        the slot's, as drawn)."""
        v0 = float(self.params.hull_speed_mps[i]) if own_speed_mps is None else own_speed_mps
        self.state[i] = (0.0, 0.0, REFERENCE_HEADING_RAD, v0, 0.0, 0.0)
        self.obstacle_xy[i] = obstacle_xy
        self.obstacle_v[i] = (speed_mps * math.cos(course_rad), speed_mps * math.sin(course_rad))
        self.obstacle_r[i] = radius_m
        if behaviour is not None:
            self.behaviour[i] = tr.BEHAVIOURS.index(tr.behaviour(behaviour).name)
        self.traffic.put(i, self.obstacle_v[i][None])
        self.encounter[i] = encounter
        self.best_advance[i] = 0.0
        self.heading_change[i] = 0.0
        self.steps[i] = 0
        self.encoder.history[i] = 0.0

    def _scan(self, idx):
        return cast_radar(self.state[idx, :2], self.state[idx, V.PSI], self.obstacle_xy[idx, None, :],
                          self.obstacle_r[idx, None], n_beams=len(self.beam_angles))

    def _encode(self, idx):
        """Scan and encode the environments ``idx``; returns their images (K, H, W)."""
        self.ranges[idx] = self._scan(idx)
        return self.encoder.encode(self.ranges[idx], self.beam_angles, self.state[idx, V.PSI],
                                   REFERENCE_HEADING_RAD, index=idx)

    def time_to_contact_s(self, idx=None) -> np.ndarray:
        """Per slot (or slots ``idx``): seconds until the obstacle's surface would come within
        R_usv of the own ship if both held their present velocity over ground, wind drift
        included (:func:`time_to_contact_s` with reach r_obstacle + R_usv). Taken at an
        encounter's first frame it says how much time the radar horizon leaves."""
        idx = np.arange(self.n_envs) if idx is None else np.asarray(idx)
        vx, vy = V.world_velocity(self.state[idx], V.take_params(self.params, idx))
        return time_to_contact_s(np.stack([vx, vy], axis=1), self.obstacle_xy[idx] - self.state[idx, :2],
                                 self.obstacle_v[idx], self.obstacle_r[idx] + C.SAFETY_RADIUS_M)

    def critic_state(self) -> np.ndarray:
        """Simulator truth for an asymmetric critic (float32 [N, CRITIC_STATE_DIM], each about
        unit scale): the obstacle's offset from the own ship / R_radar (x, y in the reference
        frame), its velocity relative to the own ship's velocity over ground / 3 m/s, its
        radius, the hull's rudder gain, yaw time constant and speed, and the time to contact
        (min(t, 10 s) / 10 s). The actor never sees it, and nothing deployed needs it."""
        vx, vy = V.world_velocity(self.state, self.params)
        rel_v = self.obstacle_v - np.stack([vx, vy], axis=1)
        p = self.params
        return np.column_stack([
            (self.obstacle_xy - self.state[:, :2]) / C.RADAR_RANGE_M, rel_v / 3.0,
            (self.obstacle_r - 0.75) / 0.25, (np.asarray(p.rudder_gain_per_m) - 0.5) / 0.3,
            (np.asarray(p.yaw_time_constant_s) - 0.75) / 0.75, (np.asarray(p.hull_speed_mps) - 2.25) / 0.75,
            np.minimum(self.time_to_contact_s(), 10.0) / 10.0]).astype(np.float32)

    def _observation(self, images, motion=None) -> dict:
        obs = {"radar_image": images[:, None].copy(), "motion": self.motion() if motion is None else motion.copy()}
        if self.with_critic_state:
            obs["critic_state"] = self.critic_state()
        return obs

    def motion(self):
        vx, vy = V.world_velocity(self.state, self.params)
        s = self.state
        return ob.to_local_frame(s[:, V.X], s[:, V.Y], s[:, V.PSI], vx, vy, s[:, V.R], 0.0, 0.0, REFERENCE_HEADING_RAD)

    def reset(self, seed=None):
        if seed is not None:
            self.seed(seed)
        everyone = np.arange(self.n_envs)
        self._reset_envs(everyone)
        return self.observe_after_place(everyone), {}

    def reset_envs(self, idx) -> dict:
        """Start new encounters in slots ``idx``; returns every slot's observation."""
        self._reset_envs(np.asarray(idx))
        return self.observe_after_place(idx)

    def observe_after_place(self, idx) -> dict:
        """Observation of every environment, after (re)placing ``idx``: their first frames."""
        self._last_images[idx] = self._encode(np.asarray(idx))
        return self._observation(self._last_images)

    def _steer_traffic(self) -> None:
        """The obstacles' velocities for this step (:func:`sitl.traffic.steer`, from the own
        ship's pose and velocity over ground now); ``hold``/``ignore`` obstacles untouched."""
        b = self._presets.take((0, self.behaviour))
        steered = np.flatnonzero(b.gives_way)
        if steered.size == 0:
            return
        vx, vy = V.world_velocity(self.state[steered], V.take_params(self.params, steered))
        state = tr.steer(self.traffic.take(steered), b.take((steered, None)), self.obstacle_xy[steered, None],
                         self.state[steered, :2], np.stack([vx, vy], axis=1), self.dt_s)
        for f in dataclasses.fields(state):
            getattr(self.traffic, f.name)[steered] = getattr(state, f.name)
        self.obstacle_v[steered] = state.velocity_xy[:, 0]

    def step(self, rudder_rad):
        rudder = np.broadcast_to(np.asarray(rudder_rad, dtype=float).reshape(-1), (self.n_envs,))
        heading_before = self.state[:, V.PSI].copy()
        self._steer_traffic()
        self.state = V.step(self.state, self.params, rudder, 1.0, self.dt_s)
        self.heading_change += wrap_angle(self.state[:, V.PSI] - heading_before)
        self.obstacle_xy = self.obstacle_xy + self.obstacle_v * self.dt_s
        self.steps += 1
        everyone = np.arange(self.n_envs)
        images = self._encode(everyone)
        motion = self.motion()
        x_l, y_l = motion[:, 0].astype(float), motion[:, 1].astype(float)
        compliant = colregs_compliant(self.encounter, self.heading_change, x_l)
        reward = rw.avoid_reward(y_l, self.best_advance, x_l, motion[:, 2], REFERENCE_HEADING_RAD, compliant)
        self.best_advance = np.maximum(self.best_advance, y_l)
        collision = self.ranges.min(axis=1) < C.SAFETY_RADIUS_M
        clear = np.all(self.ranges >= C.RADAR_RANGE_M, axis=1) & ~collision
        terminated = collision | clear
        reward = reward + np.where(collision, rw.COLLISION_REWARD_AVOID, 0.0) + np.where(clear, rw.SUCCESS_REWARD_AVOID, 0.0)
        truncated = (self.steps >= self.max_steps) & ~terminated
        done = terminated | truncated
        self._last_images = images
        info = {"success": clear, "collision": collision, "compliant": compliant,
                "encounter": self.encounter.copy(), "behaviour": self.behaviour.copy(), "episode_steps": self.steps.copy(),
                "heading_change_rad": self.heading_change.copy(),
                "clearance_m": np.linalg.norm(self.obstacle_xy - self.state[:, :2], axis=1) - self.obstacle_r}
        if done.any():
            info["final_obs"] = self._observation(images, motion)
            idx = np.flatnonzero(done)
            self._reset_envs(idx)
            return self.observe_after_place(idx), reward.astype(np.float32), terminated, truncated, info
        return self._observation(images, motion), reward.astype(np.float32), terminated, truncated, info
