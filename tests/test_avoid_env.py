"""Avoidance environment: encounter geometry, COLREGs bookkeeping, terminations, API."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import training  # noqa: F401
from runtime import constants as C
from runtime.conventions import wrap_angle
from sitl import vessel as V
from training import avoid_env as A

DEG = math.pi / 180


@pytest.mark.parametrize("encounter", range(4))
def test_encounters_start_in_radar_range_on_a_collision_course(encounter):
    rng = np.random.default_rng(encounter)
    for _ in range(200):
        v0 = rng.uniform(1.5, 3.0)
        start, course, speed, radius = A.encounter_start(rng, encounter, v0)
        edge_range = np.linalg.norm(start) - radius   # nearest point of the obstacle's hull
        assert C.RADAR_RANGE_M - 2.0 - 1e-9 <= edge_range <= C.RADAR_RANGE_M + 1e-9
        # closest approach if both hold course and speed (own ship from the origin, north)
        rel_v = np.array([speed * math.cos(course), speed * math.sin(course) - v0])
        t_cpa = max(0.0, -np.dot(start, rel_v) / np.dot(rel_v, rel_v))
        cpa = np.linalg.norm(start + rel_v * t_cpa)
        assert cpa <= 0.5 + 1e-9


def test_encounter_geometry_matches_the_rules_of_the_road():
    rng = np.random.default_rng(0)
    for _ in range(100):
        s, course, _, _ = A.encounter_start(rng, A.RIGHT_CROSSING, 2.0)
        assert s[0] > 0 and abs(wrap_angle(course - math.pi)) <= 30 * DEG + 1e-9  # from starboard, heading west-ish
        s, course, _, _ = A.encounter_start(rng, A.LEFT_CROSSING, 2.0)
        assert s[0] < 0 and abs(course) <= 30 * DEG + 1e-9                  # from port, heading east-ish
        s, course, _, _ = A.encounter_start(rng, A.HEAD_ON, 2.0)
        assert s[1] > 5.0 and abs(course + math.pi / 2) <= 10 * DEG + 1e-9  # ahead, reciprocal course
        s, course, speed, _ = A.encounter_start(rng, A.OVERTAKING, 2.0)
        assert s[1] > 5.0 and abs(course - math.pi / 2) <= 10 * DEG + 1e-9 and speed < 2.0


def test_colregs_compliance_table():
    enc = np.array([A.HEAD_ON, A.HEAD_ON, A.RIGHT_CROSSING, A.RIGHT_CROSSING, A.LEFT_CROSSING, A.LEFT_CROSSING,
                    A.OVERTAKING])
    dev = np.array([-30 * DEG, 20 * DEG, 0.0, 0.0, 5 * DEG, -30 * DEG, 90 * DEG])
    lat = np.array([2.0, -2.0, 0.0, -1.0, 0.0, 3.0, -5.0])
    assert A.colregs_compliant(enc, dev, lat).tolist() == [True, False, True, False, True, False, True]


@pytest.mark.parametrize("rudder_sign", [-1.0, 1.0])
def test_heading_change_counts_whole_turns_and_r9_keeps_their_side(rudder_sign):
    """A hard turn held for 15 s loops past 180°: the accumulated deviation must agree with the
    final heading modulo 2π, exceed π in size, and keep r9's verdict on the side turned to."""
    env = A.AvoidVecEnv(1, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.place(0, A.HEAD_ON, (0.0, 6.0), -math.pi / 2, 0.0, 0.75, own_speed_mps=2.0)  # moored 6 m ahead: in view, never hit
    compliant = []
    for _ in range(75):
        _, _, te, tr, info = env.step([rudder_sign * V.RUDDER_LIMIT_RAD])
        assert not (te[0] or tr[0])
        compliant.append(bool(info["compliant"][0]))
    change = info["heading_change_rad"][0]
    assert abs(change) > math.pi and math.copysign(1.0, change) == rudder_sign       # + rudder turns to port
    assert abs(wrap_angle(change - (env.state[0, V.PSI] - A.REFERENCE_HEADING_RAD))) < 1e-9
    # head-on give-way duty: a starboard loop is compliant throughout, a port loop never after the first degrees
    assert all(compliant) if rudder_sign < 0 else not any(compliant[5:])


def test_holding_course_collides_in_most_encounters():
    env = A.AvoidVecEnv(64, seed=3)
    env.reset()
    ended = np.zeros(64, bool)
    collided = np.zeros(64, bool)
    for _ in range(100):
        _, r, te, tr, info = env.step(np.zeros(64))
        collided |= info["collision"] & ~ended
        ended |= te | tr
        if ended.all():
            break
    assert collided.mean() > 0.6


def test_collision_terminates_with_minus_250():
    env = A.AvoidVecEnv(1, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.place(0, A.HEAD_ON, (0.0, 2.1), -math.pi / 2, 0.0, 0.75, own_speed_mps=2.0)
    _, r, te, _, info = env.step([0.0])        # 0.4 m closer: surface 0.95 m away < R_usv
    assert te[0] and info["collision"][0]
    assert r[0] < -240


def test_clear_radar_terminates_with_success():
    env = A.AvoidVecEnv(1, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    # an obstacle just inside range astern, moving away south faster than we go north
    env.place(0, A.OVERTAKING, (0.0, -10.5), -math.pi / 2, 2.0, 0.75, own_speed_mps=2.0)
    _, r, te, tr, info = env.step([0.0])
    assert te[0] and info["success"][0] and not info["collision"][0]


def test_observation_is_the_shared_encoding():
    env = A.AvoidVecEnv(2, seed=0, image_size_px=64)
    obs, _ = env.reset()
    assert obs["radar_image"].shape == (2, 1, 64, 64) and obs["radar_image"].dtype == np.uint8
    np.testing.assert_allclose(obs["motion"][:, :3], [[0, 0, math.pi / 2]] * 2, atol=1e-6)
    # obstacle contours are in the picture at t = 0 (detected at the start, §3.3.4)
    size = 64
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    outside_disc = np.hypot(xx, yy) > C.SAFETY_RADIUS_M * size / (2 * C.RADAR_RANGE_M) + 1.5
    for img in obs["radar_image"][:, 0]:
        assert (img[outside_disc] == 255).sum() >= 3


def test_same_seed_same_episodes_and_batch_matches_singles():
    children = np.random.SeedSequence(5).spawn(3)
    batch = A.AvoidVecEnv(3, seed=list(children), image_size_px=32)
    ob_b, _ = batch.reset()
    singles = [A.AvoidVecEnv(1, seed=[c], image_size_px=32) for c in children]
    obs_s = [e.reset()[0] for e in singles]
    rng = np.random.default_rng(0)
    for _ in range(150):
        act = rng.uniform(-1.5, 1.5, 3)
        for i in range(3):
            np.testing.assert_array_equal(ob_b["radar_image"][i], obs_s[i]["radar_image"][0])
            np.testing.assert_allclose(ob_b["motion"][i], obs_s[i]["motion"][0], atol=1e-5)
        ob_b, r_b, te_b, tr_b, _ = batch.step(act)
        for i, e in enumerate(singles):
            obs_s[i], r_s, te_s, tr_s, _ = e.step(act[i:i + 1])
            assert r_b[i] == pytest.approx(r_s[0], abs=1e-5) and (te_b[i], tr_b[i]) == (te_s[0], tr_s[0])


def test_gymnasium_make_avoid():
    env = gym.make("usv/Avoid-v0", image_size_px=32)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs["radar_image"].shape == (1, 32, 32)


def test_every_encounter_is_on_the_radar_at_the_first_frame():
    env = A.AvoidVecEnv(64, seed=3)
    env.reset()
    # an independent ray-free check: the nearest hull point is inside the radar range
    edge = np.linalg.norm(env.obstacle_xy - env.state[:, :2], axis=1) - env.obstacle_r
    assert np.all(edge < C.RADAR_RANGE_M)
    assert np.all(env.ranges.min(axis=1) < C.RADAR_RANGE_M)    # and the radar returns it


def test_slow_hull_fraction_draws_that_share_from_the_slow_corner():
    from training.avoid_env import SLOW_HULL_RANGES

    n = 4000
    plain = A.AvoidVecEnv(n, seed=2, image_size_px=16)
    plain.reset()
    mixed = A.AvoidVecEnv(n, seed=2, image_size_px=16, slow_hull_fraction=0.5)
    mixed.reset()
    (k_lo, k_hi), (t_lo, t_hi) = SLOW_HULL_RANGES["rudder_gain_per_m"], SLOW_HULL_RANGES["yaw_time_constant_s"]

    def corner(env):
        k, t = env.params.rudder_gain_per_m, env.params.yaw_time_constant_s
        return (k >= k_lo) & (k <= k_hi) & (t >= t_lo) & (t <= t_hi)

    # uniform ranges K 0.2-0.8, T 0-1.5: the corner is a third × a half of the draws
    assert abs(corner(plain).mean() - 1 / 6) < 0.02
    assert abs(corner(mixed).mean() - (0.5 + 0.5 / 6)) < 0.03
    assert mixed.params.hull_speed_mps.min() >= 1.5 and mixed.params.hull_speed_mps.max() <= 3.0
    with pytest.raises(ValueError, match="slow_hull_fraction"):
        A.AvoidVecEnv(1, slow_hull_fraction=1.5)


def test_time_to_contact_against_hand_values():
    """Own ship heading north at 2 m/s, no wind, so an obstacle moving west at 1 m/s has
    relative velocity (−1, −2) and contact is at |offset| = r + R_usv = 0.5 + 1.0 = 1.5 m.
    Dead ahead at 9.5 m (radius 0.75) heading south at 1 m/s: 7.75 m closing at 3 m/s = 2.583 s.
    From (4, 8) the offset is (4 − t)(1, 2): √5·(4 − t) = 1.5 at t = 4 − 1.5/√5 = 3.3292 s.
    From (5, 8): 5t² − 42t + 89 = 2.25, t = (42 − √29)/10 = 3.6615 s (a glancing hit; it would
    pass 2/√5 = 0.89 m off centre). From (9, 8) it passes 10/√5 = 4.47 m off: inf; and one
    pulling away ahead: inf."""
    import math

    from sitl import vessel as V
    from training import avoid_env as A

    env = A.AvoidVecEnv(5, seed=0, randomisation=V.NO_RANDOMISATION)
    env.reset()
    env.params.wind_speed_mps[:] = 0.0
    env.place(0, A.HEAD_ON, (0.0, 9.5), -math.pi / 2, 1.0, 0.75, own_speed_mps=2.0)
    for i, x in ((1, 4.0), (2, 5.0), (3, 9.0)):
        env.place(i, A.RIGHT_CROSSING, (x, 8.0), math.pi, 1.0, 0.5, own_speed_mps=2.0)   # moving west
    env.place(4, A.OVERTAKING, (0.0, 9.0), math.pi / 2, 3.0, 0.5, own_speed_mps=2.0)
    ttc = env.time_to_contact_s()
    assert ttc[0] == pytest.approx(7.75 / 3.0)
    assert ttc[1] == pytest.approx(4 - 1.5 / math.sqrt(5))
    assert ttc[2] == pytest.approx((42 - math.sqrt(29)) / 10)
    assert ttc[3] == math.inf and ttc[4] == math.inf
    assert env.time_to_contact_s([3, 1]) == pytest.approx([math.inf, 4 - 1.5 / math.sqrt(5)])


def _stepped_contact_within(env, horizon_s, dt_s=0.01):
    """Second implementation: march both vessels at their velocity over ground in small steps
    and report which slots come within r_obstacle + R_usv before ``horizon_s``."""
    from sitl import vessel as V

    vx, vy = V.world_velocity(env.state, env.params)
    own = env.state[:, :2].copy()
    obstacle = env.obstacle_xy.copy()
    reach = env.obstacle_r + C.SAFETY_RADIUS_M
    hit = np.zeros(env.n_envs, bool)
    for k in range(int(horizon_s / dt_s)):
        t = k * dt_s
        hit |= np.linalg.norm(obstacle + env.obstacle_v * t - own - np.stack([vx, vy], 1) * t, axis=1) <= reach
    return hit


def test_short_contact_fraction_redraws_that_share_under_three_seconds():
    """The natural draw leaves under 3 s to contact in about 42 % of the encounters; with half
    the encounters redrawn until they do, 0.42 + 0.5·0.58 ≈ 0.71. The share is checked with a
    stepped contact search, not with the env's own time-to-contact solver."""
    n = 1500
    plain = A.AvoidVecEnv(n, seed=4, image_size_px=16)
    plain.reset()
    mixed = A.AvoidVecEnv(n, seed=4, image_size_px=16, short_contact_fraction=0.5)
    mixed.reset()
    natural = _stepped_contact_within(plain, A.SHORT_CONTACT_S).mean()
    assert 0.37 < natural < 0.47
    assert abs(_stepped_contact_within(mixed, A.SHORT_CONTACT_S).mean() - (natural + 0.5 * (1 - natural))) < 0.04
    # the hulls are drawn as before, from the same streams: the curriculum redraws only the obstacle
    for f in ("hull_speed_mps", "rudder_gain_per_m", "yaw_time_constant_s", "wind_speed_mps"):
        assert np.array_equal(getattr(mixed.params, f), getattr(plain.params, f))
    with pytest.raises(ValueError, match="short_contact_fraction"):
        A.AvoidVecEnv(1, short_contact_fraction=-0.1)


def test_curricula_off_leave_the_evaluation_draw_unchanged():
    """With both curricula at 0 no extra random numbers are drawn: seed 9 gives the encounters
    that the environment draws without them (values pinned: the draw usv-eval's seed-0
    figures are computed on)."""
    a = A.AvoidVecEnv(64, seed=9, image_size_px=16)
    a.reset()
    assert a.obstacle_xy[:3].ravel() == pytest.approx([-3.438542, 7.914734, 0.042043, 10.18651, -0.827626, 10.092876],
                                                      abs=1e-6)
    assert float(a.obstacle_xy.sum()) == pytest.approx(570.8755323020437, rel=1e-12)
    assert float(a.params.hull_speed_mps.sum()) == pytest.approx(143.205992385288, rel=1e-12)
    assert a.encounter[:8].tolist() == [3, 1, 0, 1, 0, 2, 0, 0]
    c = A.AvoidVecEnv(64, seed=9, image_size_px=16, short_contact_fraction=0.3)
    c.reset()
    assert not np.array_equal(a.obstacle_xy, c.obstacle_xy)


def test_critic_state_against_hand_values():
    """Own ship at the origin heading north at 2 m/s, no wind; obstacle (radius 0.75) dead ahead
    at 9.5 m heading south at 1 m/s: offset (0, 0.95)·R_radar, relative velocity (0, −3)/3,
    time to contact 7.75/3 s. Hull K 0.5, T 0.75 s, U 2.25 m/s reads 0 in its three columns."""
    import math

    from sitl import vessel as V

    env = A.AvoidVecEnv(1, seed=0, randomisation=V.NO_RANDOMISATION, critic_state=True)
    obs, _ = env.reset()
    assert obs["critic_state"].shape == (1, A.CRITIC_STATE_DIM)
    env.params.wind_speed_mps[:] = 0.0
    env.params.rudder_gain_per_m[:] = 0.5
    env.params.yaw_time_constant_s[:] = 0.75
    env.params.hull_speed_mps[:] = 2.25
    env.place(0, A.HEAD_ON, (0.0, 9.5), -math.pi / 2, 1.0, 0.75, own_speed_mps=2.0)
    cs = env.critic_state()[0]
    assert cs == pytest.approx([0.0, 0.95, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 7.75 / 3.0 / 10.0], abs=1e-6)
    obs, *_ , info = env.step([0.0])
    assert "critic_state" in obs and obs["critic_state"][0, 1] == pytest.approx((9.5 - 0.2 * 3.0) / 10.0, abs=1e-3)
    plain = A.AvoidVecEnv(1, seed=0)
    assert "critic_state" not in plain.reset()[0]
