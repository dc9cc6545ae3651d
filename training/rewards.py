"""Reward terms of the paper (§3.2.4 navigation, §3.3.4 avoidance), one named function each.

The printed formulas lost their minus signs, absolute-value bars and fraction layout.
Every auxiliary term follows the paper's stated recipe — a negative exponential plus a
linear penalty, never positive for the navigation tasks — and the garbled text reads as

=====  ==============================================================  ======================
term   reading                                                         printed as
=====  ==============================================================  ======================
r1     e^(−5·|d_e|) − 1 − 0.5·|d_e|/20                                  ``e 5.0 d e 1.0 0.5 d e 20``
r2     |θ_total|/(2π) − 1                                               ``θ total 2 π 1.0``
r3     e^(−5·|θ_desire|) − 1 − 0.5·|θ_desire|/π                         ``e 5.0 θ desire 1.0 0.5 θ desire π``
r4     e^(−1·d_g) − 1 − 0.5·d_g/20                                      ``e 1.0 d g 1.0 0.5 d g 20``
r5     e^(−5·|θ_e|) − 1 − 0.5·|θ_e|/(2π)                                ``e 5.0 θ e 1.0 0.5 θ e 2 π``
r6     (s − s_max)/3, s_max the furthest advance before this step      ``s s max 3.0``
r7     e^(−3·|d_lat|) − |d_lat|/1                                       ``e 3.0 d lat d lat 1.0``
r8     e^(−5·|ψ−θ_ref|) − |ψ−θ_ref|/(π/6)                               ``e 5.0 ψ θ ref ψ θ ref π 6``
r9     +1 while the manoeuvre complies with COLREGs, −1 otherwise      (text)
=====  ==============================================================  ======================

r7 and r8 keep the paper's formulas; its prose swaps their descriptions (r7 acts on the
lateral offset, r8 on the heading). The angular-deviation weighting (eq. 17–20) is read
with absolute values, θ_desire = (1−γ_e)·|θ_ef| + γ_e·|θ_en|, so that clockwise and
counter-clockwise orbits are rewarded alike, as the paper requires both to be valid.

All functions take scalars or numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

from runtime.conventions import wrap_angle

SUCCESS_REWARD_CIRCLE = 1000.0
COLLISION_REWARD_CIRCLE = -1000.0
SUCCESS_REWARD_GOAL = 1000.0
COLLISION_REWARD_AVOID = -250.0
SUCCESS_REWARD_AVOID = 0.0


# ------------------------------------------------------------ circular navigation
def orbit_distance_reward(d_e_m):
    """r1: closeness to the expected orbit."""
    d = np.abs(d_e_m)
    return np.exp(-5.0 * d) - 1.0 - 0.5 * d / 20.0


def orbit_progress_reward(theta_total_rad):
    """r2: accumulated circumnavigation angle, −1 at none, 0 at a full lap."""
    return np.abs(theta_total_rad) / (2.0 * math.pi) - 1.0


def orbit_weight(d_e_m):
    """γ_e = e^(−5·|d_e|) (eq. 18): 1 on the orbit, → 0 far from it."""
    return np.exp(-5.0 * np.abs(d_e_m))


def desired_heading_error(theta_e_rad, d_e_m):
    """θ_desire (eq. 17–20): deviation of the course from the one the orbit asks for.

    Far outside the orbit the course should point at the buoy (θ_e → 0), far inside
    away from it (θ_e → ±π), and on the orbit tangent to it (θ_e → ±π/2).
    """
    gamma = orbit_weight(d_e_m)
    theta_far = np.where(np.asarray(d_e_m) > 0, theta_e_rad, wrap_angle(np.asarray(theta_e_rad) - math.pi))
    theta_near = np.abs(theta_e_rad) - math.pi / 2.0
    return (1.0 - gamma) * np.abs(theta_far) + gamma * np.abs(theta_near)


def orbit_heading_reward(theta_e_rad, d_e_m):
    """r3: course against the weighted desired course."""
    t = desired_heading_error(theta_e_rad, d_e_m)
    return np.exp(-5.0 * t) - 1.0 - 0.5 * t / math.pi


def circle_reward(theta_e_rad, d_e_m, theta_total_rad):
    """r_c = r1 + 2·r2 + r3 (eq. 21)."""
    return orbit_distance_reward(d_e_m) + 2.0 * orbit_progress_reward(theta_total_rad) + orbit_heading_reward(theta_e_rad, d_e_m)


# ------------------------------------------------------------ goal-directed navigation
def goal_distance_reward(d_g_m):
    """r4: closeness to the goal."""
    d = np.abs(d_g_m)
    return np.exp(-1.0 * d) - 1.0 - 0.5 * d / 20.0


def goal_heading_reward(theta_e_rad):
    """r5: course towards the goal."""
    t = np.abs(theta_e_rad)
    return np.exp(-5.0 * t) - 1.0 - 0.5 * t / (2.0 * math.pi)


def goal_reward(theta_e_rad, d_g_m):
    """r_g = r4 + r5 (eq. 23)."""
    return goal_distance_reward(d_g_m) + goal_heading_reward(theta_e_rad)


# ------------------------------------------------------------ obstacle avoidance
def advance_reward(advance_m, best_advance_m):
    """r6 = (s − s_max)/3: progress along the locked reference beyond the best so far
    (positive while pushing forward, negative while behind the furthest point reached)."""
    return (np.asarray(advance_m) - best_advance_m) / 3.0


def lateral_offset_reward(lateral_offset_m):
    """r7: stay near the reference path."""
    d = np.abs(lateral_offset_m)
    return np.exp(-3.0 * d) - d / 1.0


def reference_heading_reward(heading_rad, reference_heading_rad):
    """r8: keep the locked reference heading."""
    t = np.abs(wrap_angle(np.asarray(heading_rad) - reference_heading_rad))
    return np.exp(-5.0 * t) - t / (math.pi / 6.0)


def colregs_reward(compliant):
    """r9: +1 while compliant, −1 otherwise."""
    return np.where(compliant, 1.0, -1.0)


def avoid_reward(advance_m, best_advance_m, lateral_offset_m, heading_rad, reference_heading_rad, compliant):
    """r_ao = r6 + 0.5·r7 + 0.5·r8 + r9 (eq. 31)."""
    return (advance_reward(advance_m, best_advance_m) + 0.5 * lateral_offset_reward(lateral_offset_m)
            + 0.5 * reference_heading_reward(heading_rad, reference_heading_rad) + colregs_reward(compliant))
