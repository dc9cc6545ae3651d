"""Per-encounter comparison of avoidance controllers under the paper's own reward.

``python -m training.avoid_family CHECKPOINT [--seed S] [--episodes N]`` plays one randomised
batch of encounters (the ``usv-eval avoid`` batch of that seed) once per member of a small
family of controllers built around the policy, and keeps every encounter's return (the
environment's reward, §3.3.4, undiscounted) and outcome:

=====================  ======================================================================
member                 rudder
=====================  ======================================================================
``policy``             the checkpoint's deterministic rudder (Beta mean, as exported)
``scripted<D>``        :class:`~training.evaluate.avoid.ScriptedStarboardTurn` to D° (30, 60, 90)
``stbd<K>+policy``     full starboard for the first K control periods (3, 6, 10, 15), then the
                       policy
``port<K>+policy``     full port for the first K control periods (3, 6, 10), then the policy
``guard<S>s+policy``   with ``--guards``, S = 2, 3, 4: the policy until the radar alone says
                       contact is under S s away, then a hard starboard turn
                       (:class:`~training.evaluate.avoid.RadarContactGuard`); a rule a real
                       boat could run, unlike the oracles
=====================  ======================================================================

Because every member meets the same encounters, it can say, encounter by encounter, which
behaviour the reward pays best. Two per-encounter oracles summarise that (they use the
outcome, so no controller can be them; they bound what a choice among these behaviours buys):

* *return-max*: the member with the highest return in each encounter;
* *collision-min*: a member that clears the encounter, the best-paid of them (else return-max).

If the return-max oracle collided about as often as the policy, the paper's reward would be
what keeps the collision rate up; if it collides much less, the reward pays for avoiding those
encounters and the policy has not learnt to tell them apart. Writes a JSON of the figures and a
scatter of return against collision rate to ``--out`` (default ``out/avoid_family``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import types
from pathlib import Path

import matplotlib
import numpy as np
import torch

from sitl import vessel as V
from training.defaults import default_checkpoint, missing_checkpoint_message
from training.evaluate import avoid as EA

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

DEFAULT_OUT = Path("out/avoid_family")
SCRIPTED_TURNS_DEG = (30, 60, 90)
STARBOARD_PERIODS = (3, 6, 10, 15)
PORT_PERIODS = (3, 6, 10)


class HoldThenPolicy:
    """A fixed rudder for the first ``periods`` control periods of each encounter, then ``policy``."""

    def __init__(self, env, policy, rudder_rad: float, periods: int):
        self.env, self.policy, self.rudder_rad, self.periods = env, policy, rudder_rad, periods

    def act(self, obs: dict) -> np.ndarray:
        u = self.policy.act(obs)
        return np.where(self.env.steps < self.periods, self.rudder_rad, u)     # steps: periods flown so far


GUARD_TRIGGERS_S = (2.0, 3.0, 4.0)


def family(policy, guards: bool = False) -> dict:
    """Member name → factory(env) → controller with ``act(obs)`` (table above); the guard
    members only with ``guards``, as they answer another question than the oracles."""
    members = {"policy": lambda env: policy}
    for deg in SCRIPTED_TURNS_DEG:
        members[f"scripted{deg}"] = lambda env, d=deg: EA.ScriptedStarboardTurn(env, turn_deg=d)
    for k in STARBOARD_PERIODS:
        members[f"stbd{k}+policy"] = lambda env, k=k: HoldThenPolicy(env, policy, -V.RUDDER_LIMIT_RAD, k)
    for k in PORT_PERIODS:
        members[f"port{k}+policy"] = lambda env, k=k: HoldThenPolicy(env, policy, V.RUDDER_LIMIT_RAD, k)
    if guards:
        for t in GUARD_TRIGGERS_S:
            members[f"guard{t:g}s+policy"] = lambda env, t=t: EA.RadarContactGuard(env, policy, t)
    return members


def play(ctx, image_size_px: int, make) -> dict:
    """One pass over the batch of ``ctx``: per encounter the return, collision, time to contact
    at first sight and encounter type (the first episode of each slot only)."""
    env, obs, _ = EA.random_batch(ctx, image_size_px)
    n = env.n_envs
    out = {"time_to_contact_s": env.time_to_contact_s(), "encounter": env.encounter.copy()}
    controller = make(env)
    ret, collision, alive = np.zeros(n), np.zeros(n, bool), np.ones(n, bool)
    for _ in range(env.max_steps):
        obs, reward, terminated, truncated, info = env.step(controller.act(obs))
        ret[alive] += reward[alive]
        collision |= alive & info["collision"]
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    return {**out, "return": ret, "collision": collision}


def oracles(returns: np.ndarray, collisions: np.ndarray) -> dict:
    """Per-encounter choices over members × encounters arrays: the index of the return-max
    member, and of the collision-min member (best-paid of those that clear; return-max where
    none does)."""
    return_max = returns.argmax(axis=0)
    safe_returns = np.where(collisions, -np.inf, returns)
    any_safe = ~collisions.all(axis=0)
    collision_min = np.where(any_safe, safe_returns.argmax(axis=0), return_max)
    return {"return_max": return_max, "collision_min": collision_min, "any_safe": any_safe}


def compare(results: dict[str, dict]) -> dict:
    """Figures of a family's per-encounter results (name → :func:`play` output)."""
    names = list(results)
    returns = np.stack([results[k]["return"] for k in names])
    collisions = np.stack([results[k]["collision"] for k in names])
    n = returns.shape[1]
    cols = np.arange(n)
    pick = oracles(returns, collisions)
    ttc = results[names[0]]["time_to_contact_s"]
    summary = {"episodes": n, "members": {k: {"mean_return": float(results[k]["return"].mean()),
                                              "collision_rate": float(results[k]["collision"].mean())} for k in names}}
    for oracle in ("return_max", "collision_min"):
        chosen = pick[oracle]
        summary[f"oracle_{oracle}"] = {
            "mean_return": float(returns[chosen, cols].mean()),
            "collision_rate": float(collisions[chosen, cols].mean()),
            "chosen": {k: int(np.sum(chosen == i)) for i, k in enumerate(names)}}
    if "policy" in results:
        hit = results["policy"]["collision"]
        gain = returns[pick["collision_min"], cols] - results["policy"]["return"]
        summary["policy_collisions"] = {
            "count": int(hit.sum()),
            "some_member_clears": int(np.sum(hit & pick["any_safe"])),
            "best_clearing_member_pays_more": int(np.sum(hit & pick["any_safe"] & (gain > 0))),
            "mean_return_gain": float(gain[hit & pick["any_safe"]].mean()) if np.any(hit & pick["any_safe"]) else None}
    bins = []
    edges = EA.TIME_TO_CONTACT_BINS_S
    for lo, hi in zip(edges, edges[1:]):
        m = EA.in_time_to_contact_bin(ttc, lo, hi)
        bins.append({"from_s": lo, "to_s": None if hi == math.inf else hi, "episodes": int(m.sum()),
                     "collisions": {k: int(results[k]["collision"][m].sum()) for k in names}
                     | {"oracle_return_max": int(collisions[pick["return_max"], cols][m].sum())},
                     "mean_return": {k: float(results[k]["return"][m].mean()) if m.any() else None for k in names}})
    summary["by_time_to_contact"] = bins
    return summary


def plot(summary: dict, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for name, m in summary["members"].items():
        ax.scatter(100 * m["collision_rate"], m["mean_return"], color="C0" if name == "policy" else "0.5", zorder=3)
        ax.annotate(name, (100 * m["collision_rate"], m["mean_return"]), textcoords="offset points", xytext=(4, 3),
                    fontsize=8)
    for key, label, colour, size in (("oracle_return_max", "per-encounter return-max", "C3", 320),
                                     ("oracle_collision_min", "per-encounter collision-min", "C2", 110)):
        o = summary[key]             # drawn large then small, so that both show where they coincide
        ax.scatter(100 * o["collision_rate"], o["mean_return"], marker="*", s=size, color=colour, zorder=4, label=label)
    ax.axvline(2.0, color="k", lw=0.8, ls="--", label="2 % target")
    ax.set_xlabel("collisions (%)")
    ax.set_ylabel("mean return under the paper's reward")
    ax.set_title(f"Avoidance controllers on the same {summary['episodes']} encounters")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def chosen_members(ap, policy, names: list[str] | None, guards: bool) -> dict:
    """The members ``--members`` names (the policy always), else every manoeuvre member and the
    guards with ``--guards``."""
    if not names:
        return family(policy, guards=guards)
    members = family(policy, guards=True)
    unknown = sorted(set(names) - set(members))
    if unknown:
        ap.error(f"unknown members {unknown}; choose from {list(members)}")
    return {k: v for k, v in members.items() if k == "policy" or k in names}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.avoid_family", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path, nargs="?",
                    help="an avoidance checkpoint (default: runs/avoid/checkpoint.pt from usv-train avoid, else the "
                    "shipped models/checkpoints/avoid/checkpoint.pt)")
    ap.add_argument("--seed", type=int, default=0, help="batch seed (default 0, the usv-eval test seed)")
    ap.add_argument("--episodes", type=int, default=1000, help="encounters (default 1000)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--members", nargs="+", metavar="NAME",
                    help="play only these members, guards included (default: every manoeuvre member; the policy "
                    "is always played)")
    ap.add_argument("--guards", action="store_true", help="also play the guard members guard2s/3s/4s+policy")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be positive, got {args.episodes}")
    if args.checkpoint is None:
        args.checkpoint = default_checkpoint("avoid")
        if args.checkpoint is None:
            print(f"avoid_family: checkpoint not found — {missing_checkpoint_message('avoid')}", file=sys.stderr)
            return 2
    if not args.checkpoint.is_file():
        print(f"avoid_family: {args.checkpoint} does not exist", file=sys.stderr)
        return 2
    print(f"avoid_family: playing {args.checkpoint}", file=sys.stderr)
    torch.set_num_threads(args.threads)
    try:
        policy = EA.AvoidPolicy(args.checkpoint)
    except ValueError as e:
        print(f"avoid_family: {e}", file=sys.stderr)
        return 2
    ctx = types.SimpleNamespace(episodes=args.episodes, seed=args.seed, randomise=True, overrides={})
    results = {}
    members = chosen_members(ap, policy, args.members, args.guards)
    for i, (name, make) in enumerate(members.items(), 1):
        t0 = time.monotonic()
        results[name] = play(ctx, policy.image_size_px, make)
        print(f"[{i}/{len(members)}] {name:15s} return {results[name]['return'].mean():8.2f}  "
              f"collisions {100 * results[name]['collision'].mean():5.2f} %  ({time.monotonic() - t0:.0f} s)", flush=True)
    summary = compare(results)
    summary |= {"checkpoint": str(args.checkpoint), "global_step": policy.global_step, "seed": args.seed}
    for key in ("oracle_return_max", "oracle_collision_min"):
        o = summary[key]
        print(f"{key:22s} return {o['mean_return']:8.2f}  collisions {100 * o['collision_rate']:5.2f} %")
    if "policy_collisions" in summary:
        p = summary["policy_collisions"]
        print(f"policy collisions {p['count']}: a member clears {p['some_member_clears']}, and is paid more in "
              f"{p['best_clearing_member_pays_more']} (mean gain {p['mean_return_gain']})")
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"avoid_family_seed{args.seed}"
    (args.out / f"{stem}.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {args.out / (stem + '.json')} and {plot(summary, args.out / (stem + '.png'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
