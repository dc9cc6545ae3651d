"""Simulated-world throughput: vessel steps, radar casts and radar-image encodes per second.

    python bench/bench_world.py [--vessels 256] [--repeats 7]

Each figure is the median of ``--repeats`` timed runs, printed beside a plain
per-vessel Python loop measured in the same run (the ratio is what to compare across
machines). numpy's element-wise kernels are single-threaded, so this is one core.
Targets (issue 2): ≥ 200,000 vessel steps/s without radar, ≥ 20,000 with a 360-beam
radar against 5 objects, ≥ 5,000 encoded 256×256 images/s.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._radar_cases import make_radar_case, make_scan_sequence  # noqa: E402
from runtime.radar_image import CONTOUR_VALUE, RadarImageEncoder, scan_to_points  # noqa: E402
from sitl import vessel as V  # noqa: E402
from sitl.radar import cast_radar, cast_radar_loop  # noqa: E402


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_vessel(n: int, repeats: int, steps: int = 50):
    rng = np.random.default_rng(0)
    params = V.VesselRandomisation().sample(rng, n)
    state = V.make_state(x=rng.uniform(-10, 10, n), y=rng.uniform(-10, 10, n), psi=rng.uniform(-3, 3, n), u=2.0, n=n)
    rudder = rng.uniform(-1.5, 1.5, n)

    def vec():
        s = state
        for _ in range(steps):
            s = V.step(s, params, rudder)

    def loop():
        V.step_loop(state, params, rudder)

    t_vec = median_time(vec, repeats) / steps
    t_loop = median_time(loop, max(3, repeats // 2))
    return n / t_vec, n / t_loop


def bench_radar(n: int, repeats: int):
    position, heading, centers, radii, *rest = make_radar_case(n_vessels=n, n_objects=5)
    rng = np.random.default_rng(1)
    params = V.VesselParams()
    state = V.make_state(x=position[:, 0], y=position[:, 1], psi=heading, u=2.0)
    rudder = rng.uniform(-1, 1, n)

    def vec():
        s = V.step(state, params, rudder)
        cast_radar(s[:, :2], s[:, V.PSI], centers, radii)

    small = 8  # the loop is slow: time a few vessels and scale

    def loop():
        s = V.step_loop(state[:small], params, rudder[:small])
        cast_radar_loop(s[:, :2], s[:, V.PSI], centers[:small], radii[:small] if np.ndim(radii) == 2 else radii)

    return n / median_time(vec, repeats), small / median_time(loop, 3)


def bench_encoder(size_px: int, repeats: int, frames: int = 200):
    ranges, angles, heading = make_scan_sequence(frames)
    enc = RadarImageEncoder(size_px)

    def vec():
        enc.reset()
        for k in range(frames):
            enc.encode(ranges[k], angles, heading[k])

    def loop():  # the obvious version: one cv2.line per neighbouring pair, float history by numpy
        hist = np.zeros((size_px, size_px), np.float32)
        scale, c = size_px / 20.0, (size_px - 1) / 2
        for k in range(frames):
            hist *= 0.8
            xy = scan_to_points(ranges[k], angles, heading[k])
            for i in range(len(angles)):
                j = (i + 1) % len(angles)
                if ranges[k][i] < 10.0:
                    p = (int(round(c + xy[i, 0] * scale)), int(round(c - xy[i, 1] * scale)))
                    q = (int(round(c + xy[j, 0] * scale)), int(round(c - xy[j, 1] * scale))) if ranges[k][j] < 10.0 else p
                    cv2.line(hist, p, q, CONTOUR_VALUE, 1)
            out = np.clip(np.rint(hist), 0, 255).astype(np.uint8)
            cv2.circle(out, (int(c), int(c)), int(scale), 128, -1)

    return frames / median_time(vec, repeats), frames / median_time(loop, max(3, repeats // 2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vessels", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    rows = []
    vec, loop = bench_vessel(args.vessels, args.repeats)
    rows.append((f"vessel steps/s, batch {args.vessels}, no radar", vec, loop, 200_000))
    vec, loop = bench_radar(args.vessels, args.repeats)
    rows.append((f"vessel+radar steps/s, batch {args.vessels}, 360 beams, 5 objects", vec, loop, 20_000))
    for size in (256, 64):
        vec, loop = bench_encoder(size, args.repeats)
        rows.append((f"radar images encoded/s, {size}x{size}", vec, loop, 5_000 if size == 256 else None))
    print(f"{'figure':58s} {'median':>12s} {'python loop':>12s} {'ratio':>7s} {'target':>9s}")
    for name, vec, loop, target in rows:
        ok = "" if target is None else (f"{target:>8,d}" + (" ok" if vec >= target else " MISSED"))
        print(f"{name:58s} {vec:12,.0f} {loop:12,.0f} {vec / loop:6.1f}x {ok}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
