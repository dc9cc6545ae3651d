"""``usv-train {goal,circle,avoid}``: train one policy with PPO, resumably.

Writes into ``--out`` (default ``runs/<task>``): ``config.json``, ``history.jsonl`` (every
invocation of the run with its config), ``metrics.csv`` (one row per PPO update),
``checkpoint.pt`` (every ``--checkpoint-every`` updates and at the end), ``reward_curve.png``
(like the paper's Figure 16) and TensorBoard events when tensorboard is installed. A run
that finds a checkpoint in its folder refuses to overwrite it unless told ``--resume``
(continue) or ``--restart`` (start over).

The hyperparameter flags are generated from :class:`training.config.PPOConfig`, one per
field: its flag (``--<field-name>`` unless the field names another), type, default and
help; booleans take ``--flag`` / ``--no-flag``. A flag not given takes the task's default
(:data:`training.config.TASK_DEFAULTS`). On ``--resume`` the checkpoint's config is
continued: the flags the field marks ``resume="given"`` may change it, run settings
(``resume="current"``: device, threads, checkpoint interval) take this invocation's value,
and the other hyperparameters are refused if given with a different value.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
import typing
from pathlib import Path

import numpy as np

from training import extra
from training.config import TASK_DEFAULTS, TASKS, PPOConfig, cli_flag

try:   # the training extra: without it --help works and main() names the extra to install
    import matplotlib
    import torch

    from training.ppo import train

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: E402
except ModuleNotFoundError as _e:
    extra.tolerate(_e)

FIELDS = {f.name: f for f in dataclasses.fields(PPOConfig)}
TYPES = typing.get_type_hints(PPOConfig)
UNSET = object()
"""What a hyperparameter flag holds after parsing when it was not given."""


def numbers(text: str) -> tuple[float, ...]:
    """``"3,12"`` → (3.0, 12.0)."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def value_parser(name: str):
    """Text → value of field ``name``: the field's own ``parse``, else from its type (a tuple:
    comma-separated numbers; an optional one also takes ``none``)."""
    if FIELDS[name].metadata.get("parse"):
        return FIELDS[name].metadata["parse"]
    tp = TYPES[name]
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    optional = type(None) in typing.get_args(tp)
    base = args[0] if optional else tp
    parse = numbers if typing.get_origin(base) is tuple else base

    def parse_optional(text: str):
        return None if text.strip().lower() == "none" else parse(text)
    parse_optional.__name__ = getattr(parse, "__name__", "value")   # argparse names it in its errors
    return parse_optional if optional else parse


def default_text(name: str) -> str:
    """``default X`` and the tasks that default otherwise."""
    f = FIELDS[name]
    per_task = [f"{task} {TASK_DEFAULTS[task][name]}" for task in TASKS if name in TASK_DEFAULTS[task]]
    return f"default {f.default}" + (f"; {', '.join(per_task)}" if per_task else "")


def add_field_flag(group, name: str) -> None:
    """One flag for field ``name``: its default is the field's (a resume tells given flags apart
    by :data:`UNSET`, :func:`parse`)."""
    f, meta = FIELDS[name], FIELDS[name].metadata
    resume = {"given": "; may change on --resume", "current": "; this invocation's value also on --resume",
              "keep": ""}[meta["resume"]]
    help_text = f"{meta['help']} ({default_text(name)}{resume})".replace("%", "%%")
    if TYPES[name] is bool:
        group.add_argument(cli_flag(name), dest=name, action=argparse.BooleanOptionalAction, default=f.default,
                           help=help_text)
    else:
        group.add_argument(cli_flag(name), dest=name, type=value_parser(name), default=f.default,
                           metavar=meta.get("metavar") or cli_flag(name)[2:].upper().replace("-", "_"), help=help_text)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-train", description="Train a goal, circle or avoidance policy with PPO.",
                                 epilog=extra.HELP)
    ap.add_argument("task", choices=TASKS, help=FIELDS["task"].metadata["help"])
    ap.add_argument("--out", type=Path, help="run folder (default runs/<task>)")
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    group.add_argument("--restart", action="store_true", help="discard the folder's checkpoint and start over")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    hyper = ap.add_argument_group("hyperparameters and run settings (training.config.PPOConfig)")
    for name in FIELDS:
        if name != "task":
            add_field_flag(hyper, name)
    return ap


def parse(argv=None) -> tuple[argparse.ArgumentParser, argparse.Namespace, dict]:
    """The parser, the parsed arguments and the fields whose flags were given (checked)."""
    ap = build_parser()
    names = [n for n in FIELDS if n != "task"]
    args = ap.parse_args(argv, namespace=argparse.Namespace(**{n: UNSET for n in names}))
    given = {n: getattr(args, n) for n in names if getattr(args, n) is not UNSET}
    for name, value in given.items():
        check = FIELDS[name].metadata.get("check")
        complaint = check(value) if check else None
        if complaint:
            ap.error(f"{cli_flag(name)} {complaint} got {value}")
    return ap, args, given


def resolve_config(ap, args, given: dict, checkpoint: Path) -> PPOConfig:
    """A new run: the task's defaults and the given flags. A resume: the checkpoint's config,
    changed as each field's ``resume`` mode allows (module docstring)."""
    if not args.resume:
        return PPOConfig.for_task(args.task, **given)
    saved = dict(torch.load(checkpoint, map_location="cpu", weights_only=False)["config"])
    if saved.get("task") != args.task:
        ap.error(f"{checkpoint} is a {saved.get('task')!r} run, not {args.task!r}")
    for name, value in given.items():
        if FIELDS[name].metadata["resume"] == "keep" and value != saved.get(name):
            ap.error(f"{cli_flag(name)} cannot change on --resume (the checkpoint's run has {saved.get(name)!r})")
        saved[name] = value
    for name, f in FIELDS.items():
        if f.metadata["resume"] == "current" and name not in given:
            saved[name] = f.default
    return PPOConfig(**saved)


def plot_training_curves(metrics_csv: Path, png: Path, window: int = 200) -> None:
    """Mean episodic return (moving average over ``window`` updates, §4.1) and success rate."""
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
    except Exception:  # tensorboard is optional: CSV and PNG only
        return None, None
    writer = SummaryWriter(str(out_dir / "tb"))

    def log(row):
        for k, v in row.items():
            if k not in ("update", "global_step"):
                writer.add_scalar(k, v, row["global_step"])
    return log, writer


def folder_problem(args, checkpoint: Path) -> str | None:
    """Why the run folder cannot be used as asked (None: it can)."""
    if checkpoint.exists() and not (args.resume or args.restart):
        return f"{checkpoint} exists; pass --resume to continue it or --restart to start over"
    if args.resume and not checkpoint.exists():
        return f"--resume given but {checkpoint} does not exist"
    return None


def write_history(out: Path, args, argv, cfg: PPOConfig) -> None:
    """Provenance: every invocation of the run, in order (a resumed run may change its settings)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "history.jsonl", "w" if args.restart or not args.resume else "a") as f:
        f.write(json.dumps({"utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                            "argv": ["usv-train", *(sys.argv[1:] if argv is None else argv)],
                            "config": dataclasses.asdict(cfg)}) + "\n")


def main(argv=None) -> int:
    ap, args, given = parse(argv)
    extra.require("usv-train")
    out = args.out or Path("runs") / args.task
    ckpt = out / "checkpoint.pt"
    problem = folder_problem(args, ckpt)
    if problem:
        print(f"usv-train: {problem}", file=sys.stderr)
        return 2
    cfg = resolve_config(ap, args, given, ckpt)
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        print("usv-train: --device cuda asked for, but torch sees no CUDA device", file=sys.stderr)
        return 2
    if cfg.buffer_size % cfg.minibatch_size:
        ap.error(f"the buffer of {cfg.n_envs} envs × {cfg.num_steps} steps = {cfg.buffer_size} is not a multiple of "
                 f"--minibatch-size {cfg.minibatch_size} (a short last minibatch would skew the update)")
    log_fn, writer = _tensorboard_logger(out)
    write_history(out, args, argv, cfg)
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
