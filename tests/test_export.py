"""export/to_onnx.py: the ONNX contract, torch ↔ onnxruntime parity, the CLI and the manifest.

Every test builds its own small, freshly initialised networks and checkpoints in tmp
dirs (avoidance at 32 px, one parity test at 256 px); the shipped files are compared
with the shipped checkpoints only where both exist.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from export import to_onnx as X  # noqa: E402
from runtime.conventions import RUDDER_LIMIT_RAD  # noqa: E402
from runtime.observations import CIRCLE_OBS_NAMES, GOAL_OBS_NAMES, MOTION_NAMES  # noqa: E402
from runtime.policy import load_policies  # noqa: E402
from training.ppo import load_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMALL_IMAGE = 32
N_PARITY = 1000


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Fresh checkpoints: ``plain`` exactly as initialised, ``spread`` with outputs over the rudder range."""
    root = tmp_path_factory.mktemp("ckpt")
    out = {}
    for kind, spread in (("plain", False), ("spread", True)):
        for i, m in enumerate(X.MODULES):
            out[kind, m] = X.fresh_checkpoint(root / kind / m / "checkpoint.pt", m, seed=10 + i,
                                              image_size_px=SMALL_IMAGE, global_step=4096 * (i + 1), spread=spread)
    return out


@pytest.fixture(scope="module")
def exported(checkpoints, tmp_path_factory):
    """``spread`` checkpoints exported (parity check inside skipped: the tests do their own)."""
    out = tmp_path_factory.mktemp("onnx")
    recs = {m: X.export_policy(checkpoints["spread", m], out / f"{m}.onnx", parity_samples=0) for m in X.MODULES}
    return out, recs


def observations(module, n=N_PARITY, seed=0, image_size_px=SMALL_IMAGE):
    """Random physical-unit observations with extreme rows (±1e6, 0, ±π, full-scale images)."""
    x = X.sample_inputs(module, n, image_size_px=image_size_px, seed=seed)
    key = "motion" if module == "avoid" else "obs"
    x[key][:4] = np.array([[1e6], [-1e6], [0.0], [math.pi]], np.float32)  # whole extreme rows
    assert np.abs(x[key]).max() >= 1e6
    return x


def parity_error(checkpoint, onnx_path, module, inputs):
    model, _cfg, _ = load_policy(checkpoint)
    ref = X.torch_rudder(model, module, inputs)
    got = X.ort_rudder(X.ort_session(Path(onnx_path)), inputs)
    assert np.isfinite(ref).all() and np.isfinite(got).all()
    assert np.all(np.abs(ref) <= RUDDER_LIMIT_RAD + 1e-6)
    return float(np.max(np.abs(ref.astype(np.float64) - got))), float(np.std(ref))


# ---------------------------------------------------------------- the graph contract
def test_exporter_is_pinned_to_torchscript_opset_17(checkpoints, tmp_path, monkeypatch):
    calls = []
    real = torch.onnx.export

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(torch.onnx, "export", spy)
    rec = X.export_policy(checkpoints["plain", "goal"], tmp_path / "goal.onnx", parity_samples=0)
    assert calls and calls[0]["dynamo"] is False and calls[0]["opset_version"] == 17
    assert calls[0]["dynamic_axes"] == {"obs": {0: "batch"}, "rudder": {0: "batch"}}
    proto = onnx.load(str(tmp_path / "goal.onnx"))
    assert {o.domain: o.version for o in proto.opset_import}[""] == 17
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["usv.exporter"] == "torchscript" and meta["usv.opset"] == "17"
    assert rec["exporter"] == "torchscript" and rec["opset"] == 17
    assert proto.producer_name == "pytorch"  # the TorchScript exporter's signature
    onnx.checker.check_model(proto, full_check=True)


def _dims(value_info):
    return [d.dim_param or d.dim_value for d in value_info.type.tensor_type.shape.dim]


@pytest.mark.parametrize("module", X.MODULES)
def test_graph_inputs_outputs_and_dynamic_batch(exported, module):
    out, _ = exported
    proto = onnx.load(str(out / f"{module}.onnx"))
    onnx.checker.check_model(proto, full_check=True)
    ins = {i.name: i for i in proto.graph.input}
    outs = {o.name: o for o in proto.graph.output}
    assert list(outs) == ["rudder"] and _dims(outs["rudder"]) == ["batch", 1]
    assert outs["rudder"].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    if module == "avoid":
        assert list(ins) == ["radar_image", "motion"]
        assert _dims(ins["radar_image"]) == ["batch", 1, SMALL_IMAGE, SMALL_IMAGE]
        assert ins["radar_image"].type.tensor_type.elem_type == onnx.TensorProto.UINT8
        assert _dims(ins["motion"]) == ["batch", 6]
        assert ins["motion"].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    else:
        assert list(ins) == ["obs"] and _dims(ins["obs"]) == ["batch", 3 if module == "goal" else 4]
        assert ins["obs"].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    # no critic in the graph: one output, and fewer parameters than the full actor-critic
    model, _, _ = load_policy(exported[1][module]["checkpoint"]["path"])
    n_graph = sum(int(np.prod(t.dims)) for t in proto.graph.initializer)
    n_actor = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("critic"))
    assert n_graph <= n_actor + 64 < sum(p.numel() for p in model.parameters())
    # batch 1, 7 and one-by-one give the same answers
    sess = X.ort_session(out / f"{module}.onnx")
    x = observations(module, n=7, seed=3)
    batched = X.ort_rudder(sess, x)
    single = np.array([X.ort_rudder(sess, {k: v[i:i + 1] for k, v in x.items()})[0] for i in range(7)])
    np.testing.assert_allclose(batched, single, atol=1e-6)


@pytest.mark.parametrize("module", X.MODULES)
def test_metadata_properties(exported, module):
    out, recs = exported
    meta = {p.key: p.value for p in onnx.load(str(out / f"{module}.onnx")).metadata_props}
    names = {"goal": GOAL_OBS_NAMES, "circle": CIRCLE_OBS_NAMES, "avoid": MOTION_NAMES}[module]
    assert meta["usv.format_version"] == "1"
    assert meta["usv.module"] == module
    assert json.loads(meta["usv.observation_names"]) == list(names)
    assert meta["usv.control_period_s"] == "0.2"
    assert float(meta["usv.rudder_limit_rad"]) == RUDDER_LIMIT_RAD
    ck = torch.load(recs[module]["checkpoint"]["path"], weights_only=False)
    assert meta["usv.training_steps"] == str(ck["global_step"]) and meta["usv.seed"] == str(ck["config"]["seed"])
    radar = {"usv.radar_beams": "360", "usv.radar_range_m": "10.0", "usv.radar_image_size_px": str(SMALL_IMAGE),
             "usv.radar_decay": "0.8", "usv.safety_radius_m": "1.0", "usv.radar_join_max_m": "1.0"}
    if module == "avoid":
        assert {k: meta[k] for k in radar} == radar
    else:
        assert not any(k in meta for k in radar)
    assert all(isinstance(v, str) for v in meta.values())
    assert recs[module]["metadata"] == meta


# ------------------------------------------------------------------------- parity
@pytest.mark.parametrize("kind", ["plain", "spread"])
@pytest.mark.parametrize("module", X.MODULES)
def test_parity_torch_vs_onnxruntime_1000_observations(checkpoints, tmp_path, module, kind):
    path = tmp_path / f"{module}.onnx"
    rec = X.export_policy(checkpoints[kind, module], path, parity_samples=0)
    err, spread = parity_error(checkpoints[kind, module], path, module, observations(module))
    assert err <= 1e-5, f"{module} ({kind}): max |ort − torch| = {err:.3g} rad"
    if kind == "spread":  # a meaningful comparison: the rudder varies over a good part of its range
        assert spread > 0.2
    assert rec["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()


def test_parity_avoid_256px(tmp_path):
    ckpt = X.fresh_checkpoint(tmp_path / "avoid" / "checkpoint.pt", "avoid", seed=5, image_size_px=256)
    path = tmp_path / "avoid.onnx"
    rec = X.export_policy(ckpt, path, parity_samples=0)
    assert rec["image_size_px"] == 256
    err, spread = parity_error(ckpt, path, "avoid", observations("avoid", n=300, image_size_px=256))
    assert err <= 1e-5 and spread > 0.2


def test_export_runs_its_own_parity_check_and_refuses_a_mismatch(checkpoints, tmp_path, monkeypatch):
    rec = X.export_policy(checkpoints["spread", "circle"], tmp_path / "circle.onnx", parity_samples=200)
    assert rec["parity"]["ok"] and rec["parity"]["samples"] == 200 and rec["parity_max_abs_err_rad"] <= 1e-5
    # a graph that computes something else is not written
    monkeypatch.setattr(X, "ort_rudder", lambda sess, inputs, chunk=128: np.zeros(len(inputs["obs"]), np.float32))
    with pytest.raises(X.ExportError, match="differ"):
        X.export_policy(checkpoints["spread", "goal"], tmp_path / "goal.onnx", parity_samples=50)
    assert not (tmp_path / "goal.onnx").exists() and not list(tmp_path.glob("*.tmp"))


def test_export_is_deterministic(checkpoints, tmp_path):
    a = X.export_policy(checkpoints["spread", "goal"], tmp_path / "a" / "goal.onnx", parity_samples=0)
    b = X.export_policy(checkpoints["spread", "goal"], tmp_path / "b" / "goal.onnx", parity_samples=0)
    assert a["sha256"] == b["sha256"]


def test_export_refuses_a_checkpoint_of_another_module(checkpoints, tmp_path):
    with pytest.raises(X.ExportError, match="'circle' policy, expected 'goal'"):
        X.export_policy(checkpoints["plain", "circle"], tmp_path / "goal.onnx", module="goal")


# --------------------------------------------------------------- CLI and manifest
def _ckpt_dir(checkpoints, kind="spread"):
    return checkpoints[kind, "goal"].parent.parent


def test_cli_exports_all_three_and_writes_the_manifest(checkpoints, tmp_path, capsys):
    out = tmp_path / "models"
    rc = X.main(["--checkpoints", str(_ckpt_dir(checkpoints)), "--out", str(out), "--parity-samples", "100"])
    assert rc == 0, capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["modules"]) == set(X.MODULES)
    assert manifest["git_commit"] and manifest["torch_version"] == torch.__version__
    for i, m in enumerate(X.MODULES):
        e = manifest["modules"][m]
        f = out / f"{m}.onnx"
        assert e["file"] == f.name and e["bytes"] == f.stat().st_size
        assert e["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
        assert e["training_command"].startswith(f"usv-train {m} --seed {10 + i} --steps ")
        assert ("--image-size 32" in e["training_command"]) == (m == "avoid")
        assert e["seed"] == 10 + i and e["training_steps"] == 4096 * (i + 1)
        assert e["image_size_px"] == (SMALL_IMAGE if m == "avoid" else None)
        assert e["opset"] == 17 and e["exporter"] == "torchscript"
        assert isinstance(e["git_commit"], str) and e["git_commit"]
        assert e["torch_version"] == torch.__version__ and e["onnx_version"] == onnx.__version__
        assert e["checkpoint"]["sha256"] == hashlib.sha256(checkpoints["spread", m].read_bytes()).hexdigest()
        assert e["parity"]["ok"]
    policies = load_policies(out, image_size_px=SMALL_IMAGE)  # the runtime accepts what the CLI wrote
    assert set(policies) == set(X.MODULES)


def test_cli_missing_checkpoint_names_it_and_exits_2(checkpoints, tmp_path, capsys):
    ck = tmp_path / "ck"
    (ck / "goal").mkdir(parents=True)
    (ck / "goal" / "checkpoint.pt").write_bytes(checkpoints["plain", "goal"].read_bytes())
    rc = X.main(["--checkpoints", str(ck), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and str(ck / "circle" / "checkpoint.pt") in err and str(ck / "avoid" / "checkpoint.pt") in err
    assert not (tmp_path / "out").exists()  # nothing written
    assert X.main(["--checkpoints", str(ck), "--out", str(tmp_path / "out"), "--modules", "goal,bogus"]) == 2


def test_cli_refuses_a_checkpoint_in_the_wrong_folder(checkpoints, tmp_path, capsys):
    ck = tmp_path / "ck"
    (ck / "goal").mkdir(parents=True)
    (ck / "goal" / "checkpoint.pt").write_bytes(checkpoints["plain", "circle"].read_bytes())
    assert X.main(["--checkpoints", str(ck), "--out", str(tmp_path / "out"), "--modules", "goal"]) == 2
    assert "'circle' checkpoint, expected 'goal'" in capsys.readouterr().err


def test_cli_subset_keeps_the_other_manifest_entries(checkpoints, tmp_path):
    out, ck = tmp_path / "models", str(_ckpt_dir(checkpoints))
    assert X.main(["--checkpoints", ck, "--out", str(out), "--modules", "goal,circle", "--parity-samples", "0"]) == 0
    assert set(json.loads((out / "manifest.json").read_text())["modules"]) == {"goal", "circle"}
    assert X.main(["--checkpoints", ck, "--out", str(out), "--modules", "avoid", "--parity-samples", "0"]) == 0
    assert set(json.loads((out / "manifest.json").read_text())["modules"]) == set(X.MODULES)
    load_policies(out)
    # an entry whose file changed since is dropped rather than kept stale
    (out / "goal.onnx").write_bytes((out / "circle.onnx").read_bytes())
    assert X.main(["--checkpoints", ck, "--out", str(out), "--modules", "avoid", "--parity-samples", "0"]) == 0
    assert "goal" not in json.loads((out / "manifest.json").read_text())["modules"]


def test_reexport_keeps_a_modules_history(checkpoints, tmp_path):
    out, ck = tmp_path / "models", str(_ckpt_dir(checkpoints))
    assert X.main(["--checkpoints", ck, "--out", str(out), "--parity-samples", "0"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["modules"]["avoid"]["history"] = ["usv-train avoid ...  (first run)", "resumed to 1M"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert X.main(["--checkpoints", ck, "--out", str(out), "--parity-samples", "0"]) == 0
    again = json.loads((out / "manifest.json").read_text())["modules"]
    assert again["avoid"]["history"] == ["usv-train avoid ...  (first run)", "resumed to 1M"]
    assert "history" not in again["goal"]


def test_cli_copies_evaluation_figures(checkpoints, tmp_path):
    sha = {m: hashlib.sha256(checkpoints["spread", m].read_bytes()).hexdigest() for m in X.MODULES}
    results = {
        "command": "usv-eval all --episodes 500", "episodes": 500, "seed": 0,
        "checkpoints": {"goal": {"sha256": sha["goal"]}, "circle": {"sha256": "0" * 64}},
        "results": [{"module": "goal", "controller": "ppo", "kind": "random", "success_rate": 0.98,
                     "episodes": [{"success": True}] * 3},
                    {"module": "circle", "controller": "ppo", "kind": "random", "success_rate": 0.91},
                    {"module": "circle", "controller": "los", "kind": "random", "success_rate": 0.85}],
    }
    ev = tmp_path / "results.json"
    ev.write_text(json.dumps(results))
    out = tmp_path / "models"
    assert X.main(["--checkpoints", str(_ckpt_dir(checkpoints)), "--out", str(out), "--eval-json", str(ev),
                   "--parity-samples", "0"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["evaluation"]["command"] == "usv-eval all --episodes 500"
    goal, circle = manifest["modules"]["goal"]["evaluation"], manifest["modules"]["circle"]["evaluation"]
    assert goal["results"][0]["success_rate"] == 0.98 and goal["checkpoint_matches"] is True
    assert "episodes" not in goal["results"][0]          # per-episode rows stay in the results file
    assert len(circle["results"]) == 2 and circle["checkpoint_matches"] is False  # evaluated another checkpoint
    assert "evaluation" not in manifest["modules"]["avoid"]
    assert X.main(["--checkpoints", str(_ckpt_dir(checkpoints)), "--out", str(out),
                   "--eval-json", str(tmp_path / "nope.json")]) == 2


def test_training_command_reconstruction():
    cfg = X.PPOConfig.for_task("avoid", seed=3, total_steps=200_000, image_size_px=128, n_envs=32,
                               randomise_vessel=False)
    assert X.training_command(cfg) == "usv-train avoid --seed 3 --steps 200000 --image-size 128 --n-envs 32 --no-randomise"
    cfg = X.PPOConfig.for_task("goal", seed=1, learning_rate=1e-3, ent_coef=0.01)
    assert X.training_command(cfg) == "usv-train goal --seed 1 --steps 1000000 --learning-rate 0.001"
    assert X.config_not_in_command(cfg) == {"ent_coef": 0.01}
    cfg = X.PPOConfig.for_task("avoid", seed=1, total_steps=1_000, encounter_weights=(1, 2, 1, 1))
    assert X.training_command(cfg) == "usv-train avoid --seed 1 --steps 1000 --image-size 64 --encounter-weights 1,2,1,1"
    assert X.config_not_in_command(cfg) == {}
    cfg = X.PPOConfig.for_task("circle", seed=1, total_steps=26_000_000, orbit_radius_range_m=(3.0, 12.0),
                               orbit_radius_nominal_fraction=0.5, actuation_delay_range_s=(0.0, 0.15))
    assert X.training_command(cfg) == ("usv-train circle --seed 1 --steps 26000000 --orbit-radius-range 3,12 "
                                       "--orbit-radius-nominal-fraction 0.5 --actuation-delay-range 0,0.15")
    assert X.config_not_in_command(cfg) == {}
    # a run from before the orbit rudder limit (its config has None) says so
    cfg = X.PPOConfig(**{**dataclasses.asdict(X.PPOConfig.for_task("circle", seed=2)), "orbit_rudder_limit_fraction": None})
    assert X.training_command(cfg) == "usv-train circle --seed 2 --steps 2000000 --orbit-rudder-limit none"
    cfg = X.PPOConfig.for_task("circle", seed=2, orbit_rudder_limit_fraction=0.6)
    assert X.training_command(cfg).endswith("--orbit-rudder-limit 0.6")


def test_script_runs_from_the_repo_root(checkpoints, tmp_path):
    """``python export/to_onnx.py`` works as a script (sys.path set up by the file itself)."""
    out = tmp_path / "models"
    r = subprocess.run([sys.executable, "export/to_onnx.py", "--checkpoints", str(_ckpt_dir(checkpoints)),
                        "--out", str(out), "--modules", "goal", "--parity-samples", "50"],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    assert (out / "goal.onnx").is_file() and "goal" in json.loads((out / "manifest.json").read_text())["modules"]


def test_git_commit_unknown_outside_a_repository(tmp_path):
    assert X.git_commit(tmp_path) == "unknown"
    assert X.git_commit(Path("/nonexistent-dir-for-test")) == "unknown"
    here = X.git_commit()
    assert here == "unknown" or (len(here) == 40 and int(here, 16) >= 0)


# -------------------------------------------------- the shipped files vs checkpoints
SHIPPED = ROOT / "models"


def _shipped_pairs():
    return [m for m in X.MODULES
            if (SHIPPED / f"{m}.onnx").is_file() and (SHIPPED / "checkpoints" / m / "checkpoint.pt").is_file()]


@pytest.mark.skipif(not _shipped_pairs(), reason="no shipped models/<module>.onnx with its "
                    "models/checkpoints/<module>/checkpoint.pt yet (run python export/to_onnx.py on the final checkpoints)")
@pytest.mark.parametrize("module", X.MODULES)
def test_shipped_files_match_the_shipped_checkpoints(module):
    if module not in _shipped_pairs():
        pytest.skip(f"models/{module}.onnx or models/checkpoints/{module}/checkpoint.pt not shipped")
    ckpt, path = SHIPPED / "checkpoints" / module / "checkpoint.pt", SHIPPED / f"{module}.onnx"
    model, cfg, ck = load_policy(ckpt)
    size = cfg.image_size_px if module == "avoid" else 64
    err, _ = parity_error(ckpt, path, module, observations(module, image_size_px=size, seed=7))
    assert err <= 1e-5, f"shipped {module}.onnx differs from its checkpoint by {err:.3g} rad"
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["usv.training_steps"] == str(ck["global_step"]) and meta["usv.seed"] == str(cfg.seed)
    manifest = json.loads((SHIPPED / "manifest.json").read_text())
    entry = manifest["modules"][module]
    assert entry["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert entry["checkpoint"]["sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    load_policies(SHIPPED, modules=(module,))
