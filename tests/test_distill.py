"""usv-distill: the teacher's labels, the loss, that fitting moves the student towards the
labels, and a small run end to end (tiny 16 px checkpoints, a few dozen encounters)."""

import csv
import math

import numpy as np
import pytest
import torch

from test_avoid_family import head_on_env
from test_select_snapshot import eval_rate, make_checkpoint
from runtime.conventions import wrap_angle
from sitl import vessel as V
from training import distill as D
from training.evaluate import avoid as EA
from training import networks as N
from training.ppo import load_policy


def test_teacher_labels_are_the_policy_until_the_guard_fires_then_full_starboard(tmp_path):
    """Head-on at 3 m/s closing from 8.75 m (tests/test_avoid_family): a 2 s guard fires on the
    fourth scan. Before it, the label is the network's own mean rudder; from it on, with the own
    ship still near its course, full starboard (−π/2)."""
    model, _, _ = load_policy(make_checkpoint(tmp_path / "t.pt", "avoid", 10, 0, image_size_px=64))
    env, obs = head_on_env(2)
    given = D._Given()
    guard = EA.RadarContactGuard(env, given, 2.0)
    labels, latched, own = [], [], []
    for _ in range(5):
        rudder, lat, alpha, beta, value = D.teacher_frames(model, guard, given, obs)
        with torch.no_grad():
            own.append(model.deterministic_rudder(torch.as_tensor(obs["radar_image"]),
                                                  torch.as_tensor(obs["motion"]))[:, 0].numpy())
        assert np.all(alpha > 1) and np.all(beta > 1) and value.shape == (2,)
        labels.append(rudder.copy())
        latched.append(lat[0])
        obs, *_ = env.step(rudder)
    assert latched == [False, False, False, True, True]
    for k in range(3):
        np.testing.assert_allclose(labels[k], own[k], atol=1e-6)
    np.testing.assert_allclose(labels[3], -V.RUDDER_LIMIT_RAD)
    np.testing.assert_allclose(labels[4], -V.RUDDER_LIMIT_RAD)


def _batch(model, n=32, seed=0):
    """Random frames, with the model's own α, β and value as the teacher's."""
    g = torch.Generator().manual_seed(seed)
    image = torch.randint(0, 256, (n, 1, 16, 16), generator=g, dtype=torch.uint8)
    motion = torch.randn(n, 6, generator=g)
    with torch.no_grad():
        value, dist = model.value_and_distribution({"radar_image": image, "motion": motion})
    return {"radar_image": image, "motion": motion, "alpha": dist.concentration1, "beta": dist.concentration0,
            "value": value, "latched": torch.arange(n) % 2 == 0,
            "target_rudder": (torch.rand(n, generator=g) * 2 - 1) * V.RUDDER_LIMIT_RAD}


def test_loss_against_a_hand_computation(tmp_path):
    """With the teacher's α, β and value set to the student's own, the KL and critic terms are
    0, and the total is the weighted mean squared error of the Beta mean, computed here from
    the exported rudder: unit = (δ/(π/2) + 1)/2."""
    model, _, _ = load_policy(make_checkpoint(tmp_path / "t.pt", "avoid", 10, 0))
    b = _batch(model)
    cfg = D.DistillConfig(guard_weight=3.0, kl_coef=0.5, value_coef=0.5)
    with torch.no_grad():
        total, parts = D.distillation_loss(model, b, cfg, value_var=2.0)
        rudder = model.deterministic_rudder(b["radar_image"], b["motion"])[:, 0]
    unit = (rudder / (math.pi / 2) + 1) / 2
    target = (b["target_rudder"] / (math.pi / 2) + 1) / 2
    weight = torch.where(b["latched"], 3.0, 1.0)
    expected = float((weight * (unit - target) ** 2).mean())
    assert parts["kl"] == pytest.approx(0.0, abs=1e-6)
    assert parts["value_loss"] == pytest.approx(0.0, abs=1e-9)
    assert float(total) == pytest.approx(expected, rel=1e-5)
    # moving the teacher's values by 1 costs value_coef · 1 / Var
    b["value"] = b["value"] + 1.0
    with torch.no_grad():
        total2, parts2 = D.distillation_loss(model, b, cfg, value_var=2.0)
    assert parts2["value_loss"] == pytest.approx(0.5, rel=1e-5)
    assert float(total2) == pytest.approx(expected + 0.5 * 0.5, rel=1e-5)
    # a teacher twice as concentrated in α: the KL term is kl_coef · mean over the frames the guard
    # has not taken over, KL(Beta(2α, β) ‖ Beta(α, β)) written out with log-gamma and digamma
    b["value"] = b["value"] - 1.0
    a_t, b_t = 2 * b["alpha"], b["beta"]
    b["alpha"] = a_t
    with torch.no_grad():
        total3, parts3 = D.distillation_loss(model, b, cfg, value_var=2.0)
        dist = model.distribution({"radar_image": b["radar_image"], "motion": b["motion"]})
    a_s, b_s = dist.concentration1, dist.concentration0
    lg, dg = torch.lgamma, torch.digamma
    kl = (lg(a_t + b_t) - lg(a_t) - lg(b_t) - lg(a_s + b_s) + lg(a_s) + lg(b_s)
          + (a_t - a_s) * (dg(a_t) - dg(a_t + b_t)) + (b_t - b_s) * (dg(b_t) - dg(a_t + b_t)))
    free = (~b["latched"]).float()
    assert float(kl.min()) > 0
    assert parts3["kl"] == pytest.approx(float((free * kl).mean()), rel=1e-4)
    assert float(total3) == pytest.approx(expected + 0.5 * float((free * kl).mean()), rel=1e-4)


def test_fit_moves_the_students_rudder_to_the_labels(tmp_path):
    """Frames labelled full starboard on the latched half: after fitting, the student's rudder
    there is much nearer −π/2 than before; the critic stays near the teacher's values."""
    model, _, _ = load_policy(make_checkpoint(tmp_path / "t.pt", "avoid", 10, 0))
    b = _batch(model, n=64)
    b["target_rudder"] = torch.where(b["latched"], torch.tensor(-V.RUDDER_LIMIT_RAD), b["target_rudder"])
    data = {k: v.numpy() for k, v in b.items()}
    with torch.no_grad():
        before = model.deterministic_rudder(b["radar_image"], b["motion"])[:, 0]
    cfg = D.DistillConfig(epochs=60, minibatch_size=32, learning_rate=1e-3)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    D.fit(model, opt, data, cfg, np.random.default_rng(0), progress=False)
    with torch.no_grad():
        after = model.deterministic_rudder(b["radar_image"], b["motion"])[:, 0]
        value = model.value({"radar_image": b["radar_image"], "motion": b["motion"]})
    lat = b["latched"]
    err_before = float((before[lat] + V.RUDDER_LIMIT_RAD).abs().mean())
    err_after = float((after[lat] + V.RUDDER_LIMIT_RAD).abs().mean())
    assert err_before > 1.0                      # an untrained actor sits near amidships
    assert err_after < 0.5 * err_before
    assert float((value - b["value"]).abs().max()) < 0.1      # untrained values are O(1); without the term: ~0.9


def test_a_small_run_end_to_end(tmp_path):
    teacher = make_checkpoint(tmp_path / "teacher.pt", "avoid", 1000, 0)
    cfg = D.DistillConfig(teacher=str(teacher), iterations=2, episodes_per_iteration=12, slots=6, epochs=1,
                          val_episodes=8, val_seed=5)
    out = tmp_path / "run"
    last = D.distill(cfg, out, progress=False, log=lambda s: None)
    with open(out / "distill.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["flown"] for r in rows] == ["teacher", "student"]
    # the step count: the teacher's 1000 plus every env step flown (slots per step)
    ckpt = torch.load(last, weights_only=False)
    assert ckpt["global_step"] == int(rows[-1]["global_step"])
    assert ckpt["global_step"] > 1000 and (ckpt["global_step"] - 1000) % 6 == 0
    frames = [int(r["frames"]) for r in rows]
    assert int(rows[-1]["aggregate_frames"]) == sum(frames)
    assert sum(frames) == (ckpt["global_step"] - 1000)       # one frame per slot per step flown
    assert ckpt["extra"]["distillation"]["teacher"] == str(teacher)
    assert len(ckpt["extra"]["distillation"]["iterations"]) == 2
    assert (out / "distill.png").stat().st_size > 0
    # the student's validation figure is what the usv-eval CLI reports on that batch
    rate = eval_rate("avoid", last, 5, 8, tmp_path, "collision_rate")
    assert round(rate * 8) == int(rows[-1]["val_collisions"])
    for name in (f"checkpoint_{r['global_step']}.pt" for r in rows):
        assert (out / name).is_file()
    assert last.read_bytes() == (out / f"checkpoint_{rows[-1]['global_step']}.pt").read_bytes()
    assert ckpt["extra"]["distillation"]["teacher_val_collisions"] == round(
        eval_rate("avoid", teacher, 5, 8, tmp_path, "collision_rate") * 8)
    # the export keeps the teacher's usv-train command and adds how the student was made
    from export import to_onnx as X
    rec = X.export_policy(last, tmp_path / "avoid.onnx", parity_samples=20)
    assert rec["training_command"].startswith("usv-train avoid")
    assert rec["distillation"]["command"] == D.command(cfg, out)
    assert rec["distillation"]["teacher"] == str(teacher)
    assert rec["training_steps"] == ckpt["global_step"]
    plain = X.export_policy(teacher, tmp_path / "teacher.onnx", parity_samples=20)
    assert "distillation" not in plain


def test_scored_encounters_are_each_slots_first_ones(tmp_path):
    """With as many slots as encounters, the flown teacher's collisions are those of each slot's
    first encounter: usv-eval's episode loop (run_encounters), flying policy + guard on an env
    seeded with the same seeds, gives the same count."""
    from sitl.vessel import VesselRandomisation
    from training import avoid_env as A

    path = make_checkpoint(tmp_path / "t.pt", "avoid", 10, 3)
    model, _, _ = load_policy(path)
    cfg = D.DistillConfig(teacher=str(path), episodes_per_iteration=40, slots=40, trigger_s=3.0)
    data, outcome = D.collect(model, model, cfg, 16, 0, fly_teacher=True, progress=False)
    env = A.AvoidVecEnv(40, seed=np.random.SeedSequence([cfg.seed, 7919, 0]).spawn(40),
                        randomisation=VesselRandomisation(), image_size_px=16)
    obs, _ = env.reset()
    eps = EA.run_encounters(env, EA.RadarContactGuard(env, EA.AvoidPolicy(path), 3.0), obs)
    assert outcome["episodes"] == 40
    assert outcome["collisions"] == sum(e["collision"] for e in eps)
    assert 0 < outcome["collisions"] < 40           # an untrained policy: some, not all


def test_student_iterations_fly_the_student(tmp_path):
    """A student whose rudder sits near full port (actor bias) drives the own ship's heading far
    to port of the reference when it is flown; the teacher's frames of the same encounters
    (guard turns to starboard only) never get there."""
    path = make_checkpoint(tmp_path / "t.pt", "avoid", 10, 0)
    teacher, _, _ = load_policy(path)
    student, _, _ = load_policy(path)
    with torch.no_grad():
        student.actor.out.bias.copy_(torch.tensor([8.0, -8.0]))      # α ≫ β: Beta mean → 1, full port
    cfg = D.DistillConfig(teacher=str(path), episodes_per_iteration=8, slots=8)
    flown_student, _ = D.collect(teacher, student, cfg, 16, 1, fly_teacher=False, progress=False)
    flown_teacher, _ = D.collect(teacher, student, cfg, 16, 1, fly_teacher=True, progress=False)
    def heading_port(d):       # ψ' − π/2: the heading's deviation from the reference, + to port
        return float(np.max(wrap_angle(d["motion"][:, 2] - math.pi / 2)))

    assert heading_port(flown_student) > 1.0
    assert heading_port(flown_teacher) < 0.5
    # the labels are the teacher's in both
    assert np.all(flown_student["target_rudder"] <= V.RUDDER_LIMIT_RAD)


def test_bad_inputs_are_refused(tmp_path, capsys):
    assert D.main(["--teacher", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    nav = make_checkpoint(tmp_path / "circle.pt", "circle", 10, 0)
    assert D.main(["--teacher", str(nav), "--out", str(tmp_path / "o")]) == 2
    assert "not 'avoid'" in capsys.readouterr().err
    avoid = make_checkpoint(tmp_path / "a.pt", "avoid", 10, 0)
    assert D.main(["--teacher", str(avoid), "--out", str(tmp_path / "o2"), "--trigger", "0"]) == 2
    assert "trigger_s" in capsys.readouterr().err
    bad = tmp_path / "junk.pt"
    bad.write_bytes(b"not a checkpoint")
    assert D.main(["--teacher", str(bad), "--out", str(tmp_path / "o4")]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    assert D.main(["--teacher", str(avoid), "--out", str(tmp_path / "o5"), "--val-episodes", "0"]) == 2
    assert "val_episodes must be at least 1" in capsys.readouterr().err
    assert D.main(["--teacher", str(avoid), "--out", str(tmp_path / "o6"), "--episodes", "10", "--slots", "4"]) == 2
    assert "multiple of the slots" in capsys.readouterr().err
    student = tmp_path / "student.pt"
    ck = torch.load(avoid, weights_only=False)
    ck["extra"] = {"distillation": {"command": "usv-distill ..."}}
    torch.save(ck, student)
    assert D.main(["--teacher", str(student), "--out", str(tmp_path / "o7")]) == 2
    assert "already a distilled student" in capsys.readouterr().err
    (tmp_path / "o3").mkdir()
    (tmp_path / "o3" / "checkpoint.pt").write_bytes(b"x")
    assert D.main(["--teacher", str(avoid), "--out", str(tmp_path / "o3")]) == 2
    assert "already holds" in capsys.readouterr().err


def test_the_recorded_command_reproduces_the_config(tmp_path):
    """The command stored in the checkpoint parses back to the same configuration."""
    import dataclasses
    import shlex

    cfg = D.DistillConfig(teacher="my runs/t.pt", trigger_s=2.5, iterations=3, episodes_per_iteration=500,
                          slots=125, epochs=2, minibatch_size=128, learning_rate=1.23456789e-4, guard_weight=2.0,
                          kl_coef=0.0, value_coef=0.25, seed=9, val_seed=101, val_episodes=300, torch_threads=2)
    line = D.command(cfg, tmp_path / "o")
    args = D.build_parser().parse_args(shlex.split(line)[1:])
    assert dataclasses.asdict(D.config_from_args(args)) == dataclasses.asdict(cfg)
    assert str(args.out) == str(tmp_path / "o")
    # every field differs from its default above, so every flag was exercised
    default = dataclasses.asdict(D.DistillConfig())
    assert all(v != default[k] for k, v in dataclasses.asdict(cfg).items())
    assert shlex.split(D.command(D.DistillConfig(teacher="t.pt"), tmp_path / "o"))[5:] == []     # defaults: no flags


def test_usv_eval_avoid_records_the_checkpoint_hash_the_manifest_compares(tmp_path):
    """usv-eval avoid writes the checkpoint's sha256 (hashlib here), so an export given that
    results file can say the evaluated checkpoint is the exported one."""
    import hashlib
    import json

    from export import to_onnx as X
    from training import evaluate as E

    ckpt = make_checkpoint(tmp_path / "avoid" / "checkpoint.pt", "avoid", 10, 0)
    res = tmp_path / "r.json"
    assert E.main(["avoid", "--checkpoint", str(ckpt), "--episodes", "4", "--random-only", "--no-figures",
                   "--quiet", "--json", str(res)]) == 0
    recorded = json.loads(res.read_text())["checkpoints"]["avoid"]["sha256"]
    assert recorded == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    rec = X.export_policy(ckpt, tmp_path / "models" / "avoid.onnx", parity_samples=10)
    manifest = json.loads(X.write_manifest(tmp_path / "models", [rec], eval_json=res).read_text())
    assert manifest["modules"]["avoid"]["evaluation"]["checkpoint_matches"] is True
