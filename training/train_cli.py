"""``usv-train {goal,circle,avoid}``: train one policy with PPO, resumably.

Writes into ``--out`` (default ``runs/<task>``): ``config.json``, ``metrics.csv`` (one row
per PPO update), ``checkpoint.pt`` (every ``--checkpoint-every`` updates and at the end),
``reward_curve.png`` (like the paper's Figure 16) and TensorBoard events when tensorboard
is installed. A run that finds a checkpoint in its folder refuses to overwrite it unless
told ``--resume`` (continue) or ``--restart`` (start over).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

from training.nav_env import parse_orbit_rudder_limit
from training.ppo import PPOConfig, train


def plot_training_curves(metrics_csv: Path, png: Path, window: int = 200) -> None:
    """Mean episodic return (moving average over ``window`` updates, §4.1) and success rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    with open(metrics_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    steps = np.array([float(r["global_step"]) for r in rows])
    ret = np.array([float(r["mean_return"]) for r in rows])
    succ = np.array([float(r["success_rate"]) for r in rows])

    def smooth(y):
        y = np.where(np.isfinite(y), y, np.nan)
        out = np.empty_like(y)
        for i in range(len(y)):
            seg = y[max(0, i - window + 1):i + 1]
            out[i] = np.nanmean(seg) if np.isfinite(seg).any() else np.nan
        return out

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, ret, color="0.8", lw=0.8, label="mean return (last 100 episodes)")
    ax.plot(steps, smooth(ret), color="C0", lw=1.8, label=f"moving average ({window} updates)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episodic return")
    ax2 = ax.twinx()
    ax2.plot(steps, succ, color="C2", lw=1.0, alpha=0.8, label="success rate")
    ax2.set_ylim(-0.02, 1.02)
    ax2.set_ylabel("success rate", color="C2")
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    labels = ax.get_legend_handles_labels()[1] + ax2.get_legend_handles_labels()[1]
    ax.legend(lines, labels, loc="lower right", fontsize=8)
    ax.set_title(f"PPO training: {metrics_csv.parent.name}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def _tensorboard_logger(out_dir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard not installed: CSV and PNG only
        return None, None
    writer = SummaryWriter(str(out_dir / "tb"))

    def log(row):
        for k, v in row.items():
            if k not in ("update", "global_step"):
                writer.add_scalar(k, v, row["global_step"])
    return log, writer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="usv-train", description="Train a goal, circle or avoidance policy with PPO.")
    ap.add_argument("task", choices=("goal", "circle", "avoid"))
    ap.add_argument("--steps", type=int, help="total environment steps (default: per task)")
    ap.add_argument("--seed", type=int, help="default 1; on --resume the run's own seed unless given "
                    "(a new seed gives the resumed run other episodes and action noise)")
    ap.add_argument("--out", type=Path, help="run folder (default runs/<task>)")
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    group.add_argument("--restart", action="store_true", help="discard the folder's checkpoint and start over")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    ap.add_argument("--n-envs", type=int, help="parallel environments; may change on --resume")
    ap.add_argument("--num-steps", type=int, help="rollout steps per environment and update (buffer = n-envs × "
                    "num-steps: 2048 / 1024, Table 2); may change on --resume")
    ap.add_argument("--minibatch-size", type=int, help="samples per gradient step; may change on --resume")
    ap.add_argument("--image-size", type=int, default=64, help="avoidance: radar image side in pixels (default 64)")
    ap.add_argument("--orbit-radius-range", type=lambda t: tuple(float(v) for v in t.split(",")),
                    help="circle: draw each episode's orbit radius from LO,HI metres (default: 5 m as the paper)")
    ap.add_argument("--orbit-radius-nominal-fraction", type=float,
                    help="circle, with --orbit-radius-range: share of episodes at R_r = 5 m (default 0)")
    ap.add_argument("--orbit-rudder-limit", type=parse_orbit_rudder_limit, metavar="FRACTION|none",
                    default=argparse.SUPPRESS,
                    help="circle: redraw hulls whose orbit takes more than FRACTION of full rudder "
                    "(default 0.75; none keeps every draw); may change on --resume")
    ap.add_argument("--actuation-delay-range", type=lambda t: tuple(float(v) for v in t.split(",")),
                    metavar="LO,HI", help="goal/circle: per-episode actuation delay U(LO, HI) seconds (default none)")
    ap.add_argument("--snapshot-every", type=int, metavar="STEPS",
                    help="also keep checkpoint_<steps>.pt about every STEPS steps (default: latest only)")
    ap.add_argument("--encounter-weights", type=lambda t: tuple(float(v) for v in t.split(",")),
                    metavar="OT,HO,RC,LC",
                    help="avoid: relative frequency of overtaking, head-on, right- and left-crossing "
                    "encounters in training (default equal); may change on --resume")
    ap.add_argument("--slow-hull-fraction", type=float, metavar="F",
                    help="avoid: share of training encounters on slow-turning hulls (K 0.2-0.4, T 0.75-1.5 s; "
                    "default 0); may change on --resume")
    ap.add_argument("--short-contact-fraction", type=float, metavar="F",
                    help="avoid: share of training encounters redrawn until the time to contact at first sight "
                    "is under 3 s (default 0); may change on --resume")
    ap.add_argument("--privileged-critic", action="store_true", default=None,
                    help="avoid: the critic also reads simulator truth (obstacle offset and relative velocity, "
                    "hull response, time to contact); the exported actor does not. May be switched on at --resume")
    ap.add_argument("--learning-rate", type=float, metavar="LR",
                    help="Adam step size before annealing (default 2e-4, Table 2); may change on --resume")
    ap.add_argument("--no-randomise", action="store_true", help="train on the nominal hull only")
    ap.add_argument("--checkpoint-every", type=int, default=10, help="updates between checkpoints (default 10)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)

    out = args.out or Path("runs") / args.task
    ckpt = out / "checkpoint.pt"
    if ckpt.exists() and not (args.resume or args.restart):
        print(f"usv-train: {ckpt} exists; pass --resume to continue it or --restart to start over", file=sys.stderr)
        return 2
    if args.resume and not ckpt.exists():
        print(f"usv-train: --resume given but {ckpt} does not exist", file=sys.stderr)
        return 2
    if args.device.startswith("cuda"):
        import torch
        if not torch.cuda.is_available():
            print("usv-train: --device cuda asked for, but torch sees no CUDA device", file=sys.stderr)
            return 2

    overrides = dict(seed=1 if args.seed is None else args.seed, device=args.device, torch_threads=args.threads, image_size_px=args.image_size,
                     randomise_vessel=not args.no_randomise, checkpoint_every=args.checkpoint_every)
    if args.snapshot_every is not None:
        overrides["snapshot_every_steps"] = args.snapshot_every
    if args.actuation_delay_range:
        overrides["actuation_delay_range_s"] = args.actuation_delay_range
    if args.orbit_radius_nominal_fraction is not None:
        overrides["orbit_radius_nominal_fraction"] = args.orbit_radius_nominal_fraction
    if args.steps:
        overrides["total_steps"] = args.steps
    for name in ("n_envs", "num_steps", "minibatch_size"):
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                ap.error(f"--{name.replace('_', '-')} must be a positive integer, got {value}")
            overrides[name] = value
    if args.encounter_weights is not None:
        w = args.encounter_weights
        if len(w) != 4 or min(w) < 0 or not sum(w) > 0:
            ap.error(f"--encounter-weights needs four non-negative numbers, not all zero; got {w}")
        overrides["encounter_weights"] = w
    if args.slow_hull_fraction is not None:
        if not 0.0 <= args.slow_hull_fraction <= 1.0:
            ap.error(f"--slow-hull-fraction must lie in [0, 1], got {args.slow_hull_fraction}")
        overrides["slow_hull_fraction"] = args.slow_hull_fraction
    if args.short_contact_fraction is not None:
        if not 0.0 <= args.short_contact_fraction <= 1.0:
            ap.error(f"--short-contact-fraction must lie in [0, 1], got {args.short_contact_fraction}")
        overrides["short_contact_fraction"] = args.short_contact_fraction
    if args.privileged_critic:
        overrides["privileged_critic"] = True
    if args.learning_rate is not None:
        if not args.learning_rate > 0:
            ap.error(f"--learning-rate must be positive, got {args.learning_rate}")
        overrides["learning_rate"] = args.learning_rate
    if args.orbit_radius_range:
        overrides["orbit_radius_range_m"] = args.orbit_radius_range
    if hasattr(args, "orbit_rudder_limit"):          # given (its default is SUPPRESS: None means "none")
        overrides["orbit_rudder_limit_fraction"] = args.orbit_rudder_limit
    cfg = PPOConfig.for_task(args.task, **overrides)
    if args.resume:  # the checkpoint's own hyperparameters win over defaults; the step budget may grow
        import torch

        saved = dict(torch.load(ckpt, map_location="cpu", weights_only=False)["config"])
        saved.update({k: v for k, v in overrides.items()
                      if k in ("total_steps", "device", "torch_threads", "checkpoint_every", "orbit_radius_range_m",
                               "orbit_radius_nominal_fraction", "snapshot_every_steps", "actuation_delay_range_s",
                               "learning_rate", "encounter_weights", "orbit_rudder_limit_fraction",
                               "slow_hull_fraction", "short_contact_fraction", "privileged_critic", "n_envs", "num_steps", "minibatch_size")})
        if args.seed is not None:
            saved["seed"] = args.seed
        cfg = PPOConfig(**saved)

    if cfg.buffer_size % cfg.minibatch_size:
        ap.error(f"the buffer of {cfg.n_envs} envs × {cfg.num_steps} steps = {cfg.buffer_size} is not a multiple of "
                 f"--minibatch-size {cfg.minibatch_size} (a short last minibatch would skew the update)")
    log_fn, writer = _tensorboard_logger(out)
    out.mkdir(parents=True, exist_ok=True)
    # provenance: every invocation of the run, in order (a resumed run may change its settings)
    import json as _json
    import time as _time
    with open(out / "history.jsonl", "w" if args.restart or not args.resume else "a") as f:
        f.write(_json.dumps({"utc": _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime()),
                             "argv": ["usv-train", *(sys.argv[1:] if argv is None else argv)],
                             "config": dataclasses.asdict(cfg)}) + "\n")
    try:
        path = train(cfg, out, resume=ckpt if args.resume else None, progress=not args.quiet, log_fn=log_fn)
    except KeyboardInterrupt:
        print(f"\nusv-train: interrupted; the last checkpoint is {ckpt}", file=sys.stderr)
        return 130
    finally:
        if writer is not None:
            writer.close()
        if (out / "metrics.csv").exists():
            plot_training_curves(out / "metrics.csv", out / "reward_curve.png")
    print(f"usv-train: wrote {path}, {out / 'metrics.csv'} and {out / 'reward_curve.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
