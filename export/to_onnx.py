"""Export the trained policies to ONNX files with a checked contract, and write the manifest.

::

    python export/to_onnx.py [--checkpoints models/checkpoints] [--out models]
                             [--modules goal,circle,avoid] [--eval-json out/eval/results.json]
                             [--opset 17] [--parity-samples 1000]

For each module ``m`` it reads ``<checkpoints>/m/checkpoint.pt`` (a :func:`training.ppo.save_checkpoint`
file), exports the actor's deterministic rudder to ``<out>/m.onnx`` and finally writes
``<out>/manifest.json``. The contract (DESIGN.md, "Policy files (ONNX)"):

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

The runtime side (:mod:`runtime.policy`) re-checks all of this without torch.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if __package__ in (None, ""):  # run as ``python export/to_onnx.py`` from anywhere
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import onnx  # noqa: E402
import onnxruntime as ort  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from runtime import constants as C  # noqa: E402
from runtime.conventions import RUDDER_LIMIT_RAD  # noqa: E402
from runtime.observations import CIRCLE_OBS_NAMES, GOAL_OBS_NAMES, MOTION_NAMES  # noqa: E402
from runtime.radar_image import CONTOUR_JOIN_MAX_M  # noqa: E402
from runtime.policy import file_sha256  # noqa: E402
from sitl.vessel import CONTROL_PERIOD_S  # noqa: E402
from training import networks as N  # noqa: E402
from training.ppo import PPOConfig, RunningMeanStd, load_policy, save_checkpoint  # noqa: E402

MODULES = ("goal", "circle", "avoid")
FORMAT_VERSION = "1"
EXPORTER = "torchscript"
DEFAULT_OPSET = 17
PARITY_TOL_RAD = 1e-5
OBSERVATION_NAMES = {"goal": GOAL_OBS_NAMES, "circle": CIRCLE_OBS_NAMES, "avoid": MOTION_NAMES}
MANIFEST_NAME = "manifest.json"


class ExportError(Exception):
    """A checkpoint that cannot be exported (missing, wrong task) or an export that fails its check."""


# ============================================================================ graph
class DeterministicActor(nn.Module):
    """Only the actor's deterministic rudder: what the ONNX graph computes (no critic, no sampling)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.model.deterministic_rudder(*inputs)


def input_names(module: str) -> list[str]:
    return ["radar_image", "motion"] if module == "avoid" else ["obs"]


def dummy_inputs(module: str, image_size_px: int | None = None) -> tuple[torch.Tensor, ...]:
    if module == "avoid":
        return (torch.zeros(1, 1, image_size_px, image_size_px, dtype=torch.uint8),
                torch.zeros(1, len(MOTION_NAMES), dtype=torch.float32))
    return (torch.zeros(1, len(OBSERVATION_NAMES[module]), dtype=torch.float32),)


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


# ======================================================================== metadata
_OPTIONAL_FLAGS = (("orbit_radius_range_m", "--orbit-radius-range"),
                   ("orbit_radius_nominal_fraction", "--orbit-radius-nominal-fraction"),
                   ("orbit_rudder_limit_fraction", "--orbit-rudder-limit"),
                   ("actuation_delay_range_s", "--actuation-delay-range"),
                   ("encounter_weights", "--encounter-weights"),
                   ("slow_hull_fraction", "--slow-hull-fraction"))
"""Config fields written as ``usv-train`` flags only when set (lists joined by commas), in order."""


def training_command(cfg: PPOConfig) -> str:
    """The ``usv-train`` command line that reproduces ``cfg`` (training.train_cli's flags)."""
    default = PPOConfig.for_task(cfg.task)
    parts = ["usv-train", cfg.task, "--seed", str(cfg.seed), "--steps", str(cfg.total_steps)]
    if cfg.task == "avoid":
        parts += ["--image-size", str(cfg.image_size_px)]
    if cfg.n_envs != default.n_envs:
        parts += ["--n-envs", str(cfg.n_envs)]
    for field_name, flag in _OPTIONAL_FLAGS:
        value = getattr(cfg, field_name, None)
        if field_name == "orbit_rudder_limit_fraction":      # None is a value here ("none"); set by default
            if cfg.task == "circle" and value != default.orbit_rudder_limit_fraction:
                parts += [flag, "none" if value is None else f"{float(value):g}"]
        elif isinstance(value, (tuple, list)):
            parts += [flag, ",".join(f"{float(v):g}" for v in value)]
        elif value:
            parts += [flag, f"{float(value):g}"]
    if cfg.learning_rate != default.learning_rate:
        parts += ["--learning-rate", f"{float(cfg.learning_rate):g}"]
    if not cfg.randomise_vessel:
        parts.append("--no-randomise")
    if cfg.device != "cpu":
        parts += ["--device", cfg.device]
    if cfg.torch_threads != 2:
        parts += ["--threads", str(cfg.torch_threads)]
    return " ".join(parts)


_CLI_FIELDS = {"task", "seed", "total_steps", "image_size_px", "n_envs", "randomise_vessel", "device",
               "torch_threads", "checkpoint_every", "orbit_radius_range_m", "orbit_radius_nominal_fraction",
               "actuation_delay_range_s", "snapshot_every_steps", "learning_rate",
               "encounter_weights", "orbit_rudder_limit_fraction", "slow_hull_fraction"}


def config_not_in_command(cfg: PPOConfig) -> dict:
    """Hyperparameters that differ from the task's defaults but that no ``usv-train`` flag sets."""
    default = dataclasses.asdict(PPOConfig.for_task(cfg.task))
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _CLI_FIELDS and default.get(k) != v}


def policy_metadata(cfg: PPOConfig, training_steps: int, opset: int = DEFAULT_OPSET) -> dict[str, str]:
    """The ``usv.*`` metadata properties of a policy file."""
    module = cfg.task
    meta = {
        "usv.format_version": FORMAT_VERSION,
        "usv.module": module,
        "usv.observation_names": json.dumps(list(OBSERVATION_NAMES[module])),
        "usv.control_period_s": repr(float(CONTROL_PERIOD_S)),
        "usv.rudder_limit_rad": repr(float(RUDDER_LIMIT_RAD)),
        "usv.training_steps": str(int(training_steps)),
        "usv.seed": str(int(cfg.seed)),
        "usv.exporter": EXPORTER,
        "usv.opset": str(int(opset)),
    }
    if module == "avoid":  # the encoder the training environment used (training.avoid_env: runtime defaults)
        meta.update({
            "usv.radar_beams": str(int(C.RADAR_BEAMS)),
            "usv.radar_range_m": repr(float(C.RADAR_RANGE_M)),
            "usv.radar_image_size_px": str(int(cfg.image_size_px)),
            "usv.radar_decay": repr(float(C.RADAR_DECAY)),
            "usv.safety_radius_m": repr(float(C.SAFETY_RADIUS_M)),
            "usv.radar_join_max_m": repr(float(CONTOUR_JOIN_MAX_M)),
        })
    return meta


def git_commit(root: Path = ROOT) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"




def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


# =========================================================================== export
def export_policy(checkpoint_path, onnx_path, *, opset: int = DEFAULT_OPSET, module: str | None = None,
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
    if not checkpoint_path.is_file():
        raise ExportError(f"checkpoint {checkpoint_path} does not exist")
    model, cfg, ckpt = load_policy(checkpoint_path)
    if cfg.task not in MODULES:
        raise ExportError(f"checkpoint {checkpoint_path}: unknown task {cfg.task!r}")
    if module is not None and cfg.task != module:
        raise ExportError(f"checkpoint {checkpoint_path} is a {cfg.task!r} policy, expected {module!r}")
    module = cfg.task
    image_size = cfg.image_size_px if module == "avoid" else None
    training_steps = int(ckpt.get("global_step", 0))
    names = input_names(module)
    dynamic_axes = {k: {0: "batch"} for k in names + ["rudder"]}

    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = onnx_path.with_name(onnx_path.name + ".tmp")
    try:
        with warnings.catch_warnings():  # the TorchScript exporter is deprecated in torch ≥ 2.9; pinned on purpose
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            torch.onnx.export(DeterministicActor(model).eval(), dummy_inputs(module, image_size), str(tmp),
                              dynamo=False, opset_version=opset, input_names=names, output_names=["rudder"],
                              dynamic_axes=dynamic_axes, do_constant_folding=True, export_params=True)
        proto = onnx.load(str(tmp))
        graph_opset = {o.domain: o.version for o in proto.opset_import}.get("", None)
        if graph_opset != opset:
            raise ExportError(f"{onnx_path}: the exporter wrote opset {graph_opset}, asked for {opset}")
        meta = policy_metadata(cfg, training_steps, opset)
        del proto.metadata_props[:]
        for k, v in meta.items():
            proto.metadata_props.add(key=k, value=v)
        proto.doc_string = (f"usv-autonomy {module} policy: physical-unit inputs {names} -> deterministic rudder "
                            f"(rad, + = port) [batch, 1]; trained {training_steps} steps, seed {cfg.seed}")
        onnx.checker.check_model(proto, full_check=True)
        onnx.save(proto, str(tmp))

        check = None
        if parity_samples > 0:
            inputs = sample_inputs(module, parity_samples, image_size_px=image_size or 64, seed=seed)
            check = parity(model, module, ort_session(tmp), inputs)
            if not check["finite"]:
                raise ExportError(f"{onnx_path}: non-finite rudder on the parity samples")
            if not check["ok"]:
                raise ExportError(f"{onnx_path}: onnxruntime and torch differ by {check['max_abs_err_rad']:.3g} rad "
                                  f"(> {PARITY_TOL_RAD:g}) on {check['n_over_tol']} of {parity_samples} samples")
        os.replace(tmp, onnx_path)
    finally:
        tmp.unlink(missing_ok=True)

    record = {
        "module": module,
        "file": onnx_path.name,
        "path": str(onnx_path),
        "sha256": file_sha256(onnx_path),
        "bytes": onnx_path.stat().st_size,
        "opset": opset,
        "exporter": EXPORTER,
        "training_command": training_command(cfg),
        "seed": cfg.seed,
        "training_steps": training_steps,
        "config_total_steps": cfg.total_steps,
        "image_size_px": image_size,
        "inputs": {k: ("uint8" if k == "radar_image" else "float32") for k in names},
        "checkpoint": {"path": str(checkpoint_path), "sha256": file_sha256(checkpoint_path),
                       "update": int(ckpt.get("update", 0))},
        "config": dataclasses.asdict(cfg),
        "config_not_in_command": config_not_in_command(cfg),
        "parity_max_abs_err_rad": check["max_abs_err_rad"] if check else None,
        "parity_samples": parity_samples,
        "parity": check,
        "git_commit": git_commit(),
        "torch_version": torch.__version__,
        "onnx_version": onnx.__version__,
        "onnxruntime_version": ort.__version__,
        "exported_utc": _utc_now(),
        "metadata": meta,
    }
    distilled = (ckpt.get("extra") or {}).get("distillation")
    if distilled:      # usv-distill made this checkpoint or an ancestor (training_command: its last PPO stage or teacher)
        record["distillation"] = {k: distilled[k] for k in ("command", "command_note", "teacher", "teacher_sha256",
                                                            "teacher_global_step", "config", "iterations")
                                  if k in distilled}
    resumes = (ckpt.get("extra") or {}).get("resumes")
    if resumes:        # each PPO resume, as the usv-train line of its config (usv-train --resume continued it)
        record["resumes"] = [{"from_global_step": r.get("from_global_step"),
                              "training_command": training_command(PPOConfig(**r["config"])) + " --resume"}
                             for r in resumes if isinstance(r, dict) and isinstance(r.get("config"), dict)]
    return record


# ========================================================================= manifest
def _evaluation_for(eval_data: dict, module: str, checkpoint_sha: str | None) -> dict | None:
    results = [r for r in eval_data.get("results", []) if isinstance(r, dict) and r.get("module") == module]
    if not results:
        return None
    ck = (eval_data.get("checkpoints") or {}).get(module) or {}
    eval_sha = ck.get("sha256")
    # batch figures only: per-episode rows and trajectories stay in the results file
    results = [{k: v for k, v in r.items() if k not in ("episodes", "trajectory")} for r in results]
    return {"results": results, "checkpoint_sha256": eval_sha,
            "checkpoint_matches": (eval_sha == checkpoint_sha) if eval_sha and checkpoint_sha else None}


def write_manifest(out_dir, records, *, eval_json=None, merge: bool = True) -> Path:
    """Write ``<out_dir>/manifest.json`` from :func:`export_policy` records (a list or ``{module: record}``).

    ``eval_json``: a ``usv-eval --json`` results file whose figures are copied: its
    per-module result rows into each module's ``evaluation`` (with whether the evaluated
    checkpoint is the exported one), its command, episodes and seed into the top-level
    ``evaluation`` (batch figures only, no per-episode rows). ``merge``: keep the entries of
    modules not in ``records`` from an existing manifest when their file is still there with
    the listed sha256 (others are dropped), and each re-exported module's ``history`` list.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / MANIFEST_NAME
    if isinstance(records, dict):
        records = list(records.values())
    modules: dict[str, dict] = {}
    old_eval, old_history = None, {}
    if merge and path.exists():
        try:
            old = json.loads(path.read_text())
            old_eval = old.get("evaluation")
            for m, entry in (old.get("modules") or {}).items():
                if isinstance(entry.get("history"), list):
                    old_history[m] = entry["history"]
                f = out_dir / str(entry.get("file", f"{m}.onnx"))
                if f.is_file() and file_sha256(f) == entry.get("sha256"):
                    modules[m] = entry
                else:
                    print(f"to_onnx: dropping the stale manifest entry of {m} ({f} missing or changed)",
                          file=sys.stderr)
        except (OSError, ValueError, AttributeError) as e:
            print(f"to_onnx: ignoring the unreadable {path} ({e})", file=sys.stderr)

    eval_data, top_eval = None, old_eval
    if eval_json is not None:
        eval_path = Path(eval_json)
        eval_data = json.loads(eval_path.read_text())
        top_eval = {"source": str(eval_path), "sha256": file_sha256(eval_path)}
        top_eval.update({k: eval_data[k] for k in ("command", "episodes", "seed", "randomise", "vessel_overrides")
                         if k in eval_data})
        if "results" not in eval_data:
            top_eval["data"] = eval_data

    for rec in records:
        entry = {k: v for k, v in rec.items() if k != "path"}
        if rec["module"] in old_history:       # the hand-written provenance of the runs behind a file
            entry["history"] = old_history[rec["module"]]
        if eval_data is not None:
            ev = _evaluation_for(eval_data, rec["module"], rec.get("checkpoint", {}).get("sha256"))
            if ev is not None:
                entry["evaluation"] = ev
        modules[rec["module"]] = entry
    for m, entry in modules.items():  # evaluation figures from this eval run also reach merged entries
        if eval_data is not None and "evaluation" not in entry:
            ev = _evaluation_for(eval_data, m, entry.get("checkpoint", {}).get("sha256"))
            if ev is not None:
                entry["evaluation"] = ev

    manifest = {
        "format_version": int(FORMAT_VERSION),
        "generator": "export/to_onnx.py",
        "generated_utc": _utc_now(),
        "git_commit": git_commit(),
        "torch_version": torch.__version__,
        "onnx_version": onnx.__version__,
        "onnxruntime_version": ort.__version__,
        "modules": {m: modules[m] for m in sorted(modules, key=lambda m: (MODULES + (m,)).index(m))},
    }
    if top_eval is not None:
        manifest["evaluation"] = top_eval
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=False, default=str) + "\n")
    os.replace(tmp, path)
    return path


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
    ap = argparse.ArgumentParser(prog="to_onnx.py", description="Export the goal, circle and avoidance policies "
                                 "to ONNX with checked metadata, and write manifest.json.")
    ap.add_argument("--checkpoints", type=Path, default=Path("models/checkpoints"),
                    help="folder with <module>/checkpoint.pt (default models/checkpoints)")
    ap.add_argument("--out", type=Path, default=Path("models"), help="output folder (default models)")
    ap.add_argument("--modules", default=",".join(MODULES), help="comma-separated subset (default goal,circle,avoid)")
    ap.add_argument("--eval-json", type=Path, help="usv-eval --json results whose figures go into the manifest")
    ap.add_argument("--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (default {DEFAULT_OPSET})")
    ap.add_argument("--parity-samples", type=int, default=1000,
                    help="random observations on which onnxruntime must match torch (default 1000; 0 skips)")
    args = ap.parse_args(argv)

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
