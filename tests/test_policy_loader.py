"""runtime/policy.py: loading the ONNX policies, and refusing every mismatch with a clear message.

The policy files are built here from freshly initialised networks (torch is needed for
that, not by the loader: one test imports the loader with torch made unimportable).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from export import to_onnx as X  # noqa: E402
from runtime import policy as P  # noqa: E402
from runtime.conventions import RUDDER_LIMIT_RAD  # noqa: E402
from runtime.radar_image import RadarImageEncoder  # noqa: E402
from training.ppo import load_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIZE = 32


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A models folder (goal, circle, avoid at 32 px, manifest) built once; tests work on copies."""
    root = tmp_path_factory.mktemp("built")
    for i, m in enumerate(P.MODULES):
        X.fresh_checkpoint(root / "ck" / m / "checkpoint.pt", m, seed=20 + i, image_size_px=SIZE, global_step=100)
    assert X.main(["--checkpoints", str(root / "ck"), "--out", str(root / "models"), "--parity-samples", "0"]) == 0
    return root


@pytest.fixture
def models(built, tmp_path):
    """A private copy of the built models folder."""
    dst = tmp_path / "models"
    shutil.copytree(built / "models", dst)
    return dst


def rewrite_metadata(path: Path, update: dict, drop=()) -> None:
    proto = onnx.load(str(path))
    meta = {p.key: p.value for p in proto.metadata_props}
    meta.update(update)
    for k in drop:
        meta.pop(k, None)
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.save(proto, str(path))


def expect_error(fn, *fragments):
    with pytest.raises(P.PolicyFileError) as e:
        fn()
    msg = str(e.value)
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    return e.value


# ------------------------------------------------------------------------ accepted
def test_loads_all_three_and_infers(models, built):
    policies = P.load_policies(models, image_size_px=SIZE, n_beams=360)
    assert set(policies) == set(P.MODULES)
    assert P.control_period_s(policies) == pytest.approx(0.2)
    goal, circle, avoid = policies["goal"], policies["circle"], policies["avoid"]
    assert goal.module == "goal" and goal.metadata["usv.module"] == "goal"
    assert goal.observation_names == ("theta_e", "d_g", "yaw_rate") and len(circle.observation_names) == 4
    assert avoid.image_size_px == SIZE and avoid.n_beams == 360 and goal.image_size_px is None
    assert goal.training_steps == 100 and goal.seed == 20

    r = goal.rudder([0.3, 12.0, -0.1])
    assert isinstance(r, float) and abs(r) <= RUDDER_LIMIT_RAD
    batch = circle.rudder(np.zeros((5, 4), np.float32))
    assert isinstance(batch, np.ndarray) and batch.shape == (5,)
    img = np.zeros((SIZE, SIZE), np.uint8)
    img[10, 5:20] = 255
    one = avoid.rudder(img, np.zeros(6))
    assert isinstance(one, float)
    three = avoid.rudder(np.stack([img] * 3), np.zeros((3, 6)))
    np.testing.assert_allclose(three, one, atol=1e-6)
    np.testing.assert_allclose(avoid.rudder(np.stack([img] * 3)[:, None], np.zeros((3, 6))), three)

    # the same numbers as torch
    for m, p in policies.items():
        model, _, _ = load_policy(built / "ck" / m / "checkpoint.pt")
        x = X.sample_inputs(m, 64, image_size_px=SIZE, seed=1)
        ref = X.torch_rudder(model, m, x)
        got = p.rudder(x["obs"]) if m != "avoid" else p.rudder(x["radar_image"], x["motion"])
        np.testing.assert_allclose(got, ref, atol=1e-5)


def test_session_is_cpu_only_single_threaded_by_default(models):
    p = P.load_policies(models, modules=("goal",))["goal"]
    assert p.session.get_providers() == ["CPUExecutionProvider"]
    opts = p.session.get_session_options()
    assert opts.intra_op_num_threads == 1 and opts.inter_op_num_threads == 1
    p2 = P.load_policy(models / "goal.onnx", "goal", intra_op_threads=2)
    assert p2.session.get_session_options().intra_op_num_threads == 2


def test_encoder_parameters_are_checked(models):
    P.load_policies(models, modules=("avoid",), encoder=RadarImageEncoder(size_px=SIZE))
    expect_error(lambda: P.load_policies(models, modules=("avoid",), encoder=RadarImageEncoder(size_px=SIZE,
                                                                                              range_max_m=20.0)),
                 "avoid.onnx", "usv.radar_range_m", "20.0")
    expect_error(lambda: P.load_policies(models, modules=("avoid",), encoder=RadarImageEncoder(size_px=SIZE,
                                                                                              decay=0.9)),
                 "avoid.onnx", "usv.radar_decay")
    expect_error(lambda: P.load_policies(models, modules=("avoid",), n_beams=720), "avoid.onnx", "360", "720")


def test_inputs_are_validated_at_call_time(models):
    policies = P.load_policies(models, image_size_px=SIZE)
    with pytest.raises(ValueError, match="not finite"):
        policies["goal"].rudder([math.nan, 1.0, 0.0])
    with pytest.raises(ValueError, match=r"\(3,\)"):
        policies["goal"].rudder([0.0, 1.0, 0.0, 0.0])
    with pytest.raises(TypeError, match="uint8"):
        policies["avoid"].rudder(np.zeros((SIZE, SIZE), np.float32), np.zeros(6))
    with pytest.raises(ValueError, match="radar_image"):
        policies["avoid"].rudder(np.zeros((64, 64), np.uint8), np.zeros(6))
    with pytest.raises(ValueError, match="motion"):
        policies["avoid"].rudder(np.zeros((SIZE, SIZE), np.uint8), np.zeros(5))
    with pytest.raises(TypeError):
        policies["avoid"].rudder(np.zeros((SIZE, SIZE), np.uint8))


# ------------------------------------------------------------------------ refused
def test_rejects_a_missing_file(models):
    (models / "circle.onnx").unlink()
    expect_error(lambda: P.load_policies(models), "circle.onnx", "missing")
    (models / "manifest.json").unlink()
    expect_error(lambda: P.load_policies(models), "circle.onnx", "missing")
    expect_error(lambda: P.load_policies(models.parent / "nowhere"), "nowhere", "does not exist")


@pytest.mark.parametrize("keep", [0.5, 0.98, 0.0])
def test_rejects_a_truncated_file(models, keep):
    path = models / "avoid.onnx"
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep)])
    # against the manifest: the sha256 no longer matches (an empty file is named as such)
    expect_error(lambda: P.load_policies(models, image_size_px=SIZE), "avoid.onnx", "empty" if keep == 0 else "sha256")
    # without one: onnxruntime cannot load it (or the file is empty)
    expect_error(lambda: P.load_policies(models, image_size_px=SIZE, verify_manifest=False), "avoid.onnx",
                 "empty" if keep == 0 else "not a loadable ONNX model")


def test_rejects_a_model_of_another_module(models):
    shutil.copy(models / "goal.onnx", models / "circle.onnx")  # a goal model shipped as circle.onnx
    expect_error(lambda: P.load_policies(models, verify_manifest=False), "circle.onnx", "'goal' policy",
                 "loaded as the 'circle' policy")


def test_rejects_a_wrong_input_shape(models):
    # a circle graph (obs [batch, 4]) whose metadata claims the goal module and observation names
    path = models / "goal.onnx"
    shutil.copy(models / "circle.onnx", path)
    rewrite_metadata(path, {"usv.module": "goal", "usv.observation_names": json.dumps(list(P.GOAL_OBS_NAMES))})
    expect_error(lambda: P.load_policy(path, "goal", verify_manifest=False), "goal.onnx", "'obs'",
                 "[batch, 4]", "expected [batch, 3]")
    # and the plain circle model loaded as goal
    expect_error(lambda: P.load_policy(models / "circle.onnx", "goal", verify_manifest=False), "circle.onnx",
                 "'circle' policy")


def test_rejects_observation_names_the_runtime_does_not_build(models):
    path = models / "circle.onnx"
    rewrite_metadata(path, {"usv.observation_names": json.dumps(["theta_e", "d_e", "theta_total", "yaw_rate"])})
    expect_error(lambda: P.load_policy(path, "circle", verify_manifest=False), "circle.onnx", "observation names")


def test_rejects_a_wrong_image_size(models):
    expect_error(lambda: P.load_policies(models, image_size_px=64), "avoid.onnx", "32×32", "64×64")
    expect_error(lambda: P.load_policies(models, encoder=RadarImageEncoder(size_px=256)), "avoid.onnx", "256×256")
    # metadata that disagrees with the graph's own input
    rewrite_metadata(models / "avoid.onnx", {"usv.radar_image_size_px": "64"})
    expect_error(lambda: P.load_policy(models / "avoid.onnx", "avoid", verify_manifest=False), "avoid.onnx",
                 "usv.radar_image_size_px = 64")


def test_rejects_a_manifest_mismatch(models):
    manifest = json.loads((models / "manifest.json").read_text())
    manifest["modules"]["goal"]["sha256"] = "0" * 64
    (models / "manifest.json").write_text(json.dumps(manifest))
    expect_error(lambda: P.load_policies(models), "goal.onnx", "sha256", "differs from the manifest")
    P.load_policies(models, verify_manifest=False)  # explicitly unverified: accepted
    del manifest["modules"]["goal"]
    (models / "manifest.json").write_text(json.dumps(manifest))
    expect_error(lambda: P.load_policies(models), "goal.onnx", "not listed in the manifest")
    (models / "manifest.json").write_text("{not json")
    expect_error(lambda: P.load_policies(models), "manifest.json", "not readable JSON")


def test_rejects_edited_metadata_even_with_a_matching_sha(models):
    """Metadata checks stand on their own: a re-signed manifest does not make a bad file good."""
    path = models / "goal.onnx"
    rewrite_metadata(path, {}, drop=("usv.control_period_s",))
    manifest = json.loads((models / "manifest.json").read_text())
    manifest["modules"]["goal"]["sha256"] = P.file_sha256(path)
    (models / "manifest.json").write_text(json.dumps(manifest))
    expect_error(lambda: P.load_policies(models, modules=("goal",)), "goal.onnx", "usv.control_period_s",
                 "missing")


@pytest.mark.parametrize("update, fragment", [
    ({"usv.control_period_s": "0"}, "not positive"),
    ({"usv.control_period_s": "fast"}, "not a number"),
    ({"usv.rudder_limit_rad": "1.0"}, "rudder limit"),
    ({"usv.format_version": "2"}, "format_version"),
    ({"usv.observation_names": "theta_e,d_g"}, "not a JSON list"),
])
def test_rejects_bad_metadata_values(models, update, fragment):
    rewrite_metadata(models / "goal.onnx", update)
    expect_error(lambda: P.load_policy(models / "goal.onnx", "goal", verify_manifest=False), "goal.onnx", fragment)


def test_rejects_policies_with_different_control_periods(models):
    rewrite_metadata(models / "circle.onnx", {"usv.control_period_s": "0.1"})
    expect_error(lambda: P.load_policies(models, verify_manifest=False), "control period")


# ------------------------------------------------------------------- surroundings
def test_default_models_dir(monkeypatch, tmp_path):
    monkeypatch.delenv(P.MODELS_DIR_ENV, raising=False)
    assert P.default_models_dir() == ROOT / "models"  # the checkout's (editable install's) models/
    monkeypatch.setenv(P.MODELS_DIR_ENV, str(tmp_path))
    assert P.default_models_dir() == tmp_path


def test_loader_works_without_torch(models):
    code = ("import sys\n"
            "for m in ('torch', 'onnx', 'sitl', 'training', 'export'): sys.modules[m] = None\n"
            "import numpy as np\n"
            "from runtime.policy import load_policies\n"
            f"p = load_policies({str(models)!r}, image_size_px={SIZE})\n"
            "print(p['goal'].rudder([0.1, 5.0, 0.0]))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert abs(float(r.stdout.strip())) <= RUDDER_LIMIT_RAD


def test_error_carries_path_and_problem(models):
    e = expect_error(lambda: P.load_policy(models / "nope.onnx", "goal", verify_manifest=False), "nope.onnx")
    assert e.path == models / "nope.onnx" and "missing" in e.problem


@pytest.mark.parametrize("shares, sense", [
    ([0.0], "cw"), ([0.05, 0.1], "cw"), ([0.95], "ccw"), ([0.9, 1.0], "ccw"),
    ([0.5], None), ([0.05, 0.95], None), ([], None), ([float("nan")], None), (["0.0"], None),
])
def test_the_circle_policys_own_sense_is_the_one_it_flew_in_nine_of_ten_evaluated_successes(shares, sense):
    from runtime.policy import evaluated_orbit_sense
    rows = [{"controller": "ppo", "metrics": {"ccw_fraction_of_successes": x}} for x in shares]
    rows.append({"controller": "los", "metrics": {"ccw_fraction_of_successes": 0.99}})   # a baseline: not the policy
    assert evaluated_orbit_sense({"modules": {"circle": {"evaluation": {"results": rows}}}}) == sense


def test_no_manifest_or_no_circle_evaluation_means_the_sense_is_unknown():
    from runtime.policy import evaluated_orbit_sense
    assert evaluated_orbit_sense(None) is None
    assert evaluated_orbit_sense({"modules": {"circle": {"sha256": "x"}}}) is None
    assert evaluated_orbit_sense({"modules": {}}) is None
