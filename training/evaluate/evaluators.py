"""One evaluator per module (:data:`EVALUATORS`): ``evaluate(ctx) -> list[dict]`` plays the
module's randomised batch and validation scenarios and returns the result records, adding
its figures to ``ctx.figure_paths``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np

from runtime.policy import file_sha256
from training.evaluate import avoid as EA
from training.evaluate import plots
from training.evaluate.context import CheckpointError, EvalContext
from training.evaluate.controllers import Controller, LOSController, PolicyController
from training.evaluate.metrics import episode_metrics, hull_record, summarise
from training.evaluate.rollouts import Rollout, run_episodes
from training.evaluate.scenarios import SCENARIOS, orbit_limit_applies, random_env, scenario_env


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
            ctx.figure_paths.append(plots.plot_success_by_hull(eps, ctx, Path(ctx.out_dir) / f"hull_{ctx.module}.png"))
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
            ctx.figure_paths += plots.plot_scenarios(ctx, rollouts)
    return records


def _avoid_random_records(ctx: EvalContext, policy: EA.AvoidPolicy) -> list[dict]:
    """The randomised encounters under the policy, the scripted starboard turn and (with
    ``contact_guard_s``) the policy with the radar contact guard, all on the same encounters."""
    records, batches = [], {}
    controllers = [lambda env: policy, EA.ScriptedStarboardTurn]
    if ctx.contact_guard_s:
        controllers.append(lambda env: EA.RadarContactGuard(env, policy, ctx.contact_guard_s))
    for make_controller in controllers:
        env, obs, hulls = EA.random_batch(ctx, policy.image_size_px)
        controller = make_controller(env)
        eps = EA.run_encounters(env, controller, obs)
        for e, hull in zip(eps, hulls):
            e["hull"] = hull
        if ctx.figures and ctx.randomise and controller is policy:
            no_contact = [dict(e, no_collision=not e["collision"]) for e in eps]
            ctx.figure_paths.append(plots.plot_success_by_hull(no_contact, ctx, Path(ctx.out_dir) / "hull_avoid.png",
                                                               outcome="no_collision", label="collision-free rate"))
        batches[controller.name] = eps
        records.append({"module": "avoid", "kind": "random", "scenario": "random", "controller": controller.name,
                        "seed": ctx.seed, "metrics": EA.summarise(eps),
                        "episodes": [{k: v for k, v in e.items() if k not in ("track", "obstacle", *EA.STEP_SERIES)}
                                     for e in eps]})
    if ctx.figures:
        ctx.figure_paths.append(plots.plot_time_to_contact(batches, Path(ctx.out_dir) / "avoid_time_to_contact.png"))
    if ctx.figures and any(e["collision"] for e in batches["ppo"]):
        ctx.figure_paths.append(plots.plot_collision_rudders(batches["ppo"], batches["scripted"],
                                                             Path(ctx.out_dir) / "avoid_collisions.png"))
    return records


def evaluate_avoid(ctx: EvalContext) -> list[dict]:
    """Avoidance: randomised encounters (:func:`_avoid_random_records`) and/or the four
    COLREGs scenarios of §4.2.3."""
    policy = EA.AvoidPolicy(ctx.checkpoint, ctx.policy_action)
    ctx.checkpoint_info = {"path": str(ctx.checkpoint), "sha256": file_sha256(ctx.checkpoint),
                           "global_step": policy.global_step, "image_size_px": policy.image_size_px}
    records = _avoid_random_records(ctx, policy) if ctx.random else []
    if ctx.scenarios:
        env, obs = EA.scenario_env(policy.image_size_px, ctx.overrides)
        eps = EA.run_encounters(env, policy, obs)
        for sc, e in zip(EA.SCENARIOS, eps):
            records.append({"module": "avoid", "kind": "scenario", "scenario": sc.name, "controller": "ppo",
                            "metrics": {k: v for k, v in e.items() if k not in EA.STEP_SERIES}})
        if ctx.figures:
            ctx.figure_paths.append(plots.plot_encounters(eps, Path(ctx.out_dir) / "fig20_avoid.png"))
    return records


EVALUATORS: dict[str, Callable[[EvalContext], list[dict]]] = {
    "goal": evaluate_navigation,
    "circle": evaluate_navigation,
    "avoid": evaluate_avoid,
}
"""Module name → evaluator; ``usv-eval``'s module choices and ``all`` come from it."""
