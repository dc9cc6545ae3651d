"""``usv-distill``: fold the radar contact guard into the avoidance actor (DAgger).

A PPO avoidance policy can turn too late in the encounters that leave little time; beside
it, :class:`~training.evaluate.avoid.RadarContactGuard` (a hard starboard turn once the scan
predicts contact within ``trigger_s``) catches many of them (``usv-eval avoid
--contact-guard``). Flying that rule beside the network would be a second controller in the
runtime. This tool instead teaches the network itself what the pair does,
so that the deployed avoidance stays one learned policy with the paper's inputs (§3.3.3):

=================  =====================================================================
teacher            the PPO checkpoint's deterministic rudder (Beta mean) with the
                   radar contact guard beside it, the guard run in shadow along
                   whichever trajectory is flown (it reads only ranges and heading)
student            a copy of the same network (trunk, actor and critic), trained
data               DAgger (Ross et al., 2011): iteration 0 flies the teacher,
                   iterations ≥ 1 fly the student; every frame is labelled with the
                   teacher's rudder and the aggregate of all iterations is kept; each
                   slot's first ``episodes/slots`` encounters are scored
actor loss         w·(mean_student − rudder_teacher)², both in the Beta's unit
                   interval, w = ``guard_weight`` on frames where the guard has taken
                   over and 1 elsewhere; plus ``kl_coef``·KL(teacher ‖ student) on
                   frames where it has not, to keep the policy's spread for PPO
critic loss        ``value_coef``·(V_student − V_teacher)² / Var(V_teacher): the
                   shared trunk moves, the critic is held to the teacher's values
encounters         the ``usv-eval avoid`` randomisation, on seeds of their own
                   (``SeedSequence([seed, 7919, iteration])``), never those of
                   the validation (100, 101) or test (0, 1, 2) batches
=================  =====================================================================

Writes into ``--out``: ``checkpoint_<steps>.pt`` after each iteration (the PPO checkpoint
format, so ``usv-eval``, ``usv-select``, ``usv-export`` and ``usv-train --resume`` take
it; ``steps`` = the teacher's PPO steps plus the environment steps flown here),
``checkpoint.pt`` (the last), ``distill.csv`` (one row per iteration: the flown controller's
collisions on its own encounters, losses, and the student's collisions on validation seed
``--val-seed``) and ``distill.png``. The checkpoint's ``extra["distillation"]`` records the
command, the teacher (path, sha256, steps, its own collisions on the validation seed), this
configuration and those rows. A teacher that is itself a distilled student is refused.

This departs from the paper, whose avoidance policy is PPO alone (§3.3.5); docs/training.md
gives the figures of both.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.policy import file_sha256
from sitl.vessel import VesselRandomisation
from training import avoid_env as A
from training import extra
from training import select_snapshot as S
from training.defaults import RUNS_DIR

try:   # the training extra: without it --help works and main() names the extra to install
    import matplotlib
    import torch
    from torch.distributions import Beta, kl_divergence
    from tqdm import tqdm

    from training import networks as N
    from training.evaluate import avoid as EA
    from training.ppo import PPOConfig, RunningMeanStd, load_policy, save_checkpoint

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: E402
except ModuleNotFoundError as _e:
    extra.tolerate(_e)

DEFAULT_OUT = RUNS_DIR / "avoid_distill"
DEFAULT_TEACHER = RUNS_DIR / "avoid" / "checkpoint.pt"
"""What ``usv-train avoid`` writes. The shipped avoidance checkpoint is itself a distilled
student, which a teacher must not be."""


@dataclass
class DistillConfig:
    """Every setting of a distillation run (table in the module docstring)."""

    teacher: str = ""
    """A PPO avoidance checkpoint (``usv-train avoid``), not a distilled one."""
    trigger_s: float = 3.0
    """The guard's trigger: predicted time to contact, s (``usv-eval avoid --contact-guard``)."""
    iterations: int = 5
    episodes_per_iteration: int = 1000
    slots: int = 250
    """Encounters flown side by side (vector env slots)."""
    epochs: int = 3
    """Passes over the aggregate per iteration."""
    minibatch_size: int = 256
    learning_rate: float = 1e-4
    guard_weight: float = 4.0
    kl_coef: float = 1e-3
    value_coef: float = 0.1
    seed: int = 7
    val_seed: int = 100
    val_episodes: int = 1000
    torch_threads: int = 1


class _Given:
    """A stand-in policy whose rudder was computed beforehand (the guard calls ``act``)."""

    def __init__(self):
        self.rudder = None

    def act(self, obs):
        return self.rudder


def teacher_frames(model, guard, given: _Given, obs: dict):
    """The teacher on one batch of frames: (rudder rad, latched bool, α, β, value), the guard's
    state advanced by one frame. ``given`` is the guard's policy; it returns the model's rudder."""
    with torch.no_grad():
        t = {"radar_image": torch.as_tensor(obs["radar_image"]), "motion": torch.as_tensor(obs["motion"])}
        value, dist = model.value_and_distribution(t)
        alpha, beta = dist.concentration1, dist.concentration0
        given.rudder = N.unit_to_rudder(N.beta_mean(alpha, beta)).numpy()
    rudder = guard.act(obs)
    return rudder, guard.latched.copy(), alpha.numpy(), beta.numpy(), value.numpy()


def collect(teacher_model, student_model, cfg: DistillConfig, image_size_px: int, iteration: int,
            fly_teacher: bool, progress: bool = True) -> tuple[dict, dict]:
    """Fly ``episodes_per_iteration`` encounters (the teacher, or the student's deterministic
    rudder) and label every frame with the teacher's rudder. Returns the frames and the flown
    controller's outcome counts."""
    quota = cfg.episodes_per_iteration // cfg.slots     # encounters scored per slot (distill() checks divisibility)
    children = np.random.SeedSequence([cfg.seed, 7919, iteration]).spawn(cfg.slots)
    env = A.AvoidVecEnv(cfg.slots, seed=children, randomisation=VesselRandomisation(), image_size_px=image_size_px)
    obs, _ = env.reset()
    given = _Given()
    guard = EA.RadarContactGuard(env, given, cfg.trigger_s)
    frames = {k: [] for k in ("radar_image", "motion", "target_rudder", "latched", "alpha", "beta", "value")}
    finished = np.zeros(cfg.slots, int)     # encounters each slot has ended
    done_eps = collisions = env_steps = 0
    bar = None
    if progress:
        bar = tqdm(total=cfg.episodes_per_iteration, unit="enc", dynamic_ncols=True,
                   desc=f"iteration {iteration}: fly {'teacher' if fly_teacher else 'student'}")
    while done_eps < cfg.episodes_per_iteration:
        rudder, latched, alpha, beta, value = teacher_frames(teacher_model, guard, given, obs)
        for k, v in (("radar_image", obs["radar_image"]), ("motion", obs["motion"]), ("target_rudder", rudder),
                     ("latched", latched), ("alpha", alpha), ("beta", beta), ("value", value)):
            frames[k].append(np.array(v, copy=True))
        if fly_teacher:
            flown = rudder
        else:
            with torch.no_grad():
                flown = student_model.deterministic_rudder(torch.as_tensor(obs["radar_image"]),
                                                           torch.as_tensor(obs["motion"]))[:, 0].numpy()
        obs, _r, term, trunc, info = env.step(flown)
        env_steps += cfg.slots
        ended = term | trunc
        # score each slot's first `quota` encounters only: the first N to end would favour short
        # ones (and collisions, which end early); a slot past its quota flies on for frames alone
        scored = ended & (finished < quota)
        finished += ended
        done_eps += int(scored.sum())
        collisions += int(info["collision"][scored].sum())
        if bar is not None:
            bar.update(int(scored.sum()))
    if bar is not None:
        bar.close()
    data = {k: np.concatenate(v) for k, v in frames.items()}
    return data, {"episodes": done_eps, "collisions": collisions, "env_steps": env_steps}


def merge(aggregate: dict | None, new: dict) -> dict:
    return new if aggregate is None else {k: np.concatenate([aggregate[k], new[k]]) for k in new}


def distillation_loss(model, batch: dict, cfg: DistillConfig, value_var: float):
    """The loss of the module docstring on one minibatch (torch tensors); returns (total,
    parts) with the parts as floats for the log."""
    value, dist = model.value_and_distribution({"radar_image": batch["radar_image"], "motion": batch["motion"]})
    mean = N.beta_mean(dist.concentration1, dist.concentration0)
    target = N.rudder_to_unit(batch["target_rudder"]).clamp(0.0, 1.0)
    latched = batch["latched"].float()
    weight = 1.0 + (cfg.guard_weight - 1.0) * latched
    action_loss = (weight * (mean - target) ** 2).mean()
    kl = kl_divergence(Beta(batch["alpha"], batch["beta"]), dist)
    kl_loss = ((1.0 - latched) * kl).mean()
    value_loss = ((value - batch["value"]) ** 2).mean() / max(value_var, 1e-8)
    total = action_loss + cfg.kl_coef * kl_loss + cfg.value_coef * value_loss
    return total, {"action_loss": action_loss.item(), "kl": kl_loss.item(), "value_loss": value_loss.item()}


def fit(model, optimizer, data: dict, cfg: DistillConfig, rng: np.random.Generator, progress: bool = True,
        desc: str = "fit") -> dict:
    """``epochs`` passes of minibatch Adam over ``data``; mean loss parts of the last pass."""
    n = len(data["target_rudder"])
    tensors = {k: torch.as_tensor(v) for k, v in data.items()}
    tensors["target_rudder"] = tensors["target_rudder"].float()
    value_var = float(np.var(data["value"]))
    bar = None
    if progress:
        bar = tqdm(total=cfg.epochs * math.ceil(n / cfg.minibatch_size), unit="batch", dynamic_ncols=True, desc=desc)
    model.train()
    for _ in range(cfg.epochs):
        sums, count = {}, 0
        perm = torch.as_tensor(rng.permutation(n))
        for start in range(0, n, cfg.minibatch_size):
            mb = perm[start:start + cfg.minibatch_size]
            loss, parts = distillation_loss(model, {k: v[mb] for k, v in tensors.items()}, cfg, value_var)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 0.5)
            optimizer.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v * len(mb)
            count += len(mb)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    model.eval()
    return {k: v / count for k, v in sums.items()}


def save_student(path: Path, teacher_ckpt: dict, model, optimizer, global_step: int, distillation: dict) -> None:
    """The student in the PPO checkpoint format, under the teacher's PPO config (the student
    has the same network and normalisation); ``extra["distillation"]`` says how it was made."""
    cfg = PPOConfig(**teacher_ckpt["config"])
    obs_rms, ret_rms = RunningMeanStd(), RunningMeanStd()
    obs_rms.load_state_dict(teacher_ckpt["obs_rms"])
    ret_rms.load_state_dict(teacher_ckpt["ret_rms"])
    extra = dict(teacher_ckpt.get("extra") or {})
    extra["distillation"] = distillation
    with torch.no_grad():
        save_checkpoint(path, cfg, model, optimizer, obs_rms, ret_rms, global_step, int(teacher_ckpt["update"]), extra)


CSV_FIELDS = ("iteration", "flown", "episodes", "collisions", "frames", "aggregate_frames", "guard_frames",
              "action_loss", "kl", "value_loss", "global_step", "val_seed", "val_episodes", "val_collisions",
              "checkpoint", "seconds")


def plot(rows: list[dict], path: Path, teacher_val: int | None) -> str:
    it = [int(r["iteration"]) for r in rows]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    val = [100 * int(r["val_collisions"]) / int(r["val_episodes"]) for r in rows]
    flown = [100 * int(r["collisions"]) / int(r["episodes"]) for r in rows]
    ax.plot(it, val, "o-", color="C0", label=f"student alone, validation seed {rows[0]['val_seed']}")
    ax.plot(it, flown, "s--", color="0.5", label="flown controller on its own encounters")
    if teacher_val is not None:
        ax.axhline(100 * teacher_val / int(rows[0]["val_episodes"]), color="C3", lw=1, ls=":",
                   label="PPO policy alone (teacher without guard), same seed")
    ax.axhline(2.0, color="k", lw=0.8, ls="--", label="2 % target")
    ax.set_xlabel("DAgger iteration (0: teacher flown)")
    ax.set_ylabel("collisions (%)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    bx.semilogy(it, [float(r["action_loss"]) for r in rows], "o-", label="rudder (weighted MSE, unit interval)")
    bx.semilogy(it, [float(r["value_loss"]) for r in rows], "s-", label="critic (relative MSE)")
    bx.set_xlabel("DAgger iteration")
    bx.set_ylabel("loss, last pass")
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3)
    fig.suptitle("Distilling the radar contact guard into the avoidance actor")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def command(cfg: DistillConfig, out: Path) -> str:
    """The ``usv-distill`` command line that reproduces ``cfg`` into ``out`` (flags only where
    they differ from the defaults, except the teacher and the output folder)."""
    d = DistillConfig()
    parts = ["usv-distill", "--teacher", str(cfg.teacher), "--out", str(out)]
    for field, flag in FLAGS:
        value = getattr(cfg, field)
        if value != getattr(d, field):
            parts += [flag, repr(value)]
    return shlex.join(parts)


def flag_dest(flag: str) -> str:
    return flag[2:].replace("-", "_")


def config_from_args(args: argparse.Namespace) -> DistillConfig:
    """The configuration a parsed ``usv-distill`` command line asks for (:data:`FLAGS`)."""
    return DistillConfig(teacher=str(args.teacher), **{field: getattr(args, flag_dest(flag)) for field, flag in FLAGS})


FLAGS = (("trigger_s", "--trigger"), ("iterations", "--iterations"), ("episodes_per_iteration", "--episodes"),
         ("slots", "--slots"), ("epochs", "--epochs"), ("learning_rate", "--learning-rate"),
         ("minibatch_size", "--minibatch-size"), ("guard_weight", "--guard-weight"), ("kl_coef", "--kl-coef"),
         ("value_coef", "--value-coef"), ("seed", "--seed"), ("val_seed", "--val-seed"),
         ("val_episodes", "--val-episodes"), ("torch_threads", "--threads"))
"""DistillConfig field → ``usv-distill`` flag."""


def check_config(cfg: DistillConfig) -> None:
    """ValueError for a setting a distillation cannot run with."""
    for name in ("iterations", "episodes_per_iteration", "slots", "epochs", "minibatch_size", "val_episodes",
                 "torch_threads"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be at least 1, got {getattr(cfg, name)}")
    if cfg.episodes_per_iteration % cfg.slots:
        raise ValueError(f"episodes per iteration ({cfg.episodes_per_iteration}) must be a multiple of the slots "
                         f"({cfg.slots}): each slot scores the same number of encounters")
    if not 0.0 < cfg.trigger_s <= 10.0:
        raise ValueError(f"trigger_s must lie in (0, 10], got {cfg.trigger_s}")
    if cfg.guard_weight <= 0 or cfg.learning_rate <= 0:
        raise ValueError(f"guard_weight and learning_rate must be positive, got {cfg.guard_weight}, "
                         f"{cfg.learning_rate}")
    if cfg.kl_coef < 0 or cfg.value_coef < 0:
        raise ValueError(f"kl_coef and value_coef must not be negative, got {cfg.kl_coef}, {cfg.value_coef}")


def load_teacher(path: Path):
    """(model, config, checkpoint) of a PPO avoidance teacher with a symmetric critic; ValueError otherwise."""
    try:
        model, cfg, ckpt = load_policy(path)
    except Exception as e:       # not a checkpoint, truncated, another format
        raise ValueError(f"{path} is not a readable checkpoint ({type(e).__name__}: {e})") from e
    if "distillation" in (ckpt.get("extra") or {}):
        raise ValueError(f"{path} is already a distilled student ({ckpt['extra']['distillation'].get('command')}); "
                         "distil from its PPO teacher")
    if cfg.task != "avoid":
        raise ValueError(f"{path} holds a {cfg.task!r} policy, not 'avoid'")
    if cfg.privileged_critic:
        raise ValueError(f"{path} has a privileged critic; distil from a symmetric one")
    for p in model.parameters():
        p.requires_grad_(False)
    return model, cfg, ckpt


def write_iteration(out: Path, path: Path, rows: list[dict], teacher_val: int) -> None:
    """``distill.csv`` and ``distill.png`` so far, and ``checkpoint.pt`` = the iteration's student."""
    with open(out / "distill.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        w.writerows(rows)
    plot(rows, out / "distill.png", teacher_val)
    tmp = out / "checkpoint.pt.tmp"
    tmp.write_bytes(path.read_bytes())
    os.replace(tmp, out / "checkpoint.pt")


def distill(cfg: DistillConfig, out: Path, progress: bool = True, log=print) -> Path:
    """Run the DAgger iterations of ``cfg``; returns the last student's checkpoint path."""
    check_config(cfg)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    teacher_path = Path(cfg.teacher)
    teacher_model, teacher_cfg, teacher_ckpt = load_teacher(teacher_path)
    student, _, _ = load_policy(teacher_path)
    optimizer = torch.optim.Adam(student.parameters(), lr=cfg.learning_rate, eps=1e-5)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(cfg.seed)
    global_step = int(teacher_ckpt.get("global_step", 0))
    rows: list[dict] = []
    aggregate = None
    _, teacher_val = S.score_batch("avoid", teacher_path, cfg.val_seed, cfg.val_episodes, None)
    log(f"teacher's PPO policy alone on validation seed {cfg.val_seed}: {teacher_val} collisions "
        f"of {cfg.val_episodes}")
    teacher = {"command": command(cfg, out), "teacher": str(teacher_path), "teacher_sha256": file_sha256(teacher_path),
               "teacher_global_step": global_step, "teacher_val_collisions": teacher_val,
               "config": dataclasses.asdict(cfg)}
    for iteration in range(cfg.iterations):
        t0 = time.monotonic()
        fly_teacher = iteration == 0
        data, outcome = collect(teacher_model, student, cfg, teacher_cfg.image_size_px, iteration, fly_teacher,
                                progress)
        aggregate = merge(aggregate, data)
        global_step += outcome["env_steps"]
        parts = fit(student, optimizer, aggregate, cfg, rng, progress, desc=f"iteration {iteration}: fit")
        path = out / f"checkpoint_{global_step}.pt"
        row = {"iteration": iteration, "flown": "teacher" if fly_teacher else "student",
               "episodes": outcome["episodes"], "collisions": outcome["collisions"],
               "frames": len(data["target_rudder"]), "aggregate_frames": len(aggregate["target_rudder"]),
               "guard_frames": int(aggregate["latched"].sum()), **{k: f"{v:.6g}" for k, v in parts.items()},
               "global_step": global_step, "val_seed": cfg.val_seed, "val_episodes": cfg.val_episodes,
               "checkpoint": path.name}
        save_student(path, teacher_ckpt, student, optimizer, global_step, {**teacher, "iterations": rows + [row]})
        _, val = S.score_batch("avoid", path, cfg.val_seed, cfg.val_episodes, None)
        row.update(val_collisions=val, seconds=round(time.monotonic() - t0, 1))
        rows.append(row)
        save_student(path, teacher_ckpt, student, optimizer, global_step, {**teacher, "iterations": list(rows)})
        write_iteration(out, path, rows, teacher_val)
        log(f"iteration {iteration} ({row['flown']} flown: {outcome['collisions']} collisions of "
            f"{outcome['episodes']}); aggregate {row['aggregate_frames']} frames, {row['guard_frames']} guarded; "
            f"student alone on seed {cfg.val_seed}: {val} collisions of {cfg.val_episodes} "
            f"(PPO teacher alone {teacher_val}); {row['seconds']:.0f} s")
    return out / "checkpoint.pt"


def build_parser() -> argparse.ArgumentParser:
    d = DistillConfig()
    ap = argparse.ArgumentParser(prog="usv-distill", description=__doc__.split("\n\n")[0], epilog=extra.HELP)
    ap.add_argument("--teacher", type=Path, default=DEFAULT_TEACHER,
                    help=f"PPO avoidance checkpoint (usv-train avoid; not a distilled one; default {DEFAULT_TEACHER})")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    ap.add_argument("--trigger", type=float, default=d.trigger_s, help="guard trigger, s of predicted time to "
                    f"contact (default {d.trigger_s:g})")
    ap.add_argument("--iterations", type=int, default=d.iterations, help=f"DAgger iterations (default {d.iterations})")
    ap.add_argument("--episodes", type=int, default=d.episodes_per_iteration,
                    help=f"encounters flown per iteration (default {d.episodes_per_iteration})")
    ap.add_argument("--slots", type=int, default=d.slots, help=f"encounters flown side by side (default {d.slots})")
    ap.add_argument("--epochs", type=int, default=d.epochs, help=f"passes over the aggregate per iteration "
                    f"(default {d.epochs})")
    ap.add_argument("--learning-rate", type=float, default=d.learning_rate, help=f"Adam (default {d.learning_rate:g})")
    ap.add_argument("--guard-weight", type=float, default=d.guard_weight,
                    help=f"loss weight of frames the guard has taken over (default {d.guard_weight:g})")
    ap.add_argument("--minibatch-size", type=int, default=d.minibatch_size,
                    help=f"frames per Adam step (default {d.minibatch_size})")
    ap.add_argument("--kl-coef", type=float, default=d.kl_coef,
                    help=f"weight of KL(teacher || student) off the guarded frames (default {d.kl_coef:g})")
    ap.add_argument("--value-coef", type=float, default=d.value_coef,
                    help=f"weight of the critic's relative squared error (default {d.value_coef:g})")
    ap.add_argument("--seed", type=int, default=d.seed, help=f"seed of the flown encounters and the shuffles "
                    f"(default {d.seed})")
    ap.add_argument("--val-seed", type=int, default=d.val_seed, help=f"validation batch seed (default {d.val_seed})")
    ap.add_argument("--val-episodes", type=int, default=d.val_episodes,
                    help=f"validation encounters (default {d.val_episodes})")
    ap.add_argument("--threads", type=int, default=d.torch_threads, help=f"torch threads (default {d.torch_threads})")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    extra.require("usv-distill")
    if not Path(args.teacher).is_file():
        print(f"usv-distill: teacher checkpoint {args.teacher} does not exist (train one with usv-train avoid, "
              "or name it with --teacher)", file=sys.stderr)
        return 2
    if (args.out / "checkpoint.pt").exists():
        print(f"usv-distill: {args.out} already holds a distillation; choose another --out", file=sys.stderr)
        return 2
    cfg = config_from_args(args)
    try:
        path = distill(cfg, args.out, progress=not args.quiet, log=lambda s: print(s, flush=True))
    except ValueError as e:
        print(f"usv-distill: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}, {args.out / 'distill.csv'} and {args.out / 'distill.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
