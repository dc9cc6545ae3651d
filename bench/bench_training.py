"""Training throughput: the batched circle environment against one gymnasium environment
stepped in a Python loop, and the wall time a training run took to reach its target.

    python bench/bench_training.py [--envs 16 256] [--steps 20000] [--metrics runs/circle/metrics.csv]

Environment figures are medians of ``--repeats`` runs measured side by side in one
process (random actions, no policy). The time-to-target figure is read from a
training run's ``metrics.csv`` (first update whose rolling success rate reaches
``--target``); it reflects the machine and load of that run.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import training  # noqa: E402,F401  (registers the environments)
from training.nav_env import NavVecEnv  # noqa: E402


def median_rate(fn, steps: int, repeats: int) -> float:
    fn(steps // 10)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(steps)
        times.append(time.perf_counter() - t0)
    return steps / statistics.median(times)


def single_env_rate(steps: int, repeats: int) -> float:
    env = gym.make("usv/CircleNav-v0")
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def run(k):
        for _ in range(k):
            _, _, te, tr, _ = env.step(rng.uniform(-1.5, 1.5, 1).astype(np.float32))
            if te or tr:
                env.reset()
    return median_rate(run, steps, repeats)


def batched_rate(n_envs: int, steps: int, repeats: int) -> float:
    env = NavVecEnv("circle", n_envs, seed=0)
    env.reset()
    rng = np.random.default_rng(0)

    def run(k):
        for _ in range(max(1, k // n_envs)):
            env.step(rng.uniform(-1.5, 1.5, n_envs))
    return median_rate(run, steps, repeats)


def time_to_target(metrics: Path, target: float):
    with open(metrics) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    t, last_step = 0.0, 0
    for r in rows:
        step = int(r["global_step"])
        t += (step - last_step) / max(float(r["steps_per_s"]), 1e-9)
        last_step = step
        if float(r["success_rate"]) >= target:
            return step, t
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[16, 256])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--metrics", type=Path, default=Path("runs/circle/metrics.csv"))
    ap.add_argument("--target", type=float, default=0.98)
    args = ap.parse_args(argv)
    single = single_env_rate(args.steps // 4, args.repeats)
    print(f"{'environment':40s} {'steps/s':>12s} {'vs single':>10s}")
    print(f"{'gymnasium CircleNav-v0, Python loop':40s} {single:12,.0f} {1.0:9.1f}x")
    for n in args.envs:
        rate = batched_rate(n, args.steps, args.repeats)
        print(f"{f'NavVecEnv circle, {n} envs, one call':40s} {rate:12,.0f} {rate / single:9.1f}x")
    if args.metrics.exists():
        hit = time_to_target(args.metrics, args.target)
        if hit:
            print(f"\n{args.metrics}: rolling success ≥ {args.target:.0%} first at {hit[0]:,} steps, "
                  f"{hit[1] / 60:.1f} min of training wall time")
        else:
            print(f"\n{args.metrics}: rolling success never reached {args.target:.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
