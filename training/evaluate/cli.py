"""``usv-eval``'s command line (usage in :mod:`training.evaluate`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path

from training import extra
from training.evaluate.context import CheckpointError, EvalContext
from training.evaluate.persistence import DEFAULT_RESULTS, json_safe, keep_earlier_results
from training.evaluate.scenarios import SCENARIO_MAX_STEPS, parse_overrides
from training.evaluate.tables import format_table
from training.defaults import default_checkpoint, missing_checkpoint_message
from training.los import LOSParams
from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION, parse_orbit_rudder_limit


MODULES = ("goal", "circle", "avoid")
"""The modules evaluated: the keys of :data:`training.evaluate.evaluators.EVALUATORS` (which needs
torch), here so that ``--help`` and the argument checks do not."""


def build_parser() -> argparse.ArgumentParser:
    modules = list(MODULES)
    p = argparse.ArgumentParser(prog="usv-eval", description="Evaluate trained policies (paper §4.2): navigation "
                                "against the LOS baseline (Table 3), avoidance per COLREGs encounter.",
                                epilog=extra.HELP + " (usv-eval encounters needs only the runtime.)")
    p.add_argument("module", choices=modules + ["all", "encounters"],
                   help="module to evaluate; encounters: the scenario library's traffic in closed loop, avoidance "
                   "on tracks against the range trigger (usv-eval encounters --help)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--checkpoint", type=Path, help="checkpoint of the one module evaluated")
    g.add_argument("--checkpoints", type=Path,
                   help="directory holding <module>/checkpoint.pt (default: runs/ where usv-train left one, "
                   "else the shipped models/checkpoints/)")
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
    """The checkpoint of each module: ``--checkpoint``, ``--checkpoints DIR/<module>``, or by
    default the run's, else the shipped one (:mod:`training.defaults`)."""
    if args.checkpoint is not None:
        if len(modules) != 1:
            raise CheckpointError("--checkpoint takes one module; use --checkpoints DIR with 'all'")
        paths = {modules[0]: args.checkpoint}
    elif args.checkpoints is not None:
        paths = {m: args.checkpoints / m / "checkpoint.pt" for m in modules}
    else:
        paths = {m: default_checkpoint(m) for m in modules}
        missing = [missing_checkpoint_message(m) for m, p in paths.items() if p is None]
        if missing:
            raise CheckpointError("checkpoint not found — " + "; ".join(missing))
    missing = [f"{m}: {p}" for m, p in paths.items() if not p.is_file()]
    if missing:
        raise CheckpointError("checkpoint not found — " + "; ".join(missing)
                              + " (train one with usv-train, or point --checkpoint/--checkpoints at it)")
    return paths


def check_args(parser: argparse.ArgumentParser, args) -> dict[str, float]:
    """Refuse bad values (exits with usage); the parsed ``--vessel-override`` pairs."""
    try:
        overrides = parse_overrides([kv for group in args.vessel_override for kv in group])
    except ValueError as e:
        parser.error(str(e))
    if args.episodes < 1:
        parser.error("--episodes must be ≥ 1")
    if args.contact_guard is not None and not 0 < args.contact_guard <= 10:
        parser.error(f"--contact-guard must lie in (0, 10] seconds, got {args.contact_guard:g}")
    return overrides


def context(args, module: str, checkpoint: Path, overrides: dict[str, float]) -> EvalContext:
    return EvalContext(module=module, checkpoint=checkpoint, episodes=args.episodes, seed=args.seed,
                       randomise=not args.no_randomise, overrides=overrides, random=not args.scenarios_only,
                       scenarios=not args.random_only, max_steps=args.max_steps,
                       scenario_max_steps=args.scenario_steps, los_direction=args.los_direction,
                       policy_action=args.policy_action, rudder_filter_s=args.rudder_filter,
                       actuation_delay_s=args.actuation_delay, orbit_rudder_limit_fraction=args.orbit_rudder_limit,
                       contact_guard_s=args.contact_guard, out_dir=args.out, figures=not args.no_figures,
                       progress=not args.quiet)


def results_record(args, argv_list, modules, overrides, records, figures, ckpt_info, wall_s: float) -> dict:
    """Everything the results file holds: the command, the settings, each checkpoint's
    provenance, the metric definitions and the records."""
    from training.evaluate.metrics import YAW_OSC_WINDOW_S
    return {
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
        "results": records, "figures": figures, "wall_s": round(wall_s, 2),
    }


def write_results(path: Path | None, result: dict) -> Path:
    """Write the results file (default :data:`DEFAULT_RESULTS`, whose earlier version is kept)."""
    path = DEFAULT_RESULTS if path is None else path
    if path.resolve() == DEFAULT_RESULTS.resolve():  # the default file: a rerun must not lose the last results
        kept = keep_earlier_results(path)
        if kept:
            print(f"usv-eval: kept the earlier {path} as {kept}", file=sys.stderr)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(json_safe(result), f, indent=1)
    return path


def main(argv: list[str] | None = None) -> int:
    argv_list = sys.argv[1:] if argv is None else list(argv)
    if argv_list[:1] == ["encounters"]:   # the closed loop on ONNX policies, not checkpoints
        from sitl.encounter_evaluation import main as encounters
        return encounters(argv_list[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    argv_list = sys.argv[1:] if argv is None else list(argv)
    overrides = check_args(parser, args)
    extra.require("usv-eval")
    modules = list(MODULES) if args.module == "all" else [args.module]
    try:
        checkpoints = resolve_checkpoints(args, modules)
    except CheckpointError as e:
        print(f"usv-eval: error: {e}", file=sys.stderr)
        return 2
    import torch

    from training.evaluate.evaluators import EVALUATORS
    torch.set_num_threads(1)  # small batched MLPs; also keeps the figures independent of the core count
    records, figures, ckpt_info = [], [], {}
    t0 = time.time()
    for module in modules:
        ctx = context(args, module, checkpoints[module], overrides)
        print(f"usv-eval: evaluating {module}: {ctx.checkpoint}", file=sys.stderr, flush=True)
        try:
            records += EVALUATORS[module](ctx)
        except CheckpointError as e:
            print(f"usv-eval: error: {e}", file=sys.stderr)
            return 2
        figures += ctx.figure_paths
        ckpt_info[module] = ctx.checkpoint_info
    print(format_table(records))
    result = results_record(args, argv_list, modules, overrides, records, figures, ckpt_info, time.time() - t0)
    path = write_results(args.json, result)
    print(f"results: {path}" + (f"; figures: {', '.join(figures)}" if figures else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
