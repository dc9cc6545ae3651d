"""Standing off a buoy's orbit while traffic crosses it (COLREGs rule 8: early, substantial action,
and rule 8(e): take all way off where that helps).

A boat circling a buoy cannot keep clear of a vessel whose track crosses the orbit. Its turn to
starboard runs into the buoy it circles, and with the buoy on the other hand the next lap meets
the vessel again. So when a tracked vessel's straight track is about to cross the orbit, the
boat leaves the orbit for a stand-off point clear of every such track, stops there (throttle
neutral, rudder amidships), and goes back to the buoy once no tracked vessel will cross its
orbit. Pure functions of the tracks; the behaviour is :func:`runtime.decide.behaviours.stand_off`.

================================  ===========================================================
crossing                          a confirmed vessel track, moving at ≥ 0.3 m/s, whose straight
                                  track over the next ``stand_off_horizon_s`` (20 s) passes the
                                  buoy's centre closer than the orbit radius +
                                  ``stand_off_margin_m`` (2 m), or is that close now
stand-off point                   the nearest candidate that every moving vessel's track passes
                                  by the safe CPA + 1 m over the next 40 s (the farthest from
                                  them when none does). Candidates: where the boat comes to
                                  rest if it stops now, and 24 points on each of three rings
                                  2 m to ``stand_off_distance_m`` (6 m) outside the orbit; one
                                  within 3 m of where the boat comes to rest is where it stays,
                                  and counts no clearer than that. Chosen again when a
                                  vessel's track comes too near it
on the way                        the goal policy; a point more than 90° off the course is
                                  reached by a turn away from the nearest vessel
hold                              within 3 m of the point: throttle neutral, rudder amidships
avoidance                         during an avoidance manoeuvre the stand-off steers only when
                                  the straight course to the point opens from every vessel and,
                                  for a boat making 1 m/s or more, lies within 45° of its course
                                  over ground
end                               no crossing track for 2 s: back to the buoy (the lap restarts,
                                  as after any excursion off the band, eq. 11)
================================  ===========================================================
"""

from __future__ import annotations

import math

import numpy as np

from runtime.conventions import wrap_angle
from runtime.decide.plan import DecideConfig
from runtime.tracking import closest_point_of_approach

MIN_SPEED_MPS = 0.3
"""A track slower than this is not crossing anything (a buoy's shadow, a vessel at rest)."""
POINTS = 24
"""Candidate stand-off points around the buoy."""
LOOKAHEAD_S = 40.0
"""How far along each crossing track the candidates are judged."""
HOLD_WITHIN_M = 3.0
"""The boat stops this close to the stand-off point."""
STRAIGHT_WITHIN_RAD = math.radians(45.0)
"""During avoidance, a boat making way (:data:`MAKING_WAY_MPS`) is steered by the stand-off
only for a point this close to its course over ground."""
MAKING_WAY_MPS = 1.0
"""Slower than this, a boat turns nearly on the spot: any bearing is as good as the course."""
CLEAR_FOR_S = 2.0
"""No crossing track for this long ends the stand-off."""
CLEAR_MARGIN_M = 1.0
"""A stand-off point passes every crossing track by the safe CPA plus this."""
COAST_S = 1.5
"""A boat that stops comes to rest about this many seconds of its speed further on (surge lag)."""


def path_distance_m(point_xy, track_xy, velocity_xy, horizon_s: float) -> float:
    """Least distance between a fixed point and a track moving straight at ``velocity_xy`` over
    the next ``horizon_s`` seconds (the present distance when the track is opening)."""
    p = np.asarray(track_xy, dtype=float) - np.asarray(point_xy, dtype=float)
    cpa, tcpa = closest_point_of_approach(p, velocity_xy)
    if tcpa <= horizon_s:
        return cpa
    return float(math.hypot(*(p + np.asarray(velocity_xy, dtype=float) * horizon_s)))


def crossing_tracks(tracks, centre_xy, radius_m: float, cfg: DecideConfig) -> list:
    """The confirmed vessel tracks about to cross (or crossing) the orbit of ``radius_m`` round
    ``centre_xy``."""
    return [t for t in moving_vessels(tracks)
            if path_distance_m(centre_xy, (t.x_m, t.y_m), (t.vx_mps, t.vy_mps), cfg.stand_off_horizon_s)
            < radius_m + cfg.stand_off_margin_m]


def clearance_m(point_xy, crossing) -> float:
    """The least distance between ``point_xy`` and any crossing track over :data:`LOOKAHEAD_S`."""
    return min(path_distance_m(point_xy, (t.x_m, t.y_m), (t.vx_mps, t.vy_mps), LOOKAHEAD_S) for t in crossing)


def stand_off_point(boat_xy, boat_v_xy, centre_xy, radius_m: float, crossing, cfg: DecideConfig) -> np.ndarray:
    """Where the boat stops (module table): the nearest candidate clear of every crossing track
    by the safe CPA + :data:`CLEAR_MARGIN_M`; the one farthest from them when none is. The
    candidates: where the boat comes to rest if it stops now, and rings round the buoy."""
    rings = radius_m + np.array([2.0, 0.5 * cfg.stand_off_distance_m + 1.0, cfg.stand_off_distance_m])
    angles = np.arange(POINTS) * 2 * math.pi / POINTS
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    coast = np.asarray(boat_xy, dtype=float) + COAST_S * np.asarray(boat_v_xy, dtype=float)
    candidates = np.vstack([coast, np.asarray(centre_xy, dtype=float) + (rings[:, None, None] * unit[None]).reshape(-1, 2)])
    clearance = np.array([clearance_m(c, crossing) for c in candidates])
    near = np.hypot(*(candidates - coast).T)
    # a point within HOLD_WITHIN_M of where the boat comes to rest is where it stays: no clearer
    clearance[near < HOLD_WITHIN_M] = np.minimum(clearance[near < HOLD_WITHIN_M], clearance[0])
    clear = np.flatnonzero(clearance >= cfg.safe_cpa_m + CLEAR_MARGIN_M)
    if clear.size:
        return candidates[clear[np.argmin(near[clear])]]
    return candidates[int(np.argmax(clearance))]


def clear_ring_point(centre_xy, ring_m: float, preferred_xy, vessels, cfg: DecideConfig) -> np.ndarray:
    """The point ``ring_m`` from ``centre_xy`` nearest in angle to ``preferred_xy`` (on that
    ring) that every vessel track in ``vessels`` passes by the safe CPA + :data:`CLEAR_MARGIN_M`
    over :data:`LOOKAHEAD_S`; the farthest from them when none does (a re-approach point
    away from a vessel lingering beside the orbit)."""
    c = np.asarray(centre_xy, dtype=float)
    away = np.asarray(preferred_xy, dtype=float) - c
    start = math.atan2(away[1], away[0])
    steps = np.arange(POINTS) - POINTS // 2
    angles = start + steps * 2 * math.pi / POINTS
    candidates = c + ring_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if not vessels:
        return candidates[POINTS // 2]
    clearance = np.array([clearance_m(p, vessels) for p in candidates])
    clear = np.flatnonzero(clearance >= cfg.safe_cpa_m + CLEAR_MARGIN_M)
    if clear.size:
        return candidates[clear[np.argmin(np.abs(steps[clear]))]]
    return candidates[int(np.argmax(clearance))]


def moving_vessels(tracks) -> list:
    """The confirmed vessel tracks that move (:data:`MIN_SPEED_MPS` or faster)."""
    return [t for t in tracks if t.is_vessel and t.confirmed and t.speed_mps >= MIN_SPEED_MPS]


def turn_away(boat_xy, course_rad: float, vessels) -> float:
    """The way to turn for a stand-off point astern: +1 (port) when the nearest of ``vessels``
    lies to starboard of the course, else −1 (starboard, rule 8's preference, also with none)."""
    if not vessels:
        return -1.0
    near = min(vessels, key=lambda t: math.hypot(t.x_m - boat_xy[0], t.y_m - boat_xy[1]))
    rel_x, rel_y = near.x_m - boat_xy[0], near.y_m - boat_xy[1]
    to_port = math.cos(course_rad) * rel_y - math.sin(course_rad) * rel_x > 0.0
    return -1.0 if to_port else 1.0


def course_is_clear(boat_xy, point_xy, speed_mps: float, tracks, cfg: DecideConfig,
                    course_rad: float | None = None) -> bool:
    """True when the boat, going straight for ``point_xy`` at ``speed_mps`` (at rest once within
    :data:`HOLD_WITHIN_M` of it), passes every confirmed vessel track at the safe CPA or more
    within the action horizon: then the stand-off, not the avoidance policy, steers. With
    ``course_rad``, a point more than :data:`STRAIGHT_WITHIN_RAD` off that course is never
    clear (the turn onto the straight course sweeps ground the straight course does not)."""
    to_point = np.asarray(point_xy, dtype=float) - np.asarray(boat_xy, dtype=float)
    dist = float(math.hypot(*to_point))
    if course_rad is not None and dist >= HOLD_WITHIN_M \
            and abs(wrap_angle(math.atan2(to_point[1], to_point[0]) - course_rad)) > STRAIGHT_WITHIN_RAD:
        return False
    own_v = np.zeros(2) if dist < HOLD_WITHIN_M else to_point / dist * speed_mps
    for t in tracks:
        if not (t.is_vessel and t.confirmed):
            continue
        cpa, tcpa = closest_point_of_approach((t.x_m - boat_xy[0], t.y_m - boat_xy[1]),
                                              (t.vx_mps - own_v[0], t.vy_mps - own_v[1]))
        if cpa < cfg.safe_cpa_m and 0.0 < tcpa <= cfg.action_horizon_s:
            return False
    return True
