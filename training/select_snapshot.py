"""``usv-select``: score a run's snapshots on validation seeds and name the one to ship.

A long PPO run keeps ``checkpoint_<steps>.pt`` snapshots (``usv-train --snapshot-every``), and
the deterministic policy's figures swing by points from one snapshot to the next. The shipped
policy is therefore chosen here, on randomised batches under *validation* seeds (default 100
and 101), and reported on the test seed 0 with ``usv-eval`` afterwards, so that the selection
does not flatter the reported figure.

Score: success rate for ``goal`` and ``circle``; collision-free rate (1 − collisions) for
``avoid``, whose target is the collision rate. Each figure comes with its 95 % Wilson interval:
two snapshots whose intervals overlap widely are not told apart by the batch.

Scores are cached in the CSV (one row per checkpoint file and seed, the file named by its
resolved path, size and modification time), so a rerun during a training scores only the
new snapshots, and a file rewritten in place is scored again.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import types
from pathlib import Path

import numpy as np

from runtime.policy import file_sha256
from training import extra
from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION, parse_orbit_rudder_limit

try:   # the training extra: without it --help works and main() names the extra to install
    import matplotlib
    import torch

    from training import evaluate as E
    from training.evaluate import avoid as EA

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: E402
except ModuleNotFoundError as _e:
    extra.tolerate(_e)

CSV_FIELDS = ("checkpoint", "size_bytes", "mtime_ns", "global_step", "seed", "episodes", "orbit_rudder_limit",
              "successes", "collisions")
DEFAULT_OUT = Path("out/select")


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial rate k/n (95 % at z = 1.96)."""
    if n <= 0:
        return math.nan, math.nan
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def checkpoint_step(path: Path) -> tuple[str, int]:
    """(task, global_step) stored in a checkpoint; ValueError for a file that is not one."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        return ckpt["config"]["task"], int(ckpt.get("global_step", 0))
    except Exception as e:  # a truncated file, another pickle, a foreign checkpoint
        raise ValueError(f"{path} is not a usv-train checkpoint ({type(e).__name__}: {e})") from None


def file_key(path: Path) -> tuple[str, int, int]:
    """(resolved path, size, mtime in ns): names one version of one file."""
    st = path.stat()
    return str(path.resolve()), st.st_size, st.st_mtime_ns


def collect_checkpoints(paths: list[Path]) -> list[Path]:
    """Checkpoint files from files and run folders (a folder gives its ``checkpoint*.pt``)."""
    out = []
    for p in paths:
        if p.is_dir():
            out.extend(sorted(p.glob("checkpoint*.pt")))
        elif p.is_file():
            out.append(p)
        else:
            raise FileNotFoundError(f"no checkpoint or run folder at {p}")
    if not out:
        raise FileNotFoundError(f"no checkpoint*.pt in {', '.join(map(str, paths))}")
    return out


def score_batch(task: str, checkpoint: Path, seed: int, episodes: int,
                orbit_rudder_limit: float | None) -> tuple[int, int]:
    """(successes, collisions) of the deterministic policy on the randomised batch of ``seed``:
    the same batch ``usv-eval <task> --random-only --seed <seed> --episodes <episodes>`` plays."""
    if task == "avoid":
        policy = EA.AvoidPolicy(checkpoint)
        ctx = types.SimpleNamespace(episodes=episodes, seed=seed, randomise=True, overrides={})
        env, obs, _ = EA.random_batch(ctx, policy.image_size_px)
        eps = EA.run_encounters(env, policy, obs)
        return sum(e["success"] for e in eps), sum(e["collision"] for e in eps)
    env = E.random_env(task, episodes, seed, True, {}, orbit_rudder_limit_fraction=orbit_rudder_limit)
    ro = E.run_episodes(env, E.PolicyController(checkpoint), progress=False)
    return int(ro.success.sum()), int(ro.collision.sum())


def _limit_key(limit: float | None) -> str:
    return "none" if limit is None else f"{limit:g}"


def load_cache(path: Path) -> dict[tuple, tuple[int, int]]:
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and set(CSV_FIELDS) - set(rows[0]):
        return {}                       # an older layout: score again
    return {(r["checkpoint"], int(r["size_bytes"]), int(r["mtime_ns"]), int(r["global_step"]), int(r["seed"]),
             int(r["episodes"]), r["orbit_rudder_limit"]): (int(r["successes"]), int(r["collisions"])) for r in rows}


def save_cache(path: Path, cache: dict[tuple, tuple[int, int]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for key, value in sorted(cache.items(), key=lambda kv: (kv[0][3], kv[0][0], kv[0][4])):
            w.writerow([*key, *value])
    tmp.replace(path)


def score_snapshots(checkpoints: list[Path], seeds: list[int], episodes: int, orbit_rudder_limit: float | None,
                    cache_path: Path, log=print) -> tuple[str, list[dict]]:
    """Score every checkpoint on every seed (cached); rows sorted by step. A run folder's
    ``checkpoint.pt`` that is a byte-for-byte copy of a snapshot of the same step is scored once,
    under the snapshot's name; checkpoints of other runs at the same step are kept apart."""
    seeds = list(dict.fromkeys(seeds))          # a seed given twice would count its batch twice
    cache = load_cache(cache_path)
    chosen: dict[tuple, tuple[Path, int]] = {}  # (step, sha256 of the file) → (path, step)
    task = None
    for path in dict.fromkeys(p.resolve() for p in checkpoints):
        t, step = checkpoint_step(path)
        if task is None:
            task = t
        elif t != task:
            raise ValueError(f"{path} holds a {t!r} policy; the others are {task!r}")
        same = (step, file_sha256(path))
        if same not in chosen or chosen[same][0].name == "checkpoint.pt":
            chosen[same] = (path, step)
    limit = orbit_rudder_limit if task == "circle" else None
    rows = []
    for path, step in sorted(chosen.values(), key=lambda ps: (ps[1], str(ps[0]))):
        k_ok = k_coll = n = 0
        per_seed = {}
        for seed in seeds:
            key = (*file_key(path), step, seed, episodes, _limit_key(limit))
            if key not in cache:
                log(f"usv-select: scoring {label(path)} ({step:,} steps) on seed {seed}, {episodes} episodes ...")
                cache[key] = score_batch(task, path, seed, episodes, limit)
                save_cache(cache_path, cache)      # nothing lost if the scoring is stopped
            ok, coll = cache[key]
            per_seed[seed] = (ok, coll)
            k_ok, k_coll, n = k_ok + ok, k_coll + coll, n + episodes
        good = n - k_coll if task == "avoid" else k_ok
        lo, hi = wilson_interval(good, n)
        rows.append(dict(checkpoint=path, global_step=step, per_seed=per_seed, episodes=n, score=good / n,
                         score_lo=lo, score_hi=hi, success_rate=k_ok / n, collision_rate=k_coll / n))
    return task, rows


def best_row(rows: list[dict]) -> dict:
    """Highest score; among equal scores the later snapshot (more training)."""
    return max(rows, key=lambda r: (r["score"], r["global_step"]))


def label(path: Path) -> str:
    """``run/checkpoint_<steps>.pt``: enough to tell two runs' snapshots apart."""
    return f"{path.parent.name}/{path.name}"


def format_rows(task: str, rows: list[dict], seeds: list[int]) -> str:
    score_name = "no-collision" if task == "avoid" else "success"
    head = f"{'checkpoint':<40} {'steps':>11} " + " ".join(f"{'seed ' + str(s):>14}" for s in seeds)
    head += f" {score_name:>13} {'95 % interval':>15}"
    lines = [head]
    best = best_row(rows)
    for r in rows:
        cells = []
        for s in seeds:
            ok, coll = r["per_seed"][s]
            n = r["episodes"] // len(seeds)
            cells.append(f"{(n - coll) / n if task == 'avoid' else ok / n:>14.3f}")
        mark = "  <- best" if r is best else ""
        lines.append(f"{label(r['checkpoint']):<40} {r['global_step']:>11,} {' '.join(cells)} {r['score']:>13.3f} "
                     f"{r['score_lo']:>7.3f}-{r['score_hi']:.3f}{mark}")
    return "\n".join(lines)


def plot_rows(task: str, rows: list[dict], path: Path) -> Path:
    best = best_row(rows)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for folder in dict.fromkeys(r["checkpoint"].parent for r in rows):     # one line per run folder
        rs = [r for r in rows if r["checkpoint"].parent == folder]
        steps = np.array([r["global_step"] for r in rs], float)
        score = np.array([r["score"] for r in rs])
        err = np.array([[r["score"] - r["score_lo"] for r in rs], [r["score_hi"] - r["score"] for r in rs]])
        ax.errorbar(steps, 100 * score, yerr=100 * err, fmt="o-", capsize=3,
                    label=f"{folder.name} (95 % Wilson interval)")
    ax.plot([best["global_step"]], [100 * best["score"]], "r*", ms=14, label=f"best: {label(best['checkpoint'])}")
    ax.set_xlabel("training steps")
    ax.set_ylabel(("collision-free" if task == "avoid" else "success") + " rate on validation seeds (%)")
    ax.set_title(f"{task}: snapshots on {rows[0]['episodes']:,} validation episodes each")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-select", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=extra.HELP)
    ap.add_argument("checkpoints", nargs="+", type=Path, help="checkpoint files or run folders")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101], help="validation seeds (default 100 101)")
    ap.add_argument("--episodes", type=int, default=1000, help="episodes per seed (default 1000)")
    ap.add_argument("--orbit-rudder-limit", type=parse_orbit_rudder_limit, default=ORBIT_RUDDER_LIMIT_FRACTION,
                    metavar="FRACTION|none", help=f"circle: as usv-eval (default {ORBIT_RUDDER_LIMIT_FRACTION:g})")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"folder of the score CSV (a cache shared by every run) and the PNG (default {DEFAULT_OUT})")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    args.seeds = list(dict.fromkeys(args.seeds))
    if args.episodes < 1:
        ap.error(f"--episodes must be positive, got {args.episodes}")
    extra.require("usv-select")
    try:
        checkpoints = collect_checkpoints(args.checkpoints)
    except FileNotFoundError as e:
        print(f"usv-select: {e}", file=sys.stderr)
        return 2
    out = args.out
    try:
        task, rows = score_snapshots(checkpoints, args.seeds, args.episodes, args.orbit_rudder_limit,
                                     out / "snapshot_scores.csv", log=lambda m: print(m, file=sys.stderr))
    except (ValueError, OSError) as e:
        print(f"usv-select: {e}", file=sys.stderr)
        return 2
    print(format_rows(task, rows, args.seeds))
    png = plot_rows(task, rows, out / "snapshot_scores.png")
    best = best_row(rows)
    print(f"best: {best['checkpoint']} ({best['global_step']:,} steps); scores in {out / 'snapshot_scores.csv'}, "
          f"plot {png}. Report it on the test seed with usv-eval {task} --checkpoint {best['checkpoint']} --seed 0")
    return 0


if __name__ == "__main__":
    sys.exit(main())
