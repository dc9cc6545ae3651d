"""training.avoid_family: the per-encounter oracles against hand values, and the family's
policy member against usv-eval's own avoid evaluator on the same batch."""

import json
import math

import numpy as np
import pytest

from test_select_snapshot import eval_rate, make_checkpoint
from training import avoid_family as F
from training.evaluate import avoid as EA


def test_oracles_against_hand_values():
    # three members × three encounters
    returns = np.array([[1.0, 5.0, -2.0], [3.0, 2.0, -1.0], [0.0, 4.0, -3.0]])
    collisions = np.array([[0, 1, 1], [0, 0, 1], [1, 0, 1]], bool)
    pick = F.oracles(returns, collisions)
    # return-max: 3 (member 1), 5 (member 0), −1 (member 1)
    assert pick["return_max"].tolist() == [1, 0, 1]
    # collision-min: both 0 and 1 clear the first (1 pays 3); member 2 clears the second and pays
    # 4 > 2; nobody clears the third, so the return-max member 1
    assert pick["collision_min"].tolist() == [1, 2, 1]
    assert pick["any_safe"].tolist() == [True, True, False]


def test_compare_counts_what_the_policy_could_have_cleared():
    ttc = np.array([1.0, 2.5, 3.5, math.inf])
    enc = np.zeros(4, int)
    results = {
        "policy": {"return": np.array([-250.0, -10.0, -300.0, 5.0]), "collision": np.array([1, 0, 1, 0], bool)},
        "other": {"return": np.array([-50.0, -20.0, -400.0, 4.0]), "collision": np.array([0, 0, 1, 0], bool)},
    }
    for r in results.values():
        r |= {"time_to_contact_s": ttc, "encounter": enc}
    s = F.compare(results)
    assert s["members"]["policy"]["collision_rate"] == 0.5
    # return-max picks other, policy, policy, policy: one collision (the third) in four
    assert s["oracle_return_max"]["collision_rate"] == 0.25
    assert s["oracle_return_max"]["mean_return"] == pytest.approx((-50 - 10 - 300 + 5) / 4)
    pc = s["policy_collisions"]
    assert (pc["count"], pc["some_member_clears"], pc["best_clearing_member_pays_more"]) == (2, 1, 1)
    assert pc["mean_return_gain"] == pytest.approx(200.0)
    bins = {b["from_s"]: b for b in s["by_time_to_contact"]}
    assert bins[0.0]["collisions"] == {"policy": 1, "other": 0, "oracle_return_max": 0}
    assert bins[6.0]["episodes"] == 1 and bins[6.0]["to_s"] is None       # the pass-clear one, last bin


def test_policy_member_matches_usv_eval(tmp_path, capsys):
    ckpt = make_checkpoint(tmp_path / "run" / "checkpoint.pt", "avoid", 100, 3)
    out = tmp_path / "family"
    assert F.main([str(ckpt), "--seed", "5", "--episodes", "24", "--out", str(out)]) == 0
    s = json.loads((out / "avoid_family_seed5.json").read_text())
    assert (out / "avoid_family_seed5.png").stat().st_size > 10_000
    # second implementation: usv-eval's avoid evaluator on the same seed and batch
    assert s["members"]["policy"]["collision_rate"] == pytest.approx(
        eval_rate("avoid", ckpt, 5, 24, tmp_path, "collision_rate"))
    assert sum(s["oracle_return_max"]["chosen"].values()) == 24
    assert "[11/11]" in capsys.readouterr().out          # the manoeuvre members; the guards need --guards
    assert "guard3s+policy" not in s["members"]


def test_bad_inputs_are_refused(tmp_path, capsys):
    assert F.main([str(tmp_path / "missing.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err
    circle = make_checkpoint(tmp_path / "circle.pt", "circle", 1, 0)
    assert F.main([str(circle)]) == 2
    assert "not 'avoid'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        F.main([str(circle), "--episodes", "0"])


class Straight:
    """A stand-in policy that holds the rudder amidships, so the guard alone decides."""

    def act(self, obs):
        return np.zeros(len(obs["motion"]))


def head_on_env(n: int):
    """``n`` slots of one head-on encounter on the nominal hull, no wind: own ship 2 m/s north,
    obstacle (radius 0.75) 9.5 m ahead at 1 m/s south; the env and its first observation."""
    from sitl import vessel as V
    from training import avoid_env as A

    env = A.AvoidVecEnv(n, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.params.wind_speed_mps[:] = 0.0
    env.params.hull_speed_mps[:] = 2.0
    for i in range(n):
        env.place(i, A.HEAD_ON, (0.0, 9.5), -math.pi / 2, 1.0, 0.75, own_speed_mps=2.0)
    return env, env.observe_after_place(list(range(n)))


def test_radar_guard_fires_when_the_scan_predicts_contact():
    """Head-on, own ship 2 m/s north, obstacle (radius 0.75) 9.5 m ahead at 1 m/s south, no
    wind: the nearest return is 8.75 m away and falls 0.6 m a scan (3 m/s closing). After the
    first scan the estimate is (8.15 − 1)/3 = 2.38 s: a 3 s guard fires at once, a 2 s guard
    waits until (r − 1)/3 < 2, i.e. r < 7 m: the fourth scan (8.15, 7.55, then 6.95 m)."""
    env, obs = head_on_env(2)
    guard3 = EA.RadarContactGuard(env, Straight(), 3.0)
    guard2 = EA.RadarContactGuard(env, Straight(), 2.0)
    fired3, fired2 = [], []
    for _ in range(5):
        fired3.append(guard3.act(obs)[0] < 0)
        fired2.append(guard2.act(obs)[1] < 0)
        obs, *_ = env.step(np.zeros(2))     # both slots sail straight: the guards only watch
    assert fired3 == [False, True, True, True, True]
    assert fired2 == [False, False, False, True, True]


def test_usv_eval_contact_guard_row_matches_the_family_member(tmp_path, capsys):
    """usv-eval's ``ppo+guard`` row (its own episode loop, run_encounters) and the family's
    ``guard3s+policy`` member (avoid_family.play) collide in the same encounters."""
    from training import evaluate as E

    ckpt = make_checkpoint(tmp_path / "run" / "checkpoint.pt", "avoid", 100, 7)
    out = tmp_path / "eval"
    assert E.main(["avoid", "--checkpoint", str(ckpt), "--episodes", "20", "--seed", "6", "--random-only",
                   "--contact-guard", "3", "--json", str(out / "r.json"), "--out", str(out), "--quiet"]) == 0
    recs = json.loads((out / "r.json").read_text())["results"]
    rows = {r["controller"]: r for r in recs if r["scenario"] == "random"}
    assert list(rows) == ["ppo", "scripted", "ppo+guard"]
    assert F.main([str(ckpt), "--seed", "6", "--episodes", "20", "--members", "guard3s+policy",
                   "--out", str(tmp_path / "family")]) == 0
    s = json.loads((tmp_path / "family" / "avoid_family_seed6.json").read_text())
    assert rows["ppo+guard"]["metrics"]["collision_rate"] == pytest.approx(s["members"]["guard3s+policy"]["collision_rate"])
    assert rows["ppo"]["metrics"]["collision_rate"] == pytest.approx(s["members"]["policy"]["collision_rate"])
    capsys.readouterr()
    with pytest.raises(SystemExit):
        E.main(["avoid", "--checkpoint", str(ckpt), "--contact-guard", "0"])
    assert "--contact-guard must lie in (0, 10]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        F.main([str(ckpt), "--members", "nonsense"])


def test_radar_guard_never_steers_back_towards_port_of_where_it_took_over():
    """The policy has already turned 103° to starboard when the guard fires: the guard holds
    that heading (rudder 0 at zero error) instead of steering back to 90° (port rudder)."""
    from sitl import vessel as V

    env, obs = head_on_env(1)
    guard = EA.RadarContactGuard(env, Straight(), 3.0)
    assert guard.act(obs)[0] == 0.0                     # first frame: nothing to compare with
    obs, *_ = env.step(np.zeros(1))
    env.heading_change[:] = -math.radians(103.0)        # as if the policy had turned that far
    rudder = guard.act(obs)[0]                          # fires: 2.38 s to contact (see above)
    assert guard.latched[0] and guard.target_dev_rad[0] == pytest.approx(-math.radians(103.0))
    assert rudder == pytest.approx(0.0, abs=1e-12)
    env.heading_change[:] = -math.radians(80.0)         # swung back past its target: starboard again
    assert guard.act(obs)[0] == -V.RUDDER_LIMIT_RAD
