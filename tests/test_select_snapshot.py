"""usv-select: snapshot scores agree with usv-eval on the same batch, are cached, and pick the best."""

import csv
import json

import numpy as np
import pytest
import torch

from training import evaluate as E
from training import ppo
from training import select_snapshot as S


def test_wilson_interval_against_hand_values():
    # p̂ = 0.02, n = 100: centre (0.02 + 1.96²/200)/(1 + 1.96²/100) = 0.037757,
    # half-width 1.96/1.038416 · sqrt(0.02·0.98/100 + 1.96²/40000) = 0.032256
    lo, hi = S.wilson_interval(2, 100)
    assert lo == pytest.approx(0.037757 - 0.032256, abs=2e-6) and hi == pytest.approx(0.037757 + 0.032256, abs=2e-6)
    assert S.wilson_interval(0, 50)[0] == 0.0 and S.wilson_interval(50, 50)[1] == 1.0
    lo, hi = S.wilson_interval(500, 1000)
    # p̂ = 0.5, n = 1000: symmetric, half-width 1.96/1.0038416 · sqrt(0.00025 + 1.96²/4e6) = 0.030931
    assert lo == pytest.approx(1 - hi) and (hi - lo) / 2 == pytest.approx(0.030931, abs=2e-6)


def make_checkpoint(path, task, step, torch_seed, image_size_px=16):
    torch.manual_seed(torch_seed)
    cfg = ppo.PPOConfig.for_task(task, total_steps=0, image_size_px=image_size_px)
    obs = {"motion": np.zeros((1, 6), np.float32)} if task == "avoid" else {"obs": np.zeros((1, 4), np.float32)}
    model = ppo.make_model(cfg, obs)
    path.parent.mkdir(parents=True, exist_ok=True)
    vec = 6 if task == "avoid" else 4
    ppo.save_checkpoint(path, cfg, model, torch.optim.Adam(model.parameters()), ppo.RunningMeanStd((vec,)),
                        ppo.RunningMeanStd(), step, 1)
    return path


def eval_rate(task, ckpt, seed, episodes, tmp_path, key):
    out = tmp_path / f"eval_{ckpt.stem}_{seed}"
    assert E.main([task, "--checkpoint", str(ckpt), "--episodes", str(episodes), "--seed", str(seed),
                   "--random-only", "--no-figures", "--quiet", "--json", str(out / "r.json")]) == 0
    res = json.loads((out / "r.json").read_text())
    recs = res["results"] if "results" in res else res["records"]
    return next(r for r in recs if r["controller"] == "ppo")["metrics"][key]


def test_avoid_scores_match_usv_eval_and_are_cached(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    a = make_checkpoint(run / "checkpoint_100.pt", "avoid", 100, 0)
    b = make_checkpoint(run / "checkpoint_200.pt", "avoid", 200, 1)
    (run / "checkpoint.pt").write_bytes(b.read_bytes())       # the latest repeats the last snapshot
    out = tmp_path / "select"
    args = ["--seeds", "3", "4", "3", "--episodes", "12", "--out", str(out)]      # seed 3 given twice: once
    assert S.main([str(run), *args]) == 0
    printed = capsys.readouterr().out
    with open(out / "snapshot_scores.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["checkpoint"], r["seed"]) for r in rows) == [
        (str(a.resolve()), "3"), (str(a.resolve()), "4"), (str(b.resolve()), "3"), (str(b.resolve()), "4")]
    # the second implementation: usv-eval's own avoid evaluator on the same seeds
    for ckpt in (a, b):
        for seed in (3, 4):
            row = next(r for r in rows if r["checkpoint"] == str(ckpt.resolve()) and r["seed"] == str(seed))
            assert int(row["collisions"]) / 12 == pytest.approx(eval_rate("avoid", ckpt, seed, 12, tmp_path,
                                                                         "collision_rate"))
    scores = {r["checkpoint"]: 0 for r in rows}
    for r in rows:
        scores[r["checkpoint"]] += 12 - int(r["collisions"])
    best = max(scores, key=lambda k: (scores[k], k))
    assert f"best: {best}" in printed and (out / "snapshot_scores.png").stat().st_size > 5000

    calls = []
    real = S.score_batch
    monkeypatch.setattr(S, "score_batch", lambda *a, **kw: calls.append(a[1].name) or real(*a, **kw))
    assert S.main([str(run), *args]) == 0
    assert calls == []                                               # all cached
    # another run with a snapshot of the same name and step is scored on its own
    other = make_checkpoint(tmp_path / "run2" / "checkpoint_200.pt", "avoid", 200, 5)
    assert S.main([str(run), str(other), *args]) == 0
    assert calls == ["checkpoint_200.pt", "checkpoint_200.pt"]       # run2's, on seeds 3 and 4
    assert "run2/checkpoint_200.pt" in capsys.readouterr().out
    # a file rewritten in place is scored again
    make_checkpoint(a, "avoid", 100, 7)
    calls.clear()
    assert S.main([str(a), *args]) == 0
    assert calls == ["checkpoint_100.pt", "checkpoint_100.pt"]


def test_circle_scores_match_usv_eval(tmp_path):
    ckpt = make_checkpoint(tmp_path / "run" / "checkpoint_50.pt", "circle", 50, 2)
    task, rows = S.score_snapshots([ckpt], [7], 10, 0.75, tmp_path / "scores.csv", log=lambda m: None)
    assert task == "circle" and len(rows) == 1
    assert rows[0]["success_rate"] == pytest.approx(eval_rate("circle", ckpt, 7, 10, tmp_path, "success_rate"))


def test_bad_input_is_refused_clearly(tmp_path, capsys):
    assert S.main([str(tmp_path / "nowhere")]) == 2
    assert "no checkpoint or run folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert S.main([str(tmp_path / "empty")]) == 2
    assert "no checkpoint*.pt" in capsys.readouterr().err
    a = make_checkpoint(tmp_path / "x" / "checkpoint_1.pt", "avoid", 1, 0)
    c = make_checkpoint(tmp_path / "x" / "checkpoint_2.pt", "circle", 2, 0)
    assert S.main([str(a), str(c), "--episodes", "2", "--seeds", "0", "--out", str(tmp_path / "s")]) == 2
    assert "holds a 'circle' policy" in capsys.readouterr().err
    junk = tmp_path / "x" / "checkpoint_3.pt"
    junk.write_bytes(b"not a checkpoint")
    assert S.main([str(junk), "--out", str(tmp_path / "s")]) == 2
    assert "is not a usv-train checkpoint" in capsys.readouterr().err
