"""Navigation environments: seeding, batching, terminations and the gymnasium API."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import training  # noqa: F401  (registers the environments)
from runtime import constants as C
from sitl import vessel as V
from training.nav_env import NavVecEnv


def rollout(env, actions):
    obs, _ = env.reset(seed=11)
    out = [obs]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append((obs.copy(), r.copy(), te.copy(), tr.copy()))
    return out


@pytest.mark.parametrize("task", ["goal", "circle"])
def test_same_seed_same_episodes(task):
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, (60, 8))
    a = rollout(NavVecEnv(task, 8), actions)
    b = rollout(NavVecEnv(task, 8), actions)
    np.testing.assert_array_equal(a[0], b[0])
    for x, y in zip(a[1:], b[1:]):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    c_env = NavVecEnv(task, 8)
    assert not np.array_equal(c_env.reset(seed=12)[0], a[0])


@pytest.mark.parametrize("task", ["goal", "circle"])
def test_batched_env_matches_single_envs_step_for_step(task):
    n, steps = 5, 700  # long enough for truncations and auto-resets
    children = np.random.SeedSequence(3).spawn(n)
    batch = NavVecEnv(task, n, max_steps=300)
    batch.seed(children)
    batch._reset_envs(np.arange(n))
    singles = []
    for c in children:
        e = NavVecEnv(task, 1, max_steps=300)
        e.seed([c])
        e._reset_envs(np.arange(1))
        singles.append(e)
    rng = np.random.default_rng(1)
    for _ in range(steps):
        act = rng.uniform(-1.5, 1.5, n)
        ob_b, r_b, te_b, tr_b, _ = batch.step(act)
        for i, e in enumerate(singles):
            ob_s, r_s, te_s, tr_s, _ = e.step(act[i:i + 1])
            np.testing.assert_allclose(ob_b[i], ob_s[0], rtol=1e-6, atol=1e-6)
            assert r_b[i] == pytest.approx(r_s[0], rel=1e-6, abs=1e-6)
            assert (te_b[i], tr_b[i]) == (te_s[0], tr_s[0])


def test_start_distribution_of_section_3_2_1():
    env = NavVecEnv("circle", 2000, seed=0)
    env.reset()
    xy = env.state[:, :2]
    assert xy.min() >= -12 and xy.max() <= 12
    r_g = np.linalg.norm(env.goal_xy - xy, axis=1)
    assert r_g.min() >= 50 and r_g.max() <= 70
    assert np.all(env.theta_total == 0)


def test_goal_success_terminates_with_the_terminal_reward():
    env = NavVecEnv("goal", 1, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.set_state(0, V.make_state(0.0, 0.0, 0.0, 2.0, n=1)[0], (0.6, 0.0))
    _, r, te, tr, info = env.step([0.0])   # 0.4 m closer: inside E_g
    assert te[0] and not tr[0] and info["success"][0]
    assert r[0] > 900
    assert "final_obs" in info and info["final_obs"][0, 1] < C.GOAL_TOLERANCE_M


def test_circle_collision_with_the_buoy_fails():
    env = NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.set_state(0, V.make_state(0.0, 0.0, 0.0, 2.0, n=1)[0], (1.0, 0.0))
    _, r, te, _, info = env.step([0.0])
    assert te[0] and info["collision"][0] and not info["success"][0]
    assert r[0] < -900


def test_circle_success_after_a_full_orbit_flown_by_hand():
    # a lag-free hull steered by the exact orbit rudder: K·δ = 1/R
    p = V.VesselParams(yaw_time_constant_s=0.0, sway_gain_s=0.0, turn_speed_loss=0.0)
    env = NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, nominal=p)
    env.reset()
    env.set_state(0, V.make_state(0.0, -5.0, 0.0, 2.0, n=1)[0], (0.0, 0.0))
    delta = 1.0 / (5.0 * p.rudder_gain_per_m)
    steps_needed = math.ceil((2 * math.pi - C.ORBIT_ANGLE_TOLERANCE_RAD) / (2.0 / 5.0 * V.CONTROL_PERIOD_S))
    for k in range(steps_needed + 2):
        obs, r, te, tr, info = env.step([delta])
        if te[0]:
            break
    assert info["success"][0] and k + 1 in (steps_needed, steps_needed + 1)


def test_truncation_is_not_termination():
    env = NavVecEnv("goal", 3, seed=0, max_steps=10)
    env.reset()
    for _ in range(9):
        _, _, te, tr, _ = env.step(np.zeros(3))
        assert not tr.any()
    _, _, te, tr, info = env.step(np.zeros(3))
    assert tr.all() and not te.any() and "final_obs" in info


@pytest.mark.parametrize("env_id", ["usv/GoalNav-v0", "usv/CircleNav-v0"])
def test_gymnasium_make_and_env_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    obs2, r, te, tr, info = env.step(env.action_space.sample())
    assert env.observation_space.shape == obs.shape and isinstance(r, float)


@pytest.mark.parametrize("fraction, expect_nominal", [(0.0, 0.0), (1.0, 1.0), (0.3, 0.3)])
def test_orbit_radius_nominal_fraction(fraction, expect_nominal):
    env = NavVecEnv("circle", 2000, seed=5, orbit_radius_range_m=(3.0, 12.0), orbit_radius_nominal_fraction=fraction)
    env.reset()
    radii = env.orbit_radii_m
    share = np.mean(radii == C.ORBIT_RADIUS_M)
    assert abs(share - expect_nominal) < 0.035          # binomial sd at 2000 episodes ≈ 0.01
    others = radii[radii != C.ORBIT_RADIUS_M]
    assert others.size == 0 or (others.min() >= 3.0 and others.max() <= 12.0)
    with pytest.raises(ValueError, match="nominal_fraction"):
        NavVecEnv("circle", 1, orbit_radius_range_m=(3.0, 12.0), orbit_radius_nominal_fraction=1.5)


def test_actuation_delay_holds_the_previous_rudder_for_the_delay():
    """Lag-free yaw, no speed loss: the heading change over a step is K·u·(δ_prev·d + δ·(T − d)), by hand."""
    d, dt = 0.08, V.CONTROL_PERIOD_S
    nominal = V.VesselParams(yaw_time_constant_s=0.0, turn_speed_loss=0.0, wind_speed_mps=0.0)
    env = NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, nominal=nominal,
                    actuation_delay_range_s=(d, d))
    env.reset()
    u = float(nominal.hull_speed_mps)
    env.state[0, V.U] = u                        # at steady surge already
    k = nominal.rudder_gain_per_m * u
    psi0 = env.state[0, V.PSI]
    env.step(np.array([0.5]))                    # δ_prev = 0 (reset), δ = 0.5
    assert env.state[0, V.PSI] == pytest.approx(wrap(psi0 + k * 0.5 * (dt - d)), abs=1e-9)
    psi1 = env.state[0, V.PSI]
    env.step(np.array([-0.3]))
    assert env.state[0, V.PSI] == pytest.approx(wrap(psi1 + k * (0.5 * d - 0.3 * (dt - d))), abs=1e-9)
    # without the option the same commands act at once
    env0 = NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, nominal=nominal)
    env0.reset()
    env0.state[0, V.U] = u
    psi0 = env0.state[0, V.PSI]
    env0.step(np.array([0.5]))
    assert env0.state[0, V.PSI] == pytest.approx(wrap(psi0 + k * 0.5 * dt), abs=1e-9)
    with pytest.raises(ValueError, match="actuation_delay"):
        NavVecEnv("circle", 1, actuation_delay_range_s=(0.0, 2 * dt))


def test_an_actuation_delay_longer_than_a_step_acts_with_the_command_before():
    """d = dt + 0.05: over each step the command of two steps ago acts for 0.05 s, then the previous one."""
    d, dt = V.CONTROL_PERIOD_S + 0.05, V.CONTROL_PERIOD_S
    nominal = V.VesselParams(yaw_time_constant_s=0.0, turn_speed_loss=0.0, wind_speed_mps=0.0)
    env = NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, nominal=nominal,
                    actuation_delay_range_s=(d, d))
    env.reset()
    u = float(nominal.hull_speed_mps)
    env.state[0, V.U] = u
    k = nominal.rudder_gain_per_m * u
    psi = [env.state[0, V.PSI]]
    for cmd in (0.5, -0.3, 0.2):
        env.step(np.array([cmd]))
        psi.append(env.state[0, V.PSI])
    assert psi[1] == pytest.approx(wrap(psi[0]), abs=1e-12)                            # nothing has arrived yet
    assert psi[2] == pytest.approx(wrap(psi[1] + k * 0.5 * (dt - 0.05)), abs=1e-9)  # 0.5 from 0.05 s in
    assert psi[3] == pytest.approx(wrap(psi[2] + k * (0.5 * 0.05 - 0.3 * (dt - 0.05))), abs=1e-9)


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_circle_hulls_are_redrawn_until_the_orbit_is_holdable():
    limit = 0.75 * V.RUDDER_LIMIT_RAD
    kept = NavVecEnv("circle", 3000, seed=4, orbit_radius_range_m=(3.0, 12.0))
    kept.reset()
    need = kept.params.orbit_hold_rudder_rad(kept.orbit_radii_m)
    assert need.max() <= limit
    every = NavVecEnv("circle", 3000, seed=4, orbit_radius_range_m=(3.0, 12.0), orbit_rudder_limit_fraction=None)
    every.reset()
    over = every.params.orbit_hold_rudder_rad(every.orbit_radii_m) > limit
    assert 0.02 < over.mean() < 0.3                 # the full ranges do draw such hulls
    # episodes whose first draw was holdable are the same episodes with or without the rule
    same = ~over
    np.testing.assert_array_equal(kept.state[same], every.state[same])
    np.testing.assert_array_equal(kept.params.rudder_gain_per_m[same], every.params.rudder_gain_per_m[same])
    # the goal task has no orbit and keeps every draw
    goal = NavVecEnv("goal", 3000, seed=4)
    goal.reset()
    assert goal.params.orbit_hold_rudder_rad(C.ORBIT_RADIUS_M).max() > limit


def test_a_hull_that_cannot_hold_the_orbit_is_refused_clearly():
    weak = V.VesselParams(rudder_gain_per_m=0.1)       # needs 1/(0.1·5) = 2 rad at R = 5 m
    with pytest.raises(ValueError, match=r"no hull of the \(fixed\) nominal hull holds a 5 m orbit .* the limit is 1.18 rad"):
        NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, nominal=weak).reset()
    NavVecEnv("circle", 1, seed=0, randomisation=V.NO_RANDOMISATION, nominal=weak,
              orbit_rudder_limit_fraction=None).reset()
    with pytest.raises(ValueError, match="orbit_rudder_limit_fraction"):
        NavVecEnv("circle", 1, orbit_rudder_limit_fraction=0.0)


@pytest.mark.parametrize("text, value", [("none", None), ("None", None), ("0.75", 0.75), ("1", 1.0)])
def test_orbit_rudder_limit_flag_values(text, value):
    from training.nav_env import parse_orbit_rudder_limit

    assert parse_orbit_rudder_limit(text) == value


@pytest.mark.parametrize("text", ["0", "1.2", "-0.5", "most"])
def test_orbit_rudder_limit_flag_refuses_bad_values(text):
    import argparse

    from training.nav_env import parse_orbit_rudder_limit

    with pytest.raises(argparse.ArgumentTypeError):
        parse_orbit_rudder_limit(text)
