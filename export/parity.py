"""Inputs and rudder evaluation shared by the export's parity check and the benchmarks.

:func:`sample_inputs` draws physical-unit observations in the ONNX contract's dtypes
(docs/interfaces.md, model files), extremes included; :func:`torch_rudder` and
:func:`ort_rudder` compute the deterministic rudder of the torch model and of an
onnxruntime session on them, in chunks.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from runtime import constants as C
from runtime.observations import CIRCLE_OBS_NAMES, GOAL_OBS_NAMES, MOTION_NAMES

MODULES = ("goal", "circle", "avoid")
OBSERVATION_NAMES = {"goal": GOAL_OBS_NAMES, "circle": CIRCLE_OBS_NAMES, "avoid": MOTION_NAMES}


def input_names(module: str) -> list[str]:
    return ["radar_image", "motion"] if module == "avoid" else ["obs"]



def sample_inputs(module: str, n: int, *, image_size_px: int = 64, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` random physical-unit observations (the contract's dtypes), about 15 % of them extreme.

    Navigation rows cover the training ranges (θe over [-π, π), distances to 150 m, yaw
    rates to ±2 rad/s, θ_total to ±2π) and extremes (±10⁶, 0); images mix empty ones,
    sparse contours, decayed histories, uniform noise and saturated (all 255) frames.
    """
    rng = np.random.default_rng(seed)
    extremes = np.array([0.0, -1e6, 1e6, -1e3, 1e3, -50.0, 50.0, -math.pi, math.pi], np.float64)

    def with_extremes(x: np.ndarray) -> np.ndarray:
        mask = rng.random(x.shape) < 0.15
        x[mask] = rng.choice(extremes, size=int(mask.sum()))
        return x.astype(np.float32)

    if module == "goal":
        x = np.stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(0, 150, n), rng.uniform(-2, 2, n)], -1)
        return {"obs": with_extremes(x)}
    if module == "circle":
        x = np.stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(-5, 60, n), rng.uniform(-2, 2, n),
                      rng.uniform(-2 * math.pi, 2 * math.pi, n)], -1)
        return {"obs": with_extremes(x)}
    if module != "avoid":
        raise ValueError(f"unknown module {module!r}")
    m = np.stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-math.pi, math.pi, n),
                  rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-2, 2, n)], -1)
    s = image_size_px
    images = np.zeros((n, 1, s, s), np.uint8)
    kind = rng.integers(0, 5, n)
    for i in range(n):
        if kind[i] == 1:    # sparse binary contours
            images[i, 0][rng.random((s, s)) < 0.02] = 255
        elif kind[i] == 2:  # decayed history
            levels = np.round(255 * C.RADAR_DECAY ** np.arange(8)).astype(np.uint8)
            mask = rng.random((s, s)) < 0.05
            images[i, 0][mask] = rng.choice(levels, size=int(mask.sum()))
        elif kind[i] == 3:  # noise
            images[i, 0] = rng.integers(0, 256, (s, s), dtype=np.uint8)
        elif kind[i] == 4:  # saturated
            images[i, 0] = 255
    return {"radar_image": images, "motion": with_extremes(m)}


def torch_rudder(model: nn.Module, module: str, inputs: dict[str, np.ndarray], chunk: int = 128) -> np.ndarray:
    """Deterministic rudder [N] of a torch model (``deterministic_rudder``) on contract-dtype numpy inputs."""
    names = input_names(module)
    n = len(inputs[names[0]])
    out = []
    with torch.inference_mode():
        for start in range(0, n, chunk):
            args = [torch.from_numpy(np.ascontiguousarray(inputs[k][start:start + chunk])) for k in names]
            out.append(model.deterministic_rudder(*args)[:, 0].numpy())
    return np.concatenate(out).astype(np.float32)


def ort_rudder(session: ort.InferenceSession, inputs: dict[str, np.ndarray], chunk: int = 128) -> np.ndarray:
    names = [i.name for i in session.get_inputs()]
    n = len(inputs[names[0]])
    return np.concatenate([session.run(["rudder"], {k: inputs[k][s:s + chunk] for k in names})[0][:, 0]
                           for s in range(0, n, chunk)])


def ort_session(path_or_bytes, threads: int = 1) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    src = str(path_or_bytes) if isinstance(path_or_bytes, Path) else path_or_bytes
    return ort.InferenceSession(src, sess_options=opts, providers=["CPUExecutionProvider"])

