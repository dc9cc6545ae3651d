"""Evaluation harness: metric functions, batched first-episode bookkeeping, the CLI end to end."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from runtime import constants as C
from sitl import vessel as V
from training import evaluate as E
from training.nav_env import NavVecEnv


# ----------------------------------------------------------------------------- metrics
def test_steady_window_starts_after_the_band_and_a_quarter_lap():
    d_e = np.array([3.0, 1.0, 0.4, 0.1, 0.2, -0.1, 0.3, 0.8, 0.2])
    theta = np.array([0.0, 0.0, 0.0, 0.5, 1.0, 1.6, 2.2, 0.0, 0.1])
    mask = E.steady_orbit_mask(d_e, theta)
    np.testing.assert_array_equal(mask, [False] * 5 + [True] * 4)   # from |θ| ≥ π/2 to the end, excursions included
    assert not E.steady_orbit_mask(np.full(5, 0.6), np.full(5, 3.0)).any()  # never within D_t
    assert not E.steady_orbit_mask(np.zeros(5), np.full(5, 1.0)).any()      # never a quarter lap
    # clockwise orbits count alike
    np.testing.assert_array_equal(E.steady_orbit_mask(d_e, -theta), mask)


def test_cross_track_of_a_synthetic_orbit_at_known_offsets():
    # a boat on a circle 0.3 m outside a 5 m orbit: RMS = max = 0.3
    phi = np.linspace(0, 2 * math.pi, 200)
    xy = np.stack([5.3 * np.cos(phi), 5.3 * np.sin(phi)], axis=1)
    d_e = np.hypot(*xy.T) - 5.0
    rms, mx = E.cross_track_stats(d_e)
    assert rms == pytest.approx(0.3) and mx == pytest.approx(0.3)
    # offsets 0.1, −0.2, 0.2, −0.1 → RMS √(0.1/4), max 0.2; the mask selects
    rms, mx = E.cross_track_stats([9.0, 0.1, -0.2, 0.2, -0.1], [False, True, True, True, True])
    assert rms == pytest.approx(math.sqrt(0.025)) and mx == pytest.approx(0.2)
    assert all(math.isnan(v) for v in E.cross_track_stats([1.0, 2.0], [False, False]))


def test_moving_average_by_hand():
    np.testing.assert_allclose(E.moving_average([1, 2, 3, 4, 5], 3), [1.5, 2, 3, 4, 4.5])
    with pytest.raises(ValueError):
        E.moving_average([1, 2, 3], 2)


def test_yaw_oscillation():
    t = np.arange(1000) * 0.2
    assert E.yaw_oscillation_rms(np.full(1000, 0.4)) == pytest.approx(0.0, abs=1e-12)   # a steady turn
    ripple = 0.4 + 0.1 * np.sin(2 * math.pi * t / 0.8)           # 0.8-s ripple, amplitude 0.1 rad/s
    assert E.yaw_oscillation_rms(ripple) == pytest.approx(0.1 / math.sqrt(2), rel=0.1)
    slow = 0.4 + 0.1 * np.sin(2 * math.pi * t / 60.0)            # a slow drift is not an oscillation
    assert E.yaw_oscillation_rms(slow) < 0.01
    assert math.isnan(E.yaw_oscillation_rms(np.zeros(10)))      # shorter than the 2-s window


def test_summary_by_hand():
    eps = [{"success": True, "collision": False, "truncated": False, "time_s": t, "min_dist_m": 4.0 + t / 100,
            "steady_samples": 10, "cross_track_rms_m": 0.1 * t / 10, "cross_track_max_m": 0.3,
            "yaw_osc_rps": 0.01, "direction": "ccw"} for t in (10.0, 20.0, 30.0)]
    eps.append({"success": False, "collision": True, "truncated": False, "time_s": 5.0, "min_dist_m": 0.7,
                "steady_samples": 0, "cross_track_rms_m": math.nan, "cross_track_max_m": math.nan,
                "yaw_osc_rps": math.nan, "direction": None})
    s = E.summarise(eps, "circle")
    assert (s["success_rate"], s["collision_rate"], s["truncation_rate"]) == (0.75, 0.25, 0.0)
    assert s["time_s"]["median"] == 20.0 and s["time_s"]["n"] == 3          # successes only
    assert s["n_steady"] == 3 and s["cross_track_rms_m"]["median"] == pytest.approx(0.2)
    assert s["min_dist_m"]["min"] == 0.7
    assert s["ccw_fraction_of_successes"] == 1.0


# ----------------------------------------------------------------------------- rollouts
class Straight:
    name = "straight"

    def reset(self, env):
        pass

    def act(self, env):
        return np.zeros(env.n_envs)


def test_each_episode_counts_up_to_its_first_end_only():
    env = NavVecEnv("goal", 3, seed=0, randomisation=V.NO_RANDOMISATION, max_steps=30)
    env.reset()
    env.set_state(0, V.make_state(0.0, 0.0, 0.0, 2.0, n=1)[0], (0.6, 0.0))   # reaches the goal in one step
    ro = E.run_episodes(env, Straight())
    assert ro.steps[0] == 1 and ro.success[0] and not ro.truncated[0]
    assert list(ro.steps[1:]) == [30, 30] and ro.truncated[1:].all() and not ro.success[1:].any()
    assert np.isnan(ro.state[2:, 0]).all()                                   # the restarted episode is not recorded
    ep = ro.episode(0)
    assert len(ep["x"]) == 2 and ep["dist"][-1] < C.GOAL_TOLERANCE_M
    # the recorded track is the vessel model's, including the final state before the auto-reset
    np.testing.assert_allclose(ro.state[1, 0], V.step(V.make_state(0.0, 0.0, 0.0, 2.0, n=1), env.params, 0.0)[0])


def test_overrides_change_the_hull_but_not_the_draws():
    base = E.random_env("circle", 8, 3, True, {})
    slow = E.random_env("circle", 8, 3, True, {"yaw_time_constant_s": 1.95})
    assert np.all(slow.params.yaw_time_constant_s == 1.95)
    np.testing.assert_array_equal(base.params.rudder_gain_per_m, slow.params.rudder_gain_per_m)
    np.testing.assert_array_equal(base.state, slow.state)
    assert E.parse_overrides(["yaw_time_constant_s=1.95", "wind_speed_mps=0"]) == {"yaw_time_constant_s": 1.95,
                                                                                  "wind_speed_mps": 0.0}
    for bad in (["nonsense=1"], ["yaw_time_constant_s"], ["yaw_time_constant_s=fast"]):
        with pytest.raises(ValueError):
            E.parse_overrides(bad)


def test_scenarios_have_the_papers_wind_and_nominal_hull():
    for module, scenarios in E.SCENARIOS.items():
        for sc in scenarios:
            env = E.scenario_env(sc, {})
            assert env.max_steps == E.SCENARIO_MAX_STEPS and env.orbit_radius_m == sc.orbit_radius_m
            assert float(env.params.wind_speed_mps[0]) == 1.0 and float(env.params.wind_direction_rad[0]) == 0.0
            assert float(env.params.rudder_gain_per_m[0]) == V.VesselParams().rudder_gain_per_m
            np.testing.assert_allclose(env.state[0, :3], sc.start_xy_psi)
    inside = {s.name: s for s in E.SCENARIOS["circle"]}
    assert np.hypot(*inside["circle_inside_2m"].start_xy_psi[:2]) == pytest.approx(2.0)
    assert inside["circle_r10"].orbit_radius_m == 10.0


def test_los_adapter_orbits_towards_the_buoy_side():
    env = NavVecEnv("circle", 2, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.set_state(0, V.make_state(0.0, -20.0, 0.0, 2.0, n=1)[0], (0.0, 0.0))         # heading east, buoy to port
    env.set_state(1, V.make_state(0.0, -20.0, math.pi, 2.0, n=1)[0], (0.0, 0.0))     # heading west, buoy to starboard
    los = E.LOSController()
    los.reset(env)
    assert los.ctrl.direction == ["ccw", "cw"]


# ----------------------------------------------------------------------------- CLI end to end
def make_checkpoint(path, task):
    import torch

    from training import ppo

    cfg = ppo.PPOConfig.for_task(task, total_steps=0, image_size_px=32)
    obs_dim = {"circle": 4, "goal": 3, "avoid": 6}[task]
    model = ppo.make_model(cfg, {"obs": np.zeros((1, obs_dim), np.float32), "motion": np.zeros((1, 6), np.float32)})
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    path.parent.mkdir(parents=True, exist_ok=True)
    ppo.save_checkpoint(path, cfg, model, opt, ppo.RunningMeanStd((obs_dim,)), ppo.RunningMeanStd(), 1234, 1)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    for task in ("goal", "circle", "avoid"):
        make_checkpoint(root / task / "checkpoint.pt", task)
    return root


def run_cli(checkpoints, out, *extra):
    argv = ["all", "--checkpoints", str(checkpoints), "--episodes", "3", "--seed", "5", "--max-steps", "60",
            "--scenario-steps", "80", "--json", str(out / "results.json"), "--out", str(out), "--quiet", *extra]
    return E.main(argv), argv


def test_harness_end_to_end_on_untrained_checkpoints(checkpoints, tmp_path, capsys):
    rc, argv = run_cli(checkpoints, tmp_path)
    assert rc == 0
    table = capsys.readouterr().out
    assert "circle" in table and "los" in table and "goal_far_100m" in table
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["argv"] == argv and res["command"].startswith("usv-eval all")
    assert res["checkpoints"]["circle"]["global_step"] == 1234
    assert res["checkpoints"]["goal"]["path"] == str(checkpoints / "goal" / "checkpoint.pt")
    rows = {(r["module"], r["scenario"], r["controller"]) for r in res["results"]}
    assert ("goal", "random", "ppo") in rows and ("circle", "random", "los") in rows
    for sc in E.SCENARIOS["circle"]:
        assert ("circle", sc.name, "ppo") in rows and ("circle", sc.name, "los") in rows
    assert ("goal", "random", "los") not in rows
    rand = next(r for r in res["results"] if r["kind"] == "random" and r["module"] == "circle")
    assert rand["metrics"]["episodes"] == 3 and len(rand["episodes"]) == 3
    scen = next(r for r in res["results"] if r["scenario"] == "circle_inside_2m" and r["controller"] == "los")
    assert len(scen["trajectory"]["x"]) == scen["metrics"]["steps"] + 1
    names = {"fig17_goal.png", "fig18_circle.png", "fig20_avoid.png"} | {f"fig19_{s.name}.png" for s in E.SCENARIOS["circle"]}
    names |= {f"hull_{m}.png" for m in ("goal", "circle", "avoid")} | {"avoid_time_to_contact.png"}
    avoid_random = next(r for r in res["results"] if r["module"] == "avoid" and r["controller"] == "ppo"
                        and r["kind"] == "random")
    if any(e["collision"] for e in avoid_random["episodes"]):   # drawn only when the policy collided
        names.add("avoid_collisions.png")
    assert {p.name for p in tmp_path.glob("*.png")} == names
    assert set(res["figures"]) == {str(tmp_path / n) for n in names}
    for name in names:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_success_by_hull_by_hand():
    eps = [{"success": k >= 0.5, "hull": {"hull_speed_mps": 2.0, "yaw_time_constant_s": 0.5, "rudder_gain_per_m": k,
                                          "wind_speed_mps": w}} for k, w in zip((0.2, 0.3, 0.5, 0.6, 0.7, 0.8),
                                                                               (0, 1, 0, 1, 0, 1))]
    out = E.success_by_hull(eps, n_bins=3)
    assert "hull_speed_mps" not in out                     # not varied: no bins
    assert [b["success_rate"] for b in out["rudder_gain_per_m"]] == [0.0, 1.0, 1.0]
    assert [b["episodes"] for b in out["rudder_gain_per_m"]] == [2, 2, 2]
    assert out["rudder_gain_per_m"][0]["lo"] == 0.2 and out["rudder_gain_per_m"][-1]["hi"] == 0.8
    assert sum(b["episodes"] for b in out["wind_speed_mps"]) == 6


def test_random_batch_records_each_episodes_own_hull(checkpoints, tmp_path):
    """Finished slots draw a new hull while the batch plays on; the record must keep the one
    each episode started with, i.e. what a fresh reset under the same seed draws."""
    run_cli(checkpoints, tmp_path, "--no-figures", "--random-only")
    res = json.loads((tmp_path / "results.json").read_text())["results"]
    for module in ("goal", "circle", "avoid"):
        eps = next(r for r in res if r["module"] == module and r["controller"] == "ppo")["episodes"]
        if module == "avoid":
            from training.avoid_env import AvoidVecEnv
            env = AvoidVecEnv(3, seed=5)
            env.reset()
        else:
            env = E.random_env(module, 3, 5, True, {}, 60)
        for i, e in enumerate(eps):
            assert e["hull"]["rudder_gain_per_m"] == round(float(env.params.rudder_gain_per_m[i]), 4)
            assert e["hull"]["wind_speed_mps"] == round(float(env.params.wind_speed_mps[i]), 4)


def test_same_seed_same_figures(checkpoints, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    run_cli(checkpoints, tmp_path / "a", "--no-figures", "--random-only")
    run_cli(checkpoints, tmp_path / "b", "--no-figures", "--random-only")
    a, b = (json.loads((tmp_path / d / "results.json").read_text())["results"] for d in "ab")
    assert a == b


def test_missing_checkpoint_exits_2(tmp_path, capsys):
    assert E.main(["circle", "--checkpoints", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "checkpoint not found" in err and str(tmp_path / "circle" / "checkpoint.pt") in err
    assert E.main(["goal", "--checkpoint", str(tmp_path / "nope.pt")]) == 2


def test_default_checkpoints_are_the_runs_else_the_shipped_ones(tmp_path, monkeypatch, capsys):
    """Without --checkpoint(s): runs/<module>/checkpoint.pt where usv-train left one, else
    models/checkpoints/<module>/checkpoint.pt; with neither, the error names both paths."""
    from training import defaults

    shipped = tmp_path / "shipped"
    for m in ("goal", "circle"):
        (shipped / m).mkdir(parents=True)
        (shipped / m / "checkpoint.pt").write_bytes(b"shipped")
    monkeypatch.setattr(defaults, "SHIPPED_CHECKPOINTS", shipped)
    work = tmp_path / "work"
    (work / "runs" / "circle").mkdir(parents=True)
    (work / "runs" / "circle" / "checkpoint.pt").write_bytes(b"trained")
    monkeypatch.chdir(work)
    args = E.build_parser().parse_args(["all"])
    paths = E.resolve_checkpoints(args, ["goal", "circle"])
    assert paths["goal"].read_bytes() == b"shipped" and paths["circle"].read_bytes() == b"trained"
    assert paths["circle"] == Path("runs") / "circle" / "checkpoint.pt"
    assert E.main(["avoid", "--quiet"]) == 2             # neither a run nor a shipped avoid checkpoint
    err = capsys.readouterr().err
    assert "checkpoint not found" in err and str(Path("runs") / "avoid" / "checkpoint.pt") in err
    assert str(shipped / "avoid" / "checkpoint.pt") in err


def test_checkpoint_of_the_wrong_module_exits_2(checkpoints, tmp_path, capsys):
    rc = E.main(["goal", "--checkpoint", str(checkpoints / "circle" / "checkpoint.pt"), "--episodes", "2",
                 "--json", str(tmp_path / "r.json"), "--out", str(tmp_path), "--quiet"])
    assert rc == 2 and "'circle' policy" in capsys.readouterr().err


def test_bad_override_is_a_usage_error(checkpoints):
    with pytest.raises(SystemExit) as e:
        E.main(["goal", "--checkpoints", str(checkpoints), "--vessel-override", "warp=9"])
    assert e.value.code == 2


def test_orbit_rudder_limit_is_off_where_an_override_replaces_what_it_judges():
    from sitl import vessel as V

    limit = 0.75 * V.RUDDER_LIMIT_RAD
    plain = E.random_env("circle", 2000, seed=3, randomise=True, overrides={})
    assert plain.orbit_rudder_limit_fraction == 0.75
    assert plain.params.orbit_hold_rudder_rad(5.0).max() <= limit
    # T is not in the formula: the limit stays, and the overridden batch keeps the same draws
    slow = E.random_env("circle", 2000, seed=3, randomise=True, overrides={"yaw_time_constant_s": 1.95})
    assert slow.orbit_rudder_limit_fraction == 0.75
    np.testing.assert_array_equal(slow.params.rudder_gain_per_m, plain.params.rudder_gain_per_m)
    # K is: the draws are not filtered on a gain that the override then replaces
    strong = E.random_env("circle", 2000, seed=3, randomise=True, overrides={"rudder_gain_per_m": 0.71})
    every = E.random_env("circle", 2000, seed=3, randomise=True, overrides={}, orbit_rudder_limit_fraction=None)
    assert strong.orbit_rudder_limit_fraction is None
    np.testing.assert_array_equal(strong.params.wind_speed_mps, every.params.wind_speed_mps)
    assert np.all(strong.params.rudder_gain_per_m == 0.71)
