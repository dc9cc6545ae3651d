"""Simulated 360° radar: exact ray–circle intersection (paper §3.3.1, Figure 10).

The radar is fixed to the hull: ``n_beams`` beams over 360°, beam ``i`` at body angle
``i·2π/n_beams`` counter-clockwise from the bow (beam 0 along the bow), each reading the
distance to the first circle it meets within ``[0, range_max_m]``; a beam with no return
reads ``range_max_m`` (docs/interfaces.md). Obstacle vessels and buoys are circles.

Semantics shared by :func:`cast_radar` and :func:`cast_radar_loop`:

- a ray hits a circle at the smallest ``t ≥ 0`` with ``|t·u − c| = R``; circles behind
  the ray (only negative ``t``) are not seen; a grazing (tangent) ray counts as a hit;
- a vessel whose origin is inside or on any active circle reads 0 on **every** beam
  (it has collided; the §3.3.1 failure test ``d < R_usv`` then fires on all beams);
- ``active`` masks padded objects out; ``M = 0`` objects gives ``range_max_m`` everywhere.
"""

from __future__ import annotations

import math

import numpy as np

from runtime.constants import RADAR_BEAMS, RADAR_RANGE_M


def beam_angles(n_beams: int) -> np.ndarray:
    """Body-frame beam angles (rad), counter-clockwise from the bow: ``i·2π/n_beams``."""
    if n_beams < 1:
        raise ValueError(f"n_beams must be >= 1, got {n_beams}")
    return np.arange(n_beams) * (2.0 * math.pi / n_beams)


def _broadcast_inputs(position_xy, heading_rad, centers_xy, radii_m, active):
    """Arrays of shapes (N,2), (N,), (N,M,2), (N,M), (N,M) bool from the accepted forms."""
    position = np.atleast_2d(np.asarray(position_xy, dtype=float))
    n = position.shape[0]
    heading = np.broadcast_to(np.asarray(heading_rad, dtype=float), (n,))
    centers = np.asarray(centers_xy, dtype=float)
    if centers.ndim < 3:
        centers = centers.reshape(1, -1, 2)
    centers = np.broadcast_to(centers, (n, centers.shape[1], 2))
    m = centers.shape[1]
    radii = np.broadcast_to(np.asarray(radii_m, dtype=float), (n, m))
    mask = np.ones((n, m), bool) if active is None else np.broadcast_to(np.asarray(active, bool), (n, m))
    return position, heading, centers, radii, mask


def cast_radar(position_xy, heading_rad, centers_xy, radii_m, n_beams: int = RADAR_BEAMS,
               range_max_m: float = RADAR_RANGE_M, active=None) -> np.ndarray:
    """Ranges (N, n_beams) in metres for N vessels among M circles, vectorised (§3.3.1).

    ``position_xy`` (N,2) and ``heading_rad`` (N,) in the world frame (ENU, ψ CCW from east);
    ``centers_xy`` (N,M,2) or (M,2); ``radii_m`` (N,M), (M,) or scalar; ``active`` optional
    bool (N,M) or (M,) marking which objects exist. See the module docstring for semantics.

    Per vessel–object pair the centre is expressed in the body frame, ``c_b``; along beam
    direction ``u`` the hit distance is ``t = u·c_b − sqrt((u·c_b)² − (|c_b|² − R²))``, all
    beams at once as one matrix product. A miss is a negative discriminant: outside the
    circle (``|c_b|² > R²``) that covers circles behind the ray once ``u·c_b`` is clamped
    at 0, and masked-out objects, whose ``|c_b|² − R²`` is set to infinity.
    """
    position, heading, centers, radii, mask = _broadcast_inputs(
        position_xy, heading_rad, centers_xy, radii_m, active)
    n, m = radii.shape
    rel = centers - position[:, None, :]
    cos_h, sin_h = np.cos(heading)[:, None], np.sin(heading)[:, None]
    x_body = rel[..., 0] * cos_h + rel[..., 1] * sin_h
    y_body = rel[..., 1] * cos_h - rel[..., 0] * sin_h
    dist_sq = x_body * x_body + y_body * y_body
    c_term = dist_sq - radii * radii                     # |c|² − R²: ≤ 0 means inside
    inside = (mask & (c_term <= 0.0)).any(axis=1)
    c_term = np.where(mask, c_term, np.inf)

    angles = beam_angles(n_beams)
    directions = np.stack([np.cos(angles), np.sin(angles)])          # (2, B)
    along = (np.stack([x_body, y_body], axis=-1).reshape(n * m, 2) @ directions).reshape(n, m, n_beams)
    np.maximum(along, 0.0, out=along)                    # behind the ray: a certain miss below
    with np.errstate(invalid="ignore"):                  # sqrt of a negative discriminant: NaN, a miss
        root = np.multiply(along, along)
        root -= c_term[..., None]
        np.sqrt(root, out=root)
        t = np.subtract(along, root, out=along)
    ranges = np.fmin.reduce(t, axis=1, initial=range_max_m)   # fmin skips the NaN misses
    ranges[inside] = 0.0
    return ranges


def cast_radar_loop(position_xy, heading_rad, centers_xy, radii_m, n_beams: int = RADAR_BEAMS,
                    range_max_m: float = RADAR_RANGE_M, active=None) -> np.ndarray:
    """Reference implementation of :func:`cast_radar`: plain loops over vessels, beams, objects."""
    position, heading, centers, radii, mask = _broadcast_inputs(
        position_xy, heading_rad, centers_xy, radii_m, active)
    n, m = radii.shape
    ranges = np.full((n, n_beams), float(range_max_m))
    for k in range(n):
        px, py = position[k]
        objects = [(centers[k, j, 0] - px, centers[k, j, 1] - py, radii[k, j]) for j in range(m) if mask[k, j]]
        if any(cx * cx + cy * cy <= r * r for cx, cy, r in objects):
            ranges[k] = 0.0
            continue
        for i in range(n_beams):
            angle = heading[k] + i * 2.0 * math.pi / n_beams
            ux, uy = math.cos(angle), math.sin(angle)
            for cx, cy, r in objects:
                along = ux * cx + uy * cy
                disc = along * along - (cx * cx + cy * cy - r * r)
                if disc < 0.0:
                    continue
                t = along - math.sqrt(disc)
                if 0.0 <= t < ranges[k, i]:
                    ranges[k, i] = t
    return ranges
