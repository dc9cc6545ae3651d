"""Obstacle vessels and buoys as circles (paper §3.3.1), batched over N worlds × M objects.

Obstacle vessels keep course and speed here (the paper's obstacles hold a constant heading,
§4.2.3; behaviours towards the own ship are :mod:`sitl.traffic`); buoys are static. Both are circles the radar sees (see :mod:`sitl.radar`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.constants import BUOY_RADIUS_M, OBSTACLE_RADIUS_M


@dataclass
class Circles:
    """M circles in each of N worlds: centres (N, M, 2) m, velocities (N, M, 2) m/s, radii (N, M) m.

    ``active`` (N, M) marks which slots hold an object, so worlds with different object
    counts share one padded array.
    """

    centers_xy: np.ndarray
    velocities_xy: np.ndarray
    radii_m: np.ndarray
    active: np.ndarray

    @classmethod
    def empty(cls, n_worlds: int, n_slots: int) -> "Circles":
        return cls(np.zeros((n_worlds, n_slots, 2)), np.zeros((n_worlds, n_slots, 2)),
                   np.zeros((n_worlds, n_slots)), np.zeros((n_worlds, n_slots), dtype=bool))

    def advanced(self, dt_s: float) -> "Circles":
        """Constant-velocity motion over ``dt_s``."""
        return Circles(self.centers_xy + self.velocities_xy * dt_s, self.velocities_xy, self.radii_m, self.active)

    def concat(self, other: "Circles") -> "Circles":
        """Objects of both sets, side by side on the slot axis."""
        return Circles(*(np.concatenate([a, b], axis=1) for a, b in
                         zip((self.centers_xy, self.velocities_xy, self.radii_m, self.active),
                             (other.centers_xy, other.velocities_xy, other.radii_m, other.active))))

    def clearance_m(self, position_xy: np.ndarray) -> np.ndarray:
        """Distance from each world's point (N, 2) to the nearest active circle surface (inf if none)."""
        d = np.linalg.norm(self.centers_xy - position_xy[:, None, :], axis=-1) - self.radii_m
        return np.where(self.active, d, np.inf).min(axis=1, initial=np.inf)


def buoys(centers_xy, radius_m: float = BUOY_RADIUS_M) -> Circles:
    """Static buoys; ``centers_xy`` (N, M, 2)."""
    c = np.asarray(centers_xy, dtype=float)
    return Circles(c, np.zeros_like(c), np.full(c.shape[:2], radius_m), np.ones(c.shape[:2], dtype=bool))


def obstacle_vessels(centers_xy, headings_rad, speeds_mps, radius_m=OBSTACLE_RADIUS_M) -> Circles:
    """Obstacle vessels holding course ``headings_rad`` (ENU) at ``speeds_mps``; arrays (N, M)."""
    c = np.asarray(centers_xy, dtype=float)
    h, s = np.asarray(headings_rad, dtype=float), np.asarray(speeds_mps, dtype=float)
    vel = np.stack([s * np.cos(h), s * np.sin(h)], axis=-1)
    return Circles(c, vel, np.broadcast_to(np.asarray(radius_m, dtype=float), c.shape[:2]).copy(),
                   np.ones(c.shape[:2], dtype=bool))


ENCOUNTERS = ("overtaking", "head_on", "right_crossing", "left_crossing")
"""The four COLREGs encounters of §3.3.1, seen from the own ship."""


def encounter_course(encounter: str, own_heading_rad: float, course_offset_rad: float = 0.0) -> float:
    """Obstacle course (ENU) for an encounter, plus ``course_offset_rad``: head-on the
    reciprocal of the own heading; overtaking (the own ship overtakes) the same heading;
    right-crossing the own heading + 90° (it comes from starboard and crosses right to
    left); left-crossing the own heading − 90° (from port, left to right)."""
    base = {"head_on": math.pi, "overtaking": 0.0, "right_crossing": math.pi / 2, "left_crossing": -math.pi / 2}
    if encounter not in base:
        raise ValueError(f"unknown encounter {encounter!r}; expected one of {ENCOUNTERS}")
    return own_heading_rad + base[encounter] + course_offset_rad


def collision_course_start(own_xy, own_heading_rad: float, own_speed_mps: float, course_rad: float,
                           speed_mps: float, distance_m: float, miss_m: float = 0.0) -> np.ndarray:
    """Where an obstacle holding ``course_rad`` at ``speed_mps`` must start, ``distance_m``
    from the own ship, so that — both holding course and speed — it passes ``miss_m``
    (signed, left of the relative track) from the own ship's position: a collision
    course when ``miss_m`` is 0."""
    v_rel = np.array([speed_mps * math.cos(course_rad) - own_speed_mps * math.cos(own_heading_rad),
                      speed_mps * math.sin(course_rad) - own_speed_mps * math.sin(own_heading_rad)])
    norm = float(np.linalg.norm(v_rel))
    if norm < 1e-6:
        raise ValueError("obstacle and own ship move alike: no encounter")
    d = v_rel / norm
    return np.asarray(own_xy, dtype=float) - d * distance_m + miss_m * np.array([-d[1], d[0]])
