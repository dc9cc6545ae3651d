"""``manifest.json`` beside the exported policies: one entry per module (its
:func:`export.metadata.manifest_record`), evaluation figures copied from a ``usv-eval``
results file, and the entries of modules not re-exported kept while their files are
unchanged.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import onnx
import onnxruntime as ort
import torch

from export.metadata import FORMAT_VERSION, git_commit, utc_now
from export.parity import MODULES
from runtime.policy import file_sha256

MANIFEST_NAME = "manifest.json"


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


def previous_entries(path: Path, out_dir: Path) -> tuple[dict, dict | None, dict]:
    """From an existing manifest: the module entries whose file is still there with the listed
    sha256 (the others are dropped, with a line on stderr), its top-level evaluation, and each
    module's ``history`` list (the hand-written provenance of the runs behind a file)."""
    modules, old_eval, old_history = {}, None, {}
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
                print(f"to_onnx: dropping the stale manifest entry of {m} ({f} missing or changed)", file=sys.stderr)
    except (OSError, ValueError, AttributeError) as e:
        print(f"to_onnx: ignoring the unreadable {path} ({e})", file=sys.stderr)
    return modules, old_eval, old_history


def evaluation_summary(eval_json) -> tuple[dict, dict]:
    """A ``usv-eval`` results file and the manifest's top-level ``evaluation`` record of it."""
    eval_path = Path(eval_json)
    eval_data = json.loads(eval_path.read_text())
    top_eval = {"source": str(eval_path), "sha256": file_sha256(eval_path)}
    top_eval.update({k: eval_data[k] for k in ("command", "episodes", "seed", "randomise", "vessel_overrides")
                     if k in eval_data})
    if "results" not in eval_data:
        top_eval["data"] = eval_data
    return eval_data, top_eval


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
    modules, top_eval, old_history = previous_entries(path, out_dir) if merge and path.exists() else ({}, None, {})
    eval_data = None
    if eval_json is not None:
        eval_data, top_eval = evaluation_summary(eval_json)
    for rec in records:
        entry = {k: v for k, v in rec.items() if k != "path"}
        if rec["module"] in old_history:
            entry["history"] = old_history[rec["module"]]
        modules[rec["module"]] = entry
    for m, entry in modules.items():  # this eval run's figures reach new and merged entries alike
        ev = _evaluation_for(eval_data, m, entry.get("checkpoint", {}).get("sha256")) if eval_data else None
        if ev is not None and ("evaluation" not in entry or m in {r["module"] for r in records}):
            entry["evaluation"] = ev
    manifest = {
        "format_version": int(FORMAT_VERSION), "generator": "export/to_onnx.py", "generated_utc": utc_now(),
        "git_commit": git_commit(), "torch_version": torch.__version__, "onnx_version": onnx.__version__,
        "onnxruntime_version": ort.__version__,
        "modules": {m: modules[m] for m in sorted(modules, key=lambda m: (MODULES + (m,)).index(m))},
    }
    if top_eval is not None:
        manifest["evaluation"] = top_eval
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=False, default=str) + "\n")
    os.replace(tmp, path)
    return path
