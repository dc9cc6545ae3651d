"""One radar scan into detections: the returns grouped into objects, known buoys apart.

==================  =====================================================================
step                rule
==================  =====================================================================
returns             beams with a range below the scan's maximum (NaN, inf: none)
known buoys         a return within R_buoy + ``buoy_margin_m`` of a known buoy's centre
                    is that buoy's (its position is known: it is never a vessel); so is an
                    object whose centre lies within ``buoy_match_m`` of a buoy's centre
grouping            neighbouring beams whose points lie within ``join_max_m`` of each other,
                    with the same owner (a buoy, or none), are one object; the last beam
                    neighbours the first when the scan closes the circle
clutter             an object of fewer than ``min_returns`` returns is dropped (a single
                    beam is what a spurious return looks like)
centre              the nearest return pushed away from the own ship by half the visible
                    chord (a round hull seen from one side shows about its diameter)
==================  =====================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime import constants as C
from runtime.radar_image import CONTOUR_JOIN_MAX_M, sanitize_ranges, scan_to_points

MIN_RETURNS = 3
"""Returns an object needs to count (at 1° beams a 0.75 m hull at 10 m shows about 8)."""
BUOY_MARGIN_M = 0.4
"""A return this far outside a known buoy's surface is still the buoy's (pose and survey
error); a vessel passing closer than this loses those returns to the buoy."""
BUOY_MATCH_M = 1.2
"""An object whose estimated centre lies this close to a known buoy's centre is that buoy
(returns displaced by pose/scan misalignment): a vessel's hull (0.75 m) cannot be there
beside a 0.8 m buoy without overlapping it."""
MAX_HALF_CHORD_M = 2.0
"""The half chord used to place a centre is capped here (a long object, a wall of clutter)."""


@dataclass(frozen=True)
class Detection:
    """One object in one scan, world ENU metres."""

    x_m: float
    y_m: float
    """Estimated centre."""
    range_m: float
    """Nearest return from the own ship."""
    chord_m: float
    """Distance between the object's first and last return."""
    returns: int
    buoy_index: int | None = None
    """The known buoy these returns lie on, or None (a vessel or anything unknown)."""


def _closes(angles: np.ndarray) -> bool:
    """Does the last beam neighbour the first (a full circle of evenly spaced beams)?"""
    if angles.size < 3:
        return False
    span = float(angles[-1] - angles[0])
    step = span / (angles.size - 1)
    return step > 0 and 2 * math.pi - span <= 1.5 * step


def _owners(points: np.ndarray, buoy_xy: np.ndarray, radius_m: float) -> np.ndarray:
    if buoy_xy.size == 0:
        return np.full(len(points), -1)
    dist = np.hypot(points[:, None, 0] - buoy_xy[None, :, 0], points[:, None, 1] - buoy_xy[None, :, 1])
    nearest = np.argmin(dist, axis=1)
    return np.where(dist[np.arange(len(points)), nearest] <= radius_m, nearest, -1)


def _buoy_at(centre: np.ndarray, buoys: np.ndarray, within_m: float) -> int | None:
    if buoys.size == 0:
        return None
    d = np.hypot(buoys[:, 0] - centre[0], buoys[:, 1] - centre[1])
    k = int(np.argmin(d))
    return k if d[k] <= within_m else None


def _groups(valid: np.ndarray, points: np.ndarray, owner: np.ndarray, join_max_m: float, closes: bool):
    """Runs of beam indices, each one object."""
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return []
    gap = np.hypot(*(points[idx[1:]] - points[idx[:-1]]).T)
    joined = (np.diff(idx) == 1) & (owner[idx[1:]] == owner[idx[:-1]]) & (gap <= join_max_m)
    runs = [r.tolist() for r in np.split(idx, np.flatnonzero(~joined) + 1)]
    first, last = runs[0], runs[-1]
    n = len(valid)
    if closes and len(runs) > 1 and first[0] == 0 and last[-1] == n - 1 and owner[0] == owner[n - 1] \
            and math.dist(points[0], points[n - 1]) <= join_max_m:
        runs = [last + first] + runs[1:-1]
    return runs


def detect(ranges_m, angles_rad, pose, range_max_m: float, buoy_xy=(), *,
           buoy_radius_m: float = C.BUOY_RADIUS_M, buoy_margin_m: float = BUOY_MARGIN_M,
           join_max_m: float = CONTOUR_JOIN_MAX_M, min_returns: int = MIN_RETURNS,
           buoy_match_m: float = BUOY_MATCH_M) -> list[Detection]:
    """The objects in one scan (see the module docstring). ``pose``: own ship (x, y, heading)
    when the scan was taken; ``buoy_xy``: the known buoys' centres (K, 2)."""
    x0, y0, heading = pose
    angles = np.asarray(angles_rad, dtype=float)
    r = sanitize_ranges(ranges_m, range_max_m)
    valid = r < range_max_m
    points = scan_to_points(r, angles, heading) + np.array([x0, y0])
    buoys = np.asarray(buoy_xy, dtype=float).reshape(-1, 2)
    owner = _owners(points, buoys, buoy_radius_m + buoy_margin_m)
    out = []
    for run in _groups(valid, points, owner, join_max_m, _closes(angles)):
        if len(run) < min_returns:
            continue
        pts, rng = points[run], r[run]
        k = int(owner[run[0]])
        if k >= 0:
            out.append(Detection(float(buoys[k, 0]), float(buoys[k, 1]), float(rng.min()),
                                 float(math.dist(pts[0], pts[-1])), len(run), k))
            continue
        chord = float(math.dist(pts[0], pts[-1]))
        nearest = pts[int(np.argmin(rng))]
        away = pts.mean(axis=0) - np.array([x0, y0])
        away /= max(float(np.hypot(*away)), 1e-9)
        centre = nearest + min(chord / 2, MAX_HALF_CHORD_M) * away
        k = _buoy_at(centre, buoys, buoy_match_m)
        if k is not None:   # no hull fits there beside the buoy: the buoy, seen off its place
            out.append(Detection(float(buoys[k, 0]), float(buoys[k, 1]), float(rng.min()), chord, len(run), k))
            continue
        out.append(Detection(float(centre[0]), float(centre[1]), float(rng.min()), chord, len(run)))
    return _one_per_buoy(out)


def _one_per_buoy(detections: list[Detection]) -> list[Detection]:
    """A buoy's returns split across objects (some within its margin, some off it) are one
    detection of that buoy."""
    by_buoy: dict[int, Detection] = {}
    rest = []
    for d in detections:
        if d.buoy_index is None:
            rest.append(d)
        elif d.buoy_index in by_buoy:
            b = by_buoy[d.buoy_index]
            by_buoy[d.buoy_index] = Detection(b.x_m, b.y_m, min(b.range_m, d.range_m), max(b.chord_m, d.chord_m),
                                              b.returns + d.returns, d.buoy_index)
        else:
            by_buoy[d.buoy_index] = d
    return rest + [by_buoy[k] for k in sorted(by_buoy)]
