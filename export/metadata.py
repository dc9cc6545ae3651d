"""What an exported policy says about itself: the ``usv.*`` metadata properties of the ONNX
file (docs/interfaces.md, model files), the ``usv-train`` command line that reproduces its
config, and its manifest record (the checkpoint, the config, the parity check, tool
versions, the git commit, and any distillation or resumes behind it).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import subprocess
from pathlib import Path

import onnx
import onnxruntime as ort
import torch

from export.parity import OBSERVATION_NAMES
from runtime import constants as C
from runtime.conventions import RUDDER_LIMIT_RAD
from runtime.policy import file_sha256
from runtime.radar_image import CONTOUR_JOIN_MAX_M
from sitl.vessel import CONTROL_PERIOD_S
from training.config import PPOConfig, cli_flag

ROOT = Path(__file__).resolve().parents[1]
FORMAT_VERSION = "1"
EXPORTER = "torchscript"
DEFAULT_OPSET = 17

OPTIONAL_FIELDS = ("orbit_radius_range_m", "orbit_radius_nominal_fraction", "orbit_rudder_limit_fraction",
                   "actuation_delay_range_s", "encounter_weights", "slow_hull_fraction")
"""Config fields :func:`training_command` writes only when set (lists joined by commas), in order."""
COMMAND_FIELDS = {"task", "seed", "total_steps", "image_size_px", "n_envs", "randomise_vessel", "device",
                  "torch_threads", "learning_rate", *OPTIONAL_FIELDS, "checkpoint_every", "snapshot_every_steps"}
"""The fields :func:`training_command` writes, and the run settings that do not shape the policy."""


def _number(value) -> str:
    if isinstance(value, (tuple, list)):
        return ",".join(f"{float(v):g}" for v in value)
    return f"{float(value):g}"


def training_command(cfg: PPOConfig) -> str:
    """The ``usv-train`` command line of ``cfg``: task, seed and steps, then the flags of
    :data:`COMMAND_FIELDS` whose value departs from the task's default (flags as
    :func:`training.config.cli_flag` spells them). The other hyperparameters that depart are
    listed by :func:`config_not_in_command`."""
    default = PPOConfig.for_task(cfg.task)
    parts = ["usv-train", cfg.task, cli_flag("seed"), str(cfg.seed), cli_flag("total_steps"), str(cfg.total_steps)]
    if cfg.task == "avoid":
        parts += [cli_flag("image_size_px"), str(cfg.image_size_px)]
    if cfg.n_envs != default.n_envs:
        parts += [cli_flag("n_envs"), str(cfg.n_envs)]
    for name in OPTIONAL_FIELDS:
        value = getattr(cfg, name, None)
        if name == "orbit_rudder_limit_fraction":      # None is a value here ("none"); set by default
            if cfg.task == "circle" and value != default.orbit_rudder_limit_fraction:
                parts += [cli_flag(name), "none" if value is None else _number(value)]
        elif value:
            parts += [cli_flag(name), _number(value)]
    if cfg.learning_rate != default.learning_rate:
        parts += [cli_flag("learning_rate"), _number(cfg.learning_rate)]
    if not cfg.randomise_vessel:
        parts.append("--no-randomise")
    if cfg.device != "cpu":
        parts += [cli_flag("device"), cfg.device]
    if cfg.torch_threads != 2:
        parts += [cli_flag("torch_threads"), str(cfg.torch_threads)]
    return " ".join(parts)


def config_not_in_command(cfg: PPOConfig) -> dict:
    """Hyperparameters that differ from the task's defaults but that :func:`training_command`
    does not write: with the command line they reproduce the config."""
    default = dataclasses.asdict(PPOConfig.for_task(cfg.task))
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in COMMAND_FIELDS and default.get(k) != v}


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


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")




def manifest_record(onnx_path: Path, checkpoint_path: Path, cfg: PPOConfig, ckpt: dict, meta: dict, opset: int,
                    parity_samples: int, check: dict | None) -> dict:
    """The manifest entry of one exported file (:func:`export.to_onnx.export_policy`)."""
    module, names = cfg.task, ["radar_image", "motion"] if cfg.task == "avoid" else ["obs"]
    training_steps = int(ckpt.get("global_step", 0))
    record = {
        "module": module, "file": onnx_path.name, "path": str(onnx_path), "sha256": file_sha256(onnx_path),
        "bytes": onnx_path.stat().st_size, "opset": opset, "exporter": EXPORTER,
        "training_command": training_command(cfg), "seed": cfg.seed, "training_steps": training_steps,
        "config_total_steps": cfg.total_steps, "image_size_px": cfg.image_size_px if module == "avoid" else None,
        "inputs": {k: ("uint8" if k == "radar_image" else "float32") for k in names},
        "checkpoint": {"path": str(checkpoint_path), "sha256": file_sha256(checkpoint_path),
                       "update": int(ckpt.get("update", 0))},
        "config": dataclasses.asdict(cfg),
        "config_not_in_command": config_not_in_command(cfg),
        "parity_max_abs_err_rad": check["max_abs_err_rad"] if check else None,
        "parity_samples": parity_samples, "parity": check,
        "git_commit": git_commit(), "torch_version": torch.__version__, "onnx_version": onnx.__version__,
        "onnxruntime_version": ort.__version__, "exported_utc": utc_now(), "metadata": meta,
    }
    extra = ckpt.get("extra") or {}
    distilled = extra.get("distillation")
    if distilled:      # usv-distill made this checkpoint or an ancestor (training_command: its last PPO stage or teacher)
        record["distillation"] = {k: distilled[k] for k in ("command", "command_note", "teacher", "teacher_sha256",
                                                            "teacher_global_step", "config", "iterations")
                                  if k in distilled}
    resumes = extra.get("resumes")
    if resumes:        # each PPO resume, as the usv-train line of its config (usv-train --resume continued it)
        record["resumes"] = [{"from_global_step": r.get("from_global_step"),
                              "training_command": training_command(PPOConfig(**r["config"])) + " --resume"}
                             for r in resumes if isinstance(r, dict) and isinstance(r.get("config"), dict)]
    return record
