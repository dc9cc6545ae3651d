"""Reward terms (training/rewards.py) against values computed by hand from the formulas."""

import math

import numpy as np
import pytest

from training import rewards as rw

PI = math.pi
E = math.exp


@pytest.mark.parametrize("d_e, expected", [(0.0, 0.0), (1.0, E(-5) - 1 - 0.025), (-1.0, E(-5) - 1 - 0.025),
                                           (20.0, E(-100) - 1 - 0.5)])
def test_r1_orbit_distance(d_e, expected):
    assert rw.orbit_distance_reward(d_e) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("theta, expected", [(0.0, -1.0), (PI, -0.5), (-PI, -0.5), (2 * PI, 0.0)])
def test_r2_orbit_progress(theta, expected):
    assert rw.orbit_progress_reward(theta) == pytest.approx(expected)


def test_desired_heading_error_cases_of_figure_7():
    # on the orbit, tangent either way: no error
    assert rw.desired_heading_error(PI / 2, 0.0) == pytest.approx(0.0)
    assert rw.desired_heading_error(-PI / 2, 0.0) == pytest.approx(0.0)
    # on the orbit pointing at the buoy: a quarter turn off
    assert rw.desired_heading_error(0.0, 0.0) == pytest.approx(PI / 2)
    # far outside pointing at the buoy: no error; tangent: a quarter turn
    assert rw.desired_heading_error(0.0, 30.0) == pytest.approx(0.0, abs=1e-12)
    assert rw.desired_heading_error(PI / 2, 30.0) == pytest.approx(PI / 2)
    # far inside: pointing away (θ_e = ±π) is right
    assert rw.desired_heading_error(-PI, -4.0) == pytest.approx(math.exp(-20) * PI / 2)
    # halfway: d_e = 0.1 → γ = e^-0.5; θ_e = 0.3 outside → (1−γ)·0.3 + γ·|0.3 − π/2|
    g = math.exp(-0.5)
    assert rw.desired_heading_error(0.3, 0.1) == pytest.approx((1 - g) * 0.3 + g * (PI / 2 - 0.3))
    # mirror symmetry: clockwise and counter-clockwise alike
    assert rw.desired_heading_error(-0.3, 0.1) == pytest.approx(rw.desired_heading_error(0.3, 0.1))


def test_r3_and_total_circle_reward():
    assert rw.orbit_heading_reward(PI / 2, 0.0) == pytest.approx(0.0)
    assert rw.orbit_heading_reward(PI / 2, 30.0) == pytest.approx(E(-5 * PI / 2) - 1 - 0.25)
    # r_c = r1 + 2 r2 + r3 at d_e = 1, θ_total = π, θ_e = π/2
    g = E(-5)
    t = (1 - g) * PI / 2 + g * 0.0
    r3 = E(-5 * t) - 1 - 0.5 * t / PI
    assert rw.circle_reward(PI / 2, 1.0, PI) == pytest.approx((E(-5) - 1 - 0.025) + 2 * (-0.5) + r3)


def test_goal_rewards():
    assert rw.goal_distance_reward(0.0) == 0.0
    assert rw.goal_distance_reward(2.0) == pytest.approx(E(-2) - 1 - 0.05)
    assert rw.goal_heading_reward(PI) == pytest.approx(E(-5 * PI) - 1 - 0.25)
    assert rw.goal_reward(0.0, 0.0) == 0.0
    # navigation auxiliary rewards never reward: positive only at success (§3.2.4)
    d = np.linspace(0, 100, 101)
    assert np.all(rw.goal_reward(np.linspace(-PI, PI, 101), d) <= 0)


def test_avoidance_terms():
    assert rw.advance_reward(2.0, 1.4) == pytest.approx(0.2)
    assert rw.advance_reward(1.0, 1.4) == pytest.approx(-0.4 / 3)
    assert rw.lateral_offset_reward(0.0) == pytest.approx(1.0)
    assert rw.lateral_offset_reward(-1.0) == pytest.approx(E(-3) - 1.0)
    assert rw.reference_heading_reward(PI / 2 + PI / 6, PI / 2) == pytest.approx(E(-5 * PI / 6) - 1.0)
    # heading error is wrapped: 350° vs 10° is 20° apart
    assert rw.reference_heading_reward(math.radians(350), math.radians(10)) == pytest.approx(
        E(-5 * math.radians(20)) - math.radians(20) / (PI / 6))
    assert rw.colregs_reward(True) == 1.0 and rw.colregs_reward(False) == -1.0
    total = rw.avoid_reward(2.0, 1.4, 0.0, PI / 2, PI / 2, True)
    assert total == pytest.approx(0.2 + 0.5 * 1.0 + 0.5 * 1.0 + 1.0)
