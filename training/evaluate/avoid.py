"""Evaluation of the avoidance policy (paper §4.2.3): randomised encounters and the four
COLREGs scenarios; the avoidance counterparts of the
navigation modules: controllers, encounter rollouts, metrics and scenarios. The ``avoid``
evaluator is :func:`training.evaluate.evaluators.evaluate_avoid`; its figures are in
:mod:`training.evaluate.plots`, its table in :mod:`training.evaluate.tables`.

Per episode: outcome (clear / collision / truncated), steps, closest approach (obstacle
surface to own-ship centre), the heading deviation from the locked reference
(ψ − θ_ref accumulated over the episode, unwrapped: negative = turned to starboard, a
round turn to starboard reads below −180°) and the lateral offset, and COLREGs
compliance by the encounter's duty:

==============  ===================================================================
encounter       compliant when
==============  ===================================================================
head-on         starboard manoeuvre: turned ≥ 10° to starboard, never > 5° to port
right-crossing  starboard manoeuvre (as head-on)
overtaking      kept clear: no collision
left-crossing   stood on: heading within ±10° of the reference throughout
==============  ===================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from runtime import constants as C
from runtime.conventions import wrap_angle
from sitl import vessel as V
from sitl.world import collision_course_start, encounter_course
from training import avoid_env as A
from training import networks as N
from training.evaluate.metrics import hull_record, success_by_hull
from training.ppo import load_policy

STARBOARD_TURN_RAD = math.radians(10.0)
PORT_LIMIT_RAD = math.radians(5.0)
STAND_ON_RAD = math.radians(10.0)
STEP_SERIES = ("heading_dev", "lateral", "clearance", "rudder")
"""Per-step series of an encounter record, for figures: the results file keeps none of them, and
keeps the tracks (``"track"``, ``"obstacle"``) of the scenarios only."""


class AvoidPolicy:
    """Deterministic rudder of an avoidance checkpoint: the Beta mean (``action="mean"``, what
    the exported graph computes) or its mode."""

    name = "ppo"

    def __init__(self, checkpoint: Path, action: str = "mean"):
        if action not in ("mode", "mean"):
            raise ValueError(f"action must be 'mode' or 'mean', got {action!r}")
        self.action = action
        self.model, self.cfg, ckpt = load_policy(checkpoint)
        if self.cfg.task != "avoid":
            raise ValueError(f"{checkpoint} holds a {self.cfg.task!r} policy, not 'avoid'")
        self.image_size_px = self.cfg.image_size_px
        self.global_step = int(ckpt.get("global_step", 0))

    def act(self, obs: dict) -> np.ndarray:
        image, motion = torch.as_tensor(obs["radar_image"]), torch.as_tensor(obs["motion"])
        with torch.no_grad():
            if self.action == "mean":
                return self.model.deterministic_rudder(image, motion)[:, 0].numpy()
            dist = self.model.distribution({"radar_image": image, "motion": motion})
            return N.unit_to_rudder(N.beta_mode(dist.concentration1, dist.concentration0)).numpy()


class ScriptedStarboardTurn:
    """Baseline for the randomised batch: hard starboard rudder from the first frame until the
    heading is ``turn_deg`` to starboard of the reference, then hold it (P on the heading
    error). It reads the true heading change from the environment instead of perceiving
    anything, and turns whatever the encounter (so it never stands on): a yardstick for how
    many of the encounters a prompt, full-authority starboard turn clears on each hull."""

    name = "scripted"

    def __init__(self, env: A.AvoidVecEnv, turn_deg: float = 90.0, gain_per_rad: float = 3.0):
        self.env, self.turn_rad, self.gain = env, math.radians(turn_deg), gain_per_rad

    def act(self, obs: dict) -> np.ndarray:
        dev = self.env.heading_change            # + to port
        hold = np.clip(self.gain * (-self.turn_rad - dev), -V.RUDDER_LIMIT_RAD, V.RUDDER_LIMIT_RAD)
        return np.where(dev > -self.turn_rad + 0.2, -V.RUDDER_LIMIT_RAD, hold)


class RadarContactGuard:
    """``policy`` until the scan itself predicts contact within ``trigger_s`` (range of the
    nearest return minus R_usv, over its fall since the previous scan, the return within
    ``bow_sector_rad`` of the bow); from then on to the end of the encounter, full starboard
    rudder until the heading lies ``turn_deg`` to starboard of the locked reference, or of
    where the policy had already turned if that is further, then hold it (P on the heading
    error, as :class:`ScriptedStarboardTurn`). Reads only the radar ranges and the heading
    change, both of which a boat has. ``usv-eval avoid --contact-guard S`` plays it beside
    the policy. COLREGs rule 17(b) asks that last-moment action of a stand-on vessel too, and
    rule 17(c) bars her a turn to port for a vessel on her port side: the guard turns to
    starboard. Each slot's guard restarts at its encounter's first frame."""

    name = "ppo+guard"

    def __init__(self, env, policy, trigger_s: float, bow_sector_rad: float = math.radians(60.0),
                 turn_deg: float = 90.0, gain_per_rad: float = 3.0):
        self.env, self.policy, self.trigger_s, self.bow_sector_rad = env, policy, trigger_s, bow_sector_rad
        self.turn_rad, self.gain = math.radians(turn_deg), gain_per_rad
        self.previous_range = np.full(env.n_envs, np.nan)
        self.latched = np.zeros(env.n_envs, bool)
        self.target_dev_rad = np.zeros(env.n_envs)
        """Heading change (+ to port) the guard steers to once latched: −turn, or further to starboard."""

    def act(self, obs: dict) -> np.ndarray:
        env = self.env
        first = env.steps == 0                  # a new encounter in the slot: forget the last one
        self.latched[first] = False
        self.previous_range[first] = np.nan
        ranges = env.ranges
        nearest = ranges.argmin(axis=1)
        r = ranges[np.arange(len(nearest)), nearest]
        bearing = np.abs(wrap_angle(env.beam_angles[nearest]))
        closing_mps = (self.previous_range - r) / env.dt_s          # NaN on a first frame: no trigger
        with np.errstate(divide="ignore", invalid="ignore"):
            ttc = np.where(closing_mps > 0, (r - C.SAFETY_RADIUS_M) / closing_mps, np.inf)
        fire = ~self.latched & (ttc < self.trigger_s) & (bearing < self.bow_sector_rad) & (r < C.RADAR_RANGE_M)
        self.target_dev_rad[fire] = np.minimum(-self.turn_rad, env.heading_change[fire])
        self.latched |= fire
        self.previous_range = r
        dev = env.heading_change
        hold = np.clip(self.gain * (self.target_dev_rad - dev), -V.RUDDER_LIMIT_RAD, V.RUDDER_LIMIT_RAD)
        guard_rudder = np.where(dev > self.target_dev_rad + 0.2, -V.RUDDER_LIMIT_RAD, hold)
        return np.where(self.latched, guard_rudder, self.policy.act(obs))


def random_batch(ctx, image_size_px: int):
    """The randomised encounters of ``ctx`` (the same under the same seed for every controller):
    env, first observation, and each episode's hull record."""
    rand = V.VesselRandomisation() if ctx.randomise else V.NO_RANDOMISATION
    env = A.AvoidVecEnv(ctx.episodes, seed=ctx.seed, randomisation=rand, image_size_px=image_size_px,
                        nominal=V.VesselParams(**ctx.overrides))
    obs, _ = env.reset()
    for k, v in ctx.overrides.items():
        getattr(env.params, k)[:] = v
        if k == "hull_speed_mps":       # the encounters were placed for the drawn speed; sail at the new one
            env.state[:, V.U] = v
            obs["motion"] = env.motion()
    return env, obs, [hull_record(env.params, i) for i in range(env.n_envs)]  # finished slots redraw theirs


def run_encounters(env: A.AvoidVecEnv, policy, obs: dict, max_steps: int | None = None) -> list[dict]:
    """Play every slot of ``env`` from ``obs`` to its first end; per-episode records with tracks."""
    n = env.n_envs
    max_steps = max_steps or env.max_steps
    alive = np.ones(n, bool)
    ttc = env.time_to_contact_s()
    out = [dict(encounter=A.ENCOUNTERS[env.encounter[i]], time_to_contact_s=float(ttc[i]), track=[env.state[i, :2].copy()],
                obstacle=[env.obstacle_xy[i].copy()], heading_dev=[], lateral=[], clearance=[], rudder=[])
           for i in range(n)]
    for _ in range(max_steps):
        rudder = policy.act(obs)
        before_xy, before_v = env.obstacle_xy.copy(), env.obstacle_v.copy()
        obs, _r, term, trunc, info = env.step(rudder)
        final = info.get("final_obs", obs)
        for i in np.flatnonzero(alive):
            m = final["motion"][i]
            rec = out[i]
            rec["heading_dev"].append(float(info["heading_change_rad"][i]))
            rec["rudder"].append(float(np.clip(rudder[i], -V.RUDDER_LIMIT_RAD, V.RUDDER_LIMIT_RAD)))
            rec["lateral"].append(float(m[0]))
            rec["clearance"].append(float(info["clearance_m"][i]))
            # the env has reset finished slots already: rebuild the final positions from the motion vector
            rec["track"].append(np.array([m[0], m[1]], float))
            rec["obstacle"].append(before_xy[i] + before_v[i] * env.dt_s)
            if term[i] or trunc[i]:
                rec.update(success=bool(info["success"][i]), collision=bool(info["collision"][i]),
                           truncated=bool(trunc[i]), steps=int(info["episode_steps"][i]))
                alive[i] = False
        if not alive.any():
            break
    for i in np.flatnonzero(alive):
        out[i].update(success=False, collision=False, truncated=True, steps=max_steps)
    return [finish_record(r) for r in out]


def finish_record(r: dict) -> dict:
    # unwrap, so that a round turn past 180° keeps its side (a wrapped series had read the
    # head-on starboard loops, about one manoeuvre in five, as port turns)
    dev = np.unwrap(np.array(r["heading_dev"], float)) if r["heading_dev"] else np.zeros(1)
    starboard = bool(dev.min() <= -STARBOARD_TURN_RAD and dev.max() <= PORT_LIMIT_RAD)
    stood_on = bool(np.abs(dev).max() <= STAND_ON_RAD)
    duty = {"head_on": starboard, "right_crossing": starboard, "overtaking": not r["collision"],
            "left_crossing": stood_on}[r["encounter"]]
    r.update(min_clearance_m=float(np.min(r["clearance"])) if r["clearance"] else math.inf,
             max_starboard_deg=float(-math.degrees(dev.min())), max_port_deg=float(math.degrees(dev.max())),
             round_turn=bool(np.abs(dev).max() > math.pi),
             starboard_manoeuvre=starboard, stood_on=stood_on, colregs_compliant=bool(duty),
             time_s=r["steps"] * V.CONTROL_PERIOD_S)
    r["track"] = np.array(r["track"]).round(3).tolist()
    r["obstacle"] = np.array(r["obstacle"]).round(3).tolist()
    return r


TIME_TO_CONTACT_BINS_S = (0.0, 2.0, 3.0, 4.0, 6.0, math.inf)
"""Edges of the time-to-contact-at-first-sight bins of :func:`collision_by_time_to_contact`."""


def in_time_to_contact_bin(t_s, lo: float, hi: float):
    """Whether times ``t_s`` (scalar or array) fall in [lo, hi); the last bin (hi = inf) also
    holds inf, the encounters that would pass clear."""
    return (lo <= t_s) & ((t_s < hi) | (hi == math.inf))


def collision_by_time_to_contact(records: list[dict], edges=TIME_TO_CONTACT_BINS_S) -> list[dict]:
    """Collisions per bin of the time the radar horizon left (``time_to_contact_s`` at the
    encounter's first frame): where in that range an avoidance fails. The last bin also holds
    the encounters that would pass clear (inf). In the JSON an infinite ``to_s`` or
    ``time_to_contact_s`` reads null, as does the rate of an empty bin."""
    out = []
    for lo, hi in zip(edges, edges[1:]):
        rs = [r for r in records if in_time_to_contact_bin(r["time_to_contact_s"], lo, hi)]
        out.append({"from_s": lo, "to_s": hi, "episodes": len(rs), "collisions": sum(r["collision"] for r in rs),
                    "collision_rate": float(np.mean([r["collision"] for r in rs])) if rs else float("nan")})
    return out


def summarise(records: list[dict]) -> dict:
    def rate(key, rs):
        return float(np.mean([x[key] for x in rs])) if rs else float("nan")

    out = {"episodes": len(records), "success_rate": rate("success", records),
           "collision_rate": rate("collision", records), "truncation_rate": rate("truncated", records),
           "min_clearance_m": {"p5": float(np.percentile([x["min_clearance_m"] for x in records], 5)),
                               "median": float(np.median([x["min_clearance_m"] for x in records]))},
           "per_encounter": {}}
    if records and "time_to_contact_s" in records[0]:
        out["collision_by_time_to_contact"] = collision_by_time_to_contact(records)
    if records and "hull" in records[0]:
        out["success_by_hull"] = success_by_hull(records)
    for enc in A.ENCOUNTERS:
        rs = [x for x in records if x["encounter"] == enc]
        out["per_encounter"][enc] = {"episodes": len(rs), "collision_rate": rate("collision", rs),
                                     "success_rate": rate("success", rs),
                                     "colregs_compliance": rate("colregs_compliant", rs),
                                     "starboard_manoeuvre_rate": rate("starboard_manoeuvre", rs)}
    return out


@dataclass(frozen=True)
class Encounter:
    name: str
    encounter: str
    speed_mps: float
    distance_m: float = 9.0
    course_offset_deg: float = 0.0


SCENARIOS = (Encounter("overtaking", "overtaking", 0.6, 6.0), Encounter("head_on", "head_on", 1.0),
             Encounter("right_crossing", "right_crossing", 1.0), Encounter("left_crossing", "left_crossing", 1.0))
"""§4.2.3's four encounters on the nominal hull with the 1.0 m/s wind towards east."""


def scenario_env(image_size_px: int, overrides: dict) -> tuple[A.AvoidVecEnv, dict]:
    nominal = V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0, **overrides)
    env = A.AvoidVecEnv(len(SCENARIOS), seed=0, randomisation=V.NO_RANDOMISATION, nominal=nominal,
                        image_size_px=image_size_px)
    env.reset()
    v0 = nominal.hull_speed_mps
    for i, sc in enumerate(SCENARIOS):
        course = encounter_course(sc.encounter, A.REFERENCE_HEADING_RAD, math.radians(sc.course_offset_deg))
        start = collision_course_start((0, 0), A.REFERENCE_HEADING_RAD, v0, course, sc.speed_mps, sc.distance_m)
        env.place(i, A.ENCOUNTERS.index(sc.encounter), start, course, sc.speed_mps, C.OBSTACLE_RADIUS_M, v0)
    return env, env.observe_after_place(np.arange(len(SCENARIOS)))
