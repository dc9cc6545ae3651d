"""Batch-1 policy inference latency: onnxruntime vs torch eager, one core, in one run.

    python bench/bench_inference.py [--calls 2000] [--calls-256 500] [--models models] [--json PATH]

For goal, circle and the avoidance policy at 64×64 and 256×256 it times single
observations (batch 1) through

- onnxruntime: ``InferenceSession.run`` with one intra-op and one inter-op thread, CPU
  provider (what :mod:`runtime.policy` opens), and the runtime wrapper
  :meth:`runtime.policy.OnnxPolicy.rudder` (input checks included);
- torch eager: ``model.deterministic_rudder`` under ``torch.inference_mode()`` with
  ``torch.set_num_threads(1)``, ``torch.from_numpy`` conversion included;

and prints median and p99 per call and the ratio torch/onnxruntime of the medians.
The shipped ``models/<m>.onnx`` is used with ``models/checkpoints/<m>/checkpoint.pt``
where both exist (and the image size matches); otherwise a freshly initialised network
of the same architecture is exported to a temporary folder (the "source" column says
which). Avoidance inputs are a real encoded radar image (a crossing vessel and a buoy).

Targets: avoidance at 256×256 ≤ 5 ms median on one core with onnxruntime;
onnxruntime at least 2× faster than torch eager at batch 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from bench._radar_cases import make_scan_sequence  # noqa: E402
from export import to_onnx as X  # noqa: E402
from runtime.policy import OnnxPolicy  # noqa: E402
from runtime.radar_image import RadarImageEncoder  # noqa: E402
from training.ppo import load_policy  # noqa: E402

TARGET_AVOID_256_MS = 5.0
TARGET_SPEEDUP = 2.0


def time_calls(fn, n: int, warmup: int = 50) -> np.ndarray:
    """Per-call wall times (s) of ``n`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    clock = time.perf_counter
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def stats_ms(t: np.ndarray) -> dict:
    return {"median_ms": float(np.median(t) * 1e3), "p99_ms": float(np.percentile(t, 99) * 1e3)}


def radar_input(size_px: int) -> np.ndarray:
    ranges, angles, heading = make_scan_sequence(12)
    enc = RadarImageEncoder(size_px=size_px)
    for r, h in zip(ranges, heading):
        img = enc.encode(r, angles, h)
    return img[None, None]


def case_inputs(module: str, size_px: int | None) -> dict[str, np.ndarray]:
    if module == "goal":
        return {"obs": np.array([[0.4, 25.0, 0.05]], np.float32)}
    if module == "circle":
        return {"obs": np.array([[0.2, 0.3, 0.4, 1.5]], np.float32)}
    return {"radar_image": radar_input(size_px),
            "motion": np.array([[0.5, 3.0, 1.4, 0.1, 1.9, 0.02]], np.float32)}


def resolve(module: str, size_px: int | None, models_dir: Path, tmp: Path) -> tuple[Path, Path, str]:
    """(onnx path, checkpoint path, source) for one case: shipped if possible, else fresh."""
    onnx_path, ckpt = models_dir / f"{module}.onnx", models_dir / "checkpoints" / module / "checkpoint.pt"
    if onnx_path.is_file() and ckpt.is_file():
        _, cfg, _ = load_policy(ckpt)
        if module != "avoid" or cfg.image_size_px == size_px:
            return onnx_path, ckpt, "shipped"
    tag = f"{module}{size_px or ''}"
    ckpt = X.fresh_checkpoint(tmp / tag / "checkpoint.pt", module, image_size_px=size_px or 64)
    onnx_path = tmp / f"{tag}.onnx"
    X.export_policy(ckpt, onnx_path, parity_samples=100)
    return onnx_path, ckpt, "fresh"


def bench_case(module: str, size_px: int | None, n: int, models_dir: Path, tmp: Path) -> dict:
    onnx_path, ckpt, source = resolve(module, size_px, models_dir, tmp)
    feeds = case_inputs(module, size_px)
    policy = OnnxPolicy(onnx_path, module, image_size_px=size_px, intra_op_threads=1)
    sess = policy.session
    model, _, _ = load_policy(ckpt)
    names = X.input_names(module)

    def run_ort():
        return sess.run(["rudder"], feeds)

    args = [feeds[k] for k in names]
    wrapper_args = ([feeds["obs"][0]] if module != "avoid" else [feeds["radar_image"][0, 0], feeds["motion"][0]])

    def run_policy():
        return policy.rudder(*wrapper_args)

    def run_torch():
        with torch.inference_mode():
            return model.deterministic_rudder(*[torch.from_numpy(a) for a in args])

    r_ort, r_torch = float(run_ort()[0][0, 0]), float(run_torch()[0, 0])
    assert abs(r_ort - r_torch) <= 1e-5, (module, r_ort, r_torch)
    t_ort = time_calls(run_ort, n)
    t_torch = time_calls(run_torch, n)
    t_pol = time_calls(run_policy, n)
    res = {"module": module, "image_size_px": size_px, "source": source, "calls": n,
           "onnxruntime": stats_ms(t_ort), "torch_eager": stats_ms(t_torch), "onnx_policy_rudder": stats_ms(t_pol)}
    res["speedup_median"] = res["torch_eager"]["median_ms"] / res["onnxruntime"]["median_ms"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Batch-1 policy inference latency: onnxruntime vs torch eager.")
    ap.add_argument("--calls", type=int, default=2000, help="timed calls per case (default 2000)")
    ap.add_argument("--calls-256", type=int, default=500, help="timed calls for avoid at 256×256 (default 500)")
    ap.add_argument("--models", type=Path, default=ROOT / "models", help="shipped models folder")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    cases = [("goal", None, args.calls), ("circle", None, args.calls), ("avoid", 64, args.calls),
             ("avoid", 256, args.calls_256)]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_inference_") as tmp:
        for module, size, n in cases:
            rows.append(bench_case(module, size, n, args.models, Path(tmp)))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"batch-1 inference, 1 thread (torch {torch.__version__}, onnxruntime "
          f"{__import__('onnxruntime').__version__}); load average {load:.2f} on {os.cpu_count()} cores")
    head = (f"{'module':<11}{'source':<9}{'calls':>6}  {'ort med':>8} {'ort p99':>8}  {'torch med':>9} "
            f"{'torch p99':>9}  {'torch/ort':>9}  {'policy.rudder med':>17}")
    print(head)
    print("-" * len(head))
    for r in rows:
        name = r["module"] + (f"@{r['image_size_px']}" if r["image_size_px"] else "")
        o, t, p = r["onnxruntime"], r["torch_eager"], r["onnx_policy_rudder"]
        print(f"{name:<11}{r['source']:<9}{r['calls']:>6}  {o['median_ms']:>6.3f}ms {o['p99_ms']:>6.3f}ms  "
              f"{t['median_ms']:>7.3f}ms {t['p99_ms']:>7.3f}ms  {r['speedup_median']:>8.1f}×  "
              f"{p['median_ms']:>15.3f}ms")
    avoid256 = next(r for r in rows if r["image_size_px"] == 256)
    ok_latency = avoid256["onnxruntime"]["median_ms"] <= TARGET_AVOID_256_MS
    ok_speed = all(r["speedup_median"] >= TARGET_SPEEDUP for r in rows)
    print(f"target avoid@256 ort median ≤ {TARGET_AVOID_256_MS:g} ms: "
          f"{avoid256['onnxruntime']['median_ms']:.3f} ms → {'met' if ok_latency else 'NOT met'}")
    print(f"target ort ≥ {TARGET_SPEEDUP:g}× faster than torch eager (batch 1): "
          + ", ".join(f"{r['module']}{'@' + str(r['image_size_px']) if r['image_size_px'] else ''} "
                      f"{r['speedup_median']:.1f}×" for r in rows)
          + f" → {'met' if ok_speed else 'NOT met for all'}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows, "load_average": load,
                                         "targets": {"avoid_256_median_ms": TARGET_AVOID_256_MS,
                                                     "speedup": TARGET_SPEEDUP,
                                                     "avoid_256_met": ok_latency, "speedup_met": ok_speed}},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
