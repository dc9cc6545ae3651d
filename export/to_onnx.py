"""Export the trained policies to ONNX files with a checked contract, and write the manifest.

::

    python export/to_onnx.py [--checkpoints models/checkpoints] [--out models]
                             [--modules goal,circle,avoid] [--eval-json out/eval/results.json]
                             [--opset 17] [--parity-samples 1000]

For each module ``m`` it reads ``<checkpoints>/m/checkpoint.pt`` (a :func:`training.ppo.save_checkpoint`
file), exports the actor's deterministic rudder to ``<out>/m.onnx`` and finally writes
``<out>/manifest.json``. The contract (docs/interfaces.md, model files):

- inputs in physical units, the observation normalisation baked in: ``obs`` float32
  [batch, 3] (goal) / [batch, 4] (circle); ``radar_image`` uint8 [batch, 1, H, W] (divided
  by 255 inside the graph, as the torch model does) and ``motion`` float32 [batch, 6]
  (avoid); output ``rudder`` float32 [batch, 1] in radians (``deterministic_rudder``:
  the Beta mean mapped to [-π/2, π/2], see training/networks.py); one dynamic batch axis named ``batch``;
- the TorchScript exporter, pinned (``dynamo=False``: torch ≥ 2.9 defaults to the dynamo
  exporter), opset 17 by default, ``onnx.checker`` (full check) passes;
- ``metadata_props`` (strings; lists as JSON): ``usv.format_version`` "1", ``usv.module``,
  ``usv.observation_names``, ``usv.control_period_s``, ``usv.rudder_limit_rad``,
  ``usv.training_steps``, ``usv.seed``, ``usv.exporter`` ("torchscript"), ``usv.opset``
  and, for avoid only, ``usv.radar_beams``, ``usv.radar_range_m``,
  ``usv.radar_image_size_px``, ``usv.radar_decay``, ``usv.safety_radius_m``,
  ``usv.radar_join_max_m``.

Every exported file is checked before it replaces the old one: onnxruntime and torch
must agree within :data:`PARITY_TOL_RAD` on ``--parity-samples`` random physical-unit
observations (extreme values included). A missing checkpoint, or one of the wrong task,
exits with status 2 before anything is written. ``--modules`` exports a subset; the
manifest keeps the entries of the other modules whose files are unchanged.

The runtime side (:mod:`runtime.policy`) re-checks all of this without torch. The pieces:
:mod:`export.parity` (sample inputs, torch and onnxruntime rudders), :mod:`export.metadata`
(the ``usv.*`` properties, the training command, the manifest record) and
:mod:`export.manifest` (``manifest.json``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if __package__ in (None, ""):  # run as ``python export/to_onnx.py`` from anywhere
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import onnxruntime as ort  # noqa: E402

from runtime.observations import MOTION_NAMES  # noqa: E402
from runtime.policy import MODULES as POLICY_MODULES  # noqa: E402
from training import extra  # noqa: E402

try:   # the training extra: without it --help works and main() names the extra to install
    import onnx  # noqa: F401
    import torch
    from torch import nn

    from export.manifest import MANIFEST_NAME, write_manifest  # noqa: F401  (re-exported)
    from export.metadata import (DEFAULT_OPSET, EXPORTER, FORMAT_VERSION, config_not_in_command,  # noqa: F401
                                 git_commit, manifest_record, policy_metadata, training_command)
    from export.parity import (MODULES, OBSERVATION_NAMES, input_names, ort_rudder, ort_session,  # noqa: F401
                               sample_inputs, torch_rudder)
    from training import networks as N
    from training.ppo import PPOConfig, RunningMeanStd, load_policy, save_checkpoint

    class DeterministicActor(nn.Module):
        """Only the actor's deterministic rudder: what the ONNX graph computes (no critic, no sampling)."""

        def __init__(self, model: nn.Module):
            super().__init__()
            self.model = model

        def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
            return self.model.deterministic_rudder(*inputs)
except ModuleNotFoundError as _e:
    extra.tolerate(_e)

PARITY_TOL_RAD = 1e-5
OPSET_DEFAULT = 17
"""``--opset``'s default: :data:`export.metadata.DEFAULT_OPSET` (the tests check they agree),
here so that ``--help`` needs no onnx."""


class ExportError(Exception):
    """A checkpoint that cannot be exported (missing, wrong task) or an export that fails its check."""


def dummy_inputs(module: str, image_size_px: int | None = None) -> tuple[torch.Tensor, ...]:
    if module == "avoid":
        return (torch.zeros(1, 1, image_size_px, image_size_px, dtype=torch.uint8),
                torch.zeros(1, len(MOTION_NAMES), dtype=torch.float32))
    return (torch.zeros(1, len(OBSERVATION_NAMES[module]), dtype=torch.float32),)


def parity(model: nn.Module, module: str, session: ort.InferenceSession, inputs: dict[str, np.ndarray],
           tol_rad: float = PARITY_TOL_RAD) -> dict:
    """Compare onnxruntime with torch on ``inputs``: ``ok`` when all are finite and within ``tol_rad``."""
    ref = torch_rudder(model, module, inputs)
    got = ort_rudder(session, inputs)
    finite = bool(np.isfinite(ref).all() and np.isfinite(got).all())
    err = np.abs(got.astype(np.float64) - ref.astype(np.float64))
    return {"ok": finite and bool(np.all(err <= tol_rad)), "finite": finite, "samples": int(len(err)),
            "max_abs_err_rad": float(np.nanmax(err)) if finite else float("nan"),
            "n_over_tol": int((err > tol_rad).sum()), "tol_rad": tol_rad,
            "rudder_std_rad": float(np.std(ref))}


def load_for_export(checkpoint_path: Path, module: str | None):
    """(model, config, checkpoint) of a checkpoint that can be exported as ``module`` (any when None)."""
    if not checkpoint_path.is_file():
        raise ExportError(f"checkpoint {checkpoint_path} does not exist")
    model, cfg, ckpt = load_policy(checkpoint_path)
    if cfg.task not in MODULES:
        raise ExportError(f"checkpoint {checkpoint_path}: unknown task {cfg.task!r}")
    if module is not None and cfg.task != module:
        raise ExportError(f"checkpoint {checkpoint_path} is a {cfg.task!r} policy, expected {module!r}")
    return model, cfg, ckpt


def write_graph(model: nn.Module, cfg: PPOConfig, path: Path, opset: int, training_steps: int) -> dict:
    """Export the deterministic actor to ``path`` with the ``usv.*`` metadata, checked by
    ``onnx.checker``; returns the metadata. The TorchScript exporter is pinned (``dynamo=False``)."""
    module, names = cfg.task, input_names(cfg.task)
    image_size = cfg.image_size_px if module == "avoid" else None
    with warnings.catch_warnings():  # the TorchScript exporter is deprecated in torch ≥ 2.9; pinned on purpose
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        torch.onnx.export(DeterministicActor(model).eval(), dummy_inputs(module, image_size), str(path),
                          dynamo=False, opset_version=opset, input_names=names, output_names=["rudder"],
                          dynamic_axes={k: {0: "batch"} for k in names + ["rudder"]}, do_constant_folding=True,
                          export_params=True)
    proto = onnx.load(str(path))
    graph_opset = {o.domain: o.version for o in proto.opset_import}.get("", None)
    if graph_opset != opset:
        raise ExportError(f"{path}: the exporter wrote opset {graph_opset}, asked for {opset}")
    meta = policy_metadata(cfg, training_steps, opset)
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    proto.doc_string = (f"usv-autonomy {module} policy: physical-unit inputs {names} -> deterministic rudder "
                        f"(rad, + = port) [batch, 1]; trained {training_steps} steps, seed {cfg.seed}")
    onnx.checker.check_model(proto, full_check=True)
    onnx.save(proto, str(path))
    return meta


def check_parity(model: nn.Module, cfg: PPOConfig, path: Path, name: Path, samples: int, seed: int) -> dict:
    """onnxruntime against torch on ``samples`` random observations; ExportError on a mismatch."""
    inputs = sample_inputs(cfg.task, samples, image_size_px=cfg.image_size_px if cfg.task == "avoid" else 64,
                           seed=seed)
    check = parity(model, cfg.task, ort_session(path), inputs)
    if not check["finite"]:
        raise ExportError(f"{name}: non-finite rudder on the parity samples")
    if not check["ok"]:
        raise ExportError(f"{name}: onnxruntime and torch differ by {check['max_abs_err_rad']:.3g} rad "
                          f"(> {PARITY_TOL_RAD:g}) on {check['n_over_tol']} of {samples} samples")
    return check


def export_policy(checkpoint_path, onnx_path, *, opset: int = OPSET_DEFAULT, module: str | None = None,
                  parity_samples: int = 1000, seed: int = 0) -> dict:
    """Export one checkpoint's actor to ``onnx_path``; returns its manifest record.

    The record holds ``module``, ``file``, ``path``, ``sha256``, ``bytes``, ``opset``,
    ``exporter``, ``training_command``, ``seed``, ``training_steps``, ``image_size_px``,
    ``checkpoint`` (path, sha256), ``config``, ``config_not_in_command``, the parity check
    (``parity_max_abs_err_rad``, ``parity_samples``), tool versions, the git commit and
    ``metadata`` (the ``usv.*`` properties written into the file). ``module``, when given,
    must be the checkpoint's task. The file is written only once it passes
    ``onnx.checker`` and the parity check (``parity_samples`` random observations, 0 to skip).
    """
    checkpoint_path, onnx_path = Path(checkpoint_path), Path(onnx_path)
    model, cfg, ckpt = load_for_export(checkpoint_path, module)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = onnx_path.with_name(onnx_path.name + ".tmp")
    try:
        meta = write_graph(model, cfg, tmp, opset, int(ckpt.get("global_step", 0)))
        check = check_parity(model, cfg, tmp, onnx_path, parity_samples, seed) if parity_samples > 0 else None
        os.replace(tmp, onnx_path)
    finally:
        tmp.unlink(missing_ok=True)
    return manifest_record(onnx_path, checkpoint_path, cfg, ckpt, meta, opset, parity_samples, check)


# ====================================================================== test helper
def fresh_checkpoint(path, task: str, *, seed: int = 0, image_size_px: int = 64, global_step: int = 0,
                     spread: bool = True) -> Path:
    """Save a freshly initialised network as a checkpoint (tests, benchmarks).

    ``spread``: random normalisation statistics and a larger actor output layer, so the
    rudder covers much of [-π/2, π/2] instead of sitting near 0 as a fresh PPO actor does
    (a parity check on constant outputs would prove little).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    cfg = PPOConfig.for_task(task, seed=seed, image_size_px=image_size_px)
    dim = len(OBSERVATION_NAMES[task])
    model = N.AvoidActorCritic(image_size_px, dim) if task == "avoid" else N.NavActorCritic(dim)
    rms = RunningMeanStd((dim,))
    if spread:
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            model.norm.mean.copy_(torch.randn(dim, generator=g) * 2.0)
            model.norm.std.copy_(0.5 + 3.0 * torch.rand(dim, generator=g))
            out = model.actor.out if task == "avoid" else model.actor[-1]
            nn.init.normal_(out.weight, std=1.5 / math.sqrt(out.weight.shape[1]) * 3.0)
            nn.init.normal_(out.bias, std=0.5)
        rms.mean = model.norm.mean.double().numpy().copy()
        rms.var = (model.norm.std.double().numpy() - 1e-8) ** 2
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate, eps=1e-5)
    save_checkpoint(path, cfg, model, optimizer, rms, RunningMeanStd(), global_step, 0)
    return path


# ============================================================================== CLI
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="usv-export", description="Export the goal, circle and avoidance policies "
                                 "to ONNX with checked metadata, and write manifest.json.", epilog=extra.HELP)
    ap.add_argument("--checkpoints", type=Path, default=Path("models/checkpoints"),
                    help="folder with <module>/checkpoint.pt (default models/checkpoints)")
    ap.add_argument("--out", type=Path, default=Path("models"), help="output folder (default models)")
    ap.add_argument("--modules", default=",".join(POLICY_MODULES),
                    help="comma-separated subset (default goal,circle,avoid)")
    ap.add_argument("--eval-json", type=Path, help="usv-eval --json results whose figures go into the manifest")
    ap.add_argument("--opset", type=int, default=OPSET_DEFAULT, help=f"ONNX opset (default {OPSET_DEFAULT})")
    ap.add_argument("--parity-samples", type=int, default=1000,
                    help="random observations on which onnxruntime must match torch (default 1000; 0 skips)")
    args = ap.parse_args(argv)
    extra.require("usv-export")

    modules = [m.strip() for m in args.modules.split(",") if m.strip()]
    unknown = [m for m in modules if m not in MODULES]
    if unknown or not modules:
        print(f"to_onnx: error: unknown module(s) {unknown or args.modules!r}; choose from {','.join(MODULES)}",
              file=sys.stderr)
        return 2
    checkpoints = {m: args.checkpoints / m / "checkpoint.pt" for m in modules}
    missing = [str(p) for p in checkpoints.values() if not p.is_file()]
    if missing:
        print(f"to_onnx: error: checkpoint(s) not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    if args.eval_json is not None and not args.eval_json.is_file():
        print(f"to_onnx: error: --eval-json {args.eval_json} not found", file=sys.stderr)
        return 2
    for m, p in checkpoints.items():  # wrong-task checkpoints are refused before anything is written
        task = torch.load(p, map_location="cpu", weights_only=False).get("config", {}).get("task")
        if task != m:
            print(f"to_onnx: error: {p} is a {task!r} checkpoint, expected {m!r}", file=sys.stderr)
            return 2

    records = []
    for m in modules:
        try:
            rec = export_policy(checkpoints[m], args.out / f"{m}.onnx", opset=args.opset, module=m,
                                parity_samples=args.parity_samples)
        except ExportError as e:
            print(f"to_onnx: error: {e}", file=sys.stderr)
            return 1
        records.append(rec)
        err = rec["parity_max_abs_err_rad"]
        print(f"{m:6s} -> {rec['path']}  {rec['bytes']:>9,d} B  sha256 {rec['sha256'][:16]}…  "
              f"{rec['training_steps']:,d} steps, seed {rec['seed']}"
              + (f", image {rec['image_size_px']} px" if rec["image_size_px"] else "")
              + (f", max |ort − torch| {err:.2e} rad on {rec['parity_samples']}" if err is not None else ""))
        if rec["training_steps"] < rec["config_total_steps"]:
            print(f"to_onnx: warning: {checkpoints[m]} has {rec['training_steps']:,d} of the configured "
                  f"{rec['config_total_steps']:,d} steps (an unfinished run)", file=sys.stderr)
    path = write_manifest(args.out, records, eval_json=args.eval_json)
    print(f"manifest -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
