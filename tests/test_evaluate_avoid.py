"""Avoidance evaluation: COLREGs bookkeeping by hand, and the CLI end to end on an untrained policy."""

import json
import math

import numpy as np
import pytest
import torch

from training import evaluate as E
from training.evaluate import avoid as EA
from training.evaluate.plots import plot_collision_rudders
from training import ppo


def record(encounter, devs_deg, collision=False):
    return EA.finish_record({"encounter": encounter, "heading_dev": [math.radians(d) for d in devs_deg],
                             "lateral": [0.0] * len(devs_deg), "clearance": [3.0, 2.0, 2.5][:len(devs_deg)] or [2.0],
                             "track": [[0, 0]], "obstacle": [[0, 9]], "success": not collision,
                             "collision": collision, "truncated": False, "steps": 50})


def test_compliance_rules_by_hand():
    r = record("head_on", [0, -5, -25])                 # turned 25° to starboard, never to port
    assert r["starboard_manoeuvre"] and r["colregs_compliant"] and abs(r["max_starboard_deg"] - 25) < 1e-9
    r = record("right_crossing", [0, 8, -30])           # swung 8° to port first: not a starboard manoeuvre
    assert not r["starboard_manoeuvre"] and not r["colregs_compliant"]
    r = record("head_on", [0, -5, -8])                  # never more than 10° to starboard
    assert not r["starboard_manoeuvre"]
    r = record("left_crossing", [0, 4, -9])             # stood on within ±10°
    assert r["stood_on"] and r["colregs_compliant"]
    r = record("left_crossing", [0, -30])
    assert not r["colregs_compliant"]
    assert record("overtaking", [0, 40])["colregs_compliant"]
    assert not record("overtaking", [0, 40], collision=True)["colregs_compliant"]
    assert record("head_on", [0, -20])["min_clearance_m"] == 2.0


def test_round_turns_keep_their_side():
    """Samples given wrapped to [-180°, 180°): a starboard round turn past 180° is still a
    starboard manoeuvre, a port loop through 180° still a port turn."""
    r = record("head_on", [0, -60, -120, -175, 175, 120, 60])      # 300° to starboard
    assert r["starboard_manoeuvre"] and r["round_turn"] and abs(r["max_starboard_deg"] - 300) < 1e-9
    r = record("head_on", [0, 60, 120, 175, -175, -120, -60])      # 300° to port
    assert not r["starboard_manoeuvre"] and r["round_turn"] and abs(r["max_port_deg"] - 300) < 1e-9
    assert not record("head_on", [0, -60, -120])["round_turn"]


def test_summary_rates():
    recs = [record("head_on", [0, -20]), record("head_on", [0, 20], collision=True), record("overtaking", [0])]
    s = EA.summarise(recs)
    assert s["collision_rate"] == 1 / 3
    assert s["per_encounter"]["head_on"]["starboard_manoeuvre_rate"] == 0.5
    assert s["per_encounter"]["left_crossing"]["episodes"] == 0


def test_cli_avoid_end_to_end(tmp_path):
    cfg = ppo.PPOConfig.for_task("avoid", total_steps=0, image_size_px=32)
    model = ppo.make_model(cfg, {"motion": np.zeros((1, 6), np.float32)})
    path = tmp_path / "avoid" / "checkpoint.pt"
    path.parent.mkdir()
    ppo.save_checkpoint(path, cfg, model, torch.optim.Adam(model.parameters()), ppo.RunningMeanStd((6,)),
                        ppo.RunningMeanStd(), 99, 1)
    out = tmp_path / "eval"
    code = E.main(["avoid", "--checkpoint", str(path), "--episodes", "8", "--json", str(out / "r.json"),
                   "--out", str(out), "--quiet"])
    assert code == 0
    res = json.loads((out / "r.json").read_text())
    recs = res["results"] if "results" in res else res["records"]
    kinds = sorted({r["scenario"] for r in recs})
    assert kinds == ["head_on", "left_crossing", "overtaking", "random", "right_crossing"]
    assert (out / "fig20_avoid.png").stat().st_size > 10_000
    assert (out / "avoid_time_to_contact.png").stat().st_size > 10_000
    rand = [r for r in recs if r["scenario"] == "random"]
    assert [r["controller"] for r in rand] == ["ppo", "scripted"]
    # the baseline plays the same encounters on the same hulls
    assert [e["hull"] for e in rand[0]["episodes"]] == [e["hull"] for e in rand[1]["episodes"]]
    assert [e["encounter"] for e in rand[0]["episodes"]] == [e["encounter"] for e in rand[1]["episodes"]]


def test_scripted_turn_goes_hard_to_starboard_then_holds_90_degrees():
    from sitl import vessel as V
    from training import avoid_env as A

    env = A.AvoidVecEnv(1, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.place(0, A.HEAD_ON, (0.0, 9.5), -math.pi / 2, 0.0, 0.75)   # moored ahead: the turn clears it
    baseline = EA.ScriptedStarboardTurn(env)
    obs = env.observe_after_place([0])
    first = baseline.act(obs)
    assert first[0] == -V.RUDDER_LIMIT_RAD                            # full starboard (− is starboard)
    for _ in range(60):
        obs, _, te, tr, info = env.step(baseline.act(obs))
        if te[0] or tr[0]:
            break
        change = info["heading_change_rad"][0]
    assert info["success"][0] or abs(math.degrees(change) + 90) < 5   # cleared, or holding 90° to starboard
    assert math.degrees(change) < -60


def test_policy_action_mode_is_the_beta_mode(tmp_path):
    """``--policy-action mode`` reaches the avoidance policy: its rudder is (α−1)/(α+β−2) mapped
    to ±π/2, computed here from the network's raw outputs; the mean is α/(α+β)."""
    cfg = ppo.PPOConfig.for_task("avoid", total_steps=0, image_size_px=32)
    torch.manual_seed(3)
    model = ppo.make_model(cfg, {"motion": np.zeros((1, 6), np.float32)})
    with torch.no_grad():
        model.actor.out.bias.copy_(torch.tensor([2.0, 0.3]))     # α ≈ 3.1, β ≈ 1.9: mode and mean apart
    path = tmp_path / "avoid.pt"
    ppo.save_checkpoint(path, cfg, model, torch.optim.Adam(model.parameters()), ppo.RunningMeanStd((6,)),
                        ppo.RunningMeanStd(), 99, 1)
    rng = np.random.default_rng(0)
    obs = {"radar_image": rng.integers(0, 255, (4, 1, 32, 32), dtype=np.uint8),
           "motion": rng.normal(size=(4, 6)).astype(np.float32)}
    mode = EA.AvoidPolicy(path, "mode").act(obs)
    mean = EA.AvoidPolicy(path, "mean").act(obs)
    loaded = EA.AvoidPolicy(path).model
    with torch.no_grad():
        f, m = loaded._features(torch.as_tensor(obs["radar_image"]), torch.as_tensor(obs["motion"]))
        raw = loaded.actor(f, m).numpy().astype(float)
    a, b = 1.001 + np.log1p(np.exp(raw[:, 0])), 1.001 + np.log1p(np.exp(raw[:, 1]))
    np.testing.assert_allclose(mode, ((a - 1) / (a + b - 2) * 2 - 1) * math.pi / 2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mean, (a / (a + b) * 2 - 1) * math.pi / 2, rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(mode - mean) > 0.05)
    with pytest.raises(ValueError, match="mode' or 'mean"):
        EA.AvoidPolicy(path, "median")


def test_collision_rudder_figure_pairs_each_collision_with_the_scripted_turn(tmp_path):
    def ep(collision, rudder_deg):
        return {"collision": collision, "success": not collision, "encounter": "head_on",
                "rudder": [math.radians(d) for d in rudder_deg],
                "hull": {"rudder_gain_per_m": 0.3, "yaw_time_constant_s": 1.2}}
    policy = [ep(False, [-80] * 20), ep(True, [-80] * 10 + [40] * 3), ep(True, [-70] * 8)]
    scripted = [ep(False, [-90] * 20), ep(False, [-90] * 15), ep(True, [-90] * 8)]
    path = plot_collision_rudders(policy, scripted, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 10_000 and path.endswith("c.png")


def test_a_rerun_keeps_the_earlier_default_results_file(tmp_path, monkeypatch, capsys):
    cfg = ppo.PPOConfig.for_task("avoid", total_steps=0, image_size_px=16)
    model = ppo.make_model(cfg, {"motion": np.zeros((1, 6), np.float32)})
    path = tmp_path / "checkpoint.pt"
    ppo.save_checkpoint(path, cfg, model, torch.optim.Adam(model.parameters()), ppo.RunningMeanStd((6,)),
                        ppo.RunningMeanStd(), 1, 1)
    monkeypatch.chdir(tmp_path)
    args = ["avoid", "--checkpoint", str(path), "--episodes", "2", "--random-only", "--no-figures", "--quiet"]
    assert E.main([*args, "--seed", "1"]) == 0
    first = (tmp_path / E.DEFAULT_RESULTS).read_bytes()
    assert E.main([*args, "--seed", "2", "--json", str(E.DEFAULT_RESULTS)]) == 0      # named, as in the docs
    kept = [p for p in (tmp_path / E.DEFAULT_RESULTS).parent.glob("results.*.json")]
    assert len(kept) == 1 and kept[0].read_bytes() == first
    assert json.loads((tmp_path / E.DEFAULT_RESULTS).read_text())["seed"] == 2
    assert f"kept the earlier {E.DEFAULT_RESULTS} as" in capsys.readouterr().err
    explicit = tmp_path / "mine.json"                       # a named file is the user's to overwrite
    assert E.main([*args, "--json", str(explicit)]) == 0 and E.main([*args, "--json", str(explicit)]) == 0
    assert not list(tmp_path.glob("mine.*.json"))


def test_collisions_binned_by_time_to_contact():
    recs = [dict(record("head_on", [0, -20], collision=c), time_to_contact_s=t)
            for t, c in ((1.5, True), (1.9, False), (2.0, True), (2.5, True), (3.9, False), (math.inf, False))]
    bins = EA.collision_by_time_to_contact(recs)
    assert [(b["from_s"], b["episodes"], b["collisions"]) for b in bins] == [
        (0.0, 2, 1), (2.0, 2, 2), (3.0, 1, 0), (4.0, 0, 0), (6.0, 1, 0)]     # 2.0 s falls in [2, 3); inf in the last
    assert bins[0]["collision_rate"] == 0.5 and math.isnan(bins[3]["collision_rate"])
    summary = EA.summarise(recs)["collision_by_time_to_contact"]
    assert [(b["episodes"], b["collisions"]) for b in summary] == [(b["episodes"], b["collisions"]) for b in bins]
