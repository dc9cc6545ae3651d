"""Closest approaches of the world simulator's objects to the own ship, for its record.

Between two ticks the own ship and an object are taken to move linearly, so the closest
approach is found on that segment, not only at the ticks (:func:`closest_on_segment`). The
same geometry tells whether the own ship's path between two ticks entered an encounter's
trigger circle (:func:`segment_enters`). :class:`ClosestApproach` keeps the running best of
one object: time, centre-to-centre and surface distances, and both positions then.
"""

from __future__ import annotations

import numpy as np

CLOSEST_APPROACH_REPORT_M = 2.0
"""A closest approach is announced once the obstacle is this much farther than at its closest."""


def closest_on_segment(rel0: np.ndarray, rel1: np.ndarray) -> tuple[float, float]:
    """(s in [0, 1], distance) minimising |rel0 + s·(rel1 − rel0)|: motion linear between ticks."""
    d = rel1 - rel0
    dd = float(d @ d)
    s = 0.0 if dd <= 0.0 else min(1.0, max(0.0, -float(rel0 @ d) / dd))
    return s, float(np.linalg.norm(rel0 + s * d))


def segment_enters(p0: np.ndarray | None, p1: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    """Whether the own ship's path from ``p0`` to ``p1`` comes within ``radius`` of ``centre``."""
    if p0 is None:
        return float(np.linalg.norm(p1 - centre)) <= radius
    return closest_on_segment(p0 - centre, p1 - centre)[1] <= radius


class ClosestApproach:
    """Running closest approach of one object to the own ship, with linear interpolation between ticks."""

    def __init__(self, radius_m: float):
        self.radius_m = radius_m
        self.best: dict | None = None
        self.reported = False
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, own_xy, object_xy)

    def update(self, t: float, own_xy: np.ndarray, obj_xy: np.ndarray) -> float:
        if self._prev is None:
            s, centre = 0.0, float(np.linalg.norm(obj_xy - own_xy))
            t_c, own_c, obj_c = t, own_xy, obj_xy
        else:
            t0, own0, obj0 = self._prev
            s, centre = closest_on_segment(obj0 - own0, obj_xy - own_xy)
            t_c, own_c, obj_c = t0 + s * (t - t0), own0 + s * (own_xy - own0), obj0 + s * (obj_xy - obj0)
        if self.best is None or centre < self.best["centre_m"]:
            self.best = {"t_s": float(t_c), "centre_m": centre, "surface_m": centre - self.radius_m,
                         "own_xy": [float(own_c[0]), float(own_c[1])],
                         "object_xy": [float(obj_c[0]), float(obj_c[1])]}
            self.reported = False
        self._prev = (t, own_xy.copy(), obj_xy.copy())
        return float(np.linalg.norm(obj_xy - own_xy))
