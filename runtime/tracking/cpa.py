"""Closest point of approach between two vessels on straight courses at constant speed.

With the target at ``p`` relative to the own ship and moving at ``v`` relative to it, the
distance at time t is |p + v·t|; it is least at TCPA = −(p·v)/|v|², and that least distance
is the CPA. A negative TCPA means the closest point is past: the two are opening, and the
closest they will be from here on is the distance now, which is the CPA then returned.
"""

from __future__ import annotations

import math

import numpy as np

STILL_MPS = 1e-6
"""Relative speeds below this count as no relative motion (the distance never changes)."""


def closest_point_of_approach(rel_xy, rel_v_xy):
    """(CPA m, TCPA s) of a target at ``rel_xy`` (m) moving at ``rel_v_xy`` (m/s), both relative
    to the own ship. TCPA < 0: the closest point is past (opening), and the CPA is then the
    present distance. No relative motion: (present distance, +inf). Arrays (…, 2) give arrays
    (…) of both, broadcast together; a single pair of vectors gives two floats."""
    p = np.asarray(rel_xy, dtype=float)
    v = np.asarray(rel_v_xy, dtype=float)
    v2 = np.sum(v * v, axis=-1)
    still = v2 < STILL_MPS ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        tcpa = np.where(still, math.inf, -np.sum(p * v, axis=-1) / np.where(still, 1.0, v2))
    ahead = np.where(still, 0.0, np.maximum(tcpa, 0.0))
    cpa = np.linalg.norm(p + v * ahead[..., None], axis=-1)
    if np.ndim(cpa) == 0:
        return float(cpa), float(tcpa)
    return cpa, tcpa


def range_rate_mps(rel_xy, rel_v_xy) -> float:
    """d|p|/dt: negative while the target closes."""
    p = np.asarray(rel_xy, dtype=float)
    d = float(math.hypot(*p))
    return float(p @ np.asarray(rel_v_xy, dtype=float)) / d if d > 0 else 0.0
