"""Straight-course geometry the decide unit's rules share: where a course passes a point, the
tangent entry of an orbit, the course after a steering lag, and masking a known buoy out of
a scan. Pure functions, world ENU metres and radians."""

from __future__ import annotations

import math

import numpy as np

from runtime import observations as ob
from runtime.conventions import wrap_angle
from runtime.decide.plan import BoatState
from runtime.radar_image import sanitize_ranges


HEADING_LEADS_BELOW_MPS = 0.5
"""Below this speed over ground (a quarter of cruise) the heading, not the velocity, says where
the boat is about to go: the velocity of a boat at rest or getting under way is the drift of
wind and current (0.26 m/s in our hull's 1 m/s wind), and it goes where its bow points."""


def pass_geometry(from_xy, direction_xy, point_xy) -> tuple[float, float]:
    """(distance ahead, distance abeam) of ``point_xy`` along the ray from ``from_xy`` in
    ``direction_xy`` (any length, not zero): where a straight course passes the point."""
    u = np.asarray(direction_xy, float) / float(np.hypot(*direction_xy))
    rel = np.asarray(point_xy, float) - np.asarray(from_xy, float)
    return float(rel @ u), abs(float(rel[0] * u[1] - rel[1] * u[0]))


def orbit_entry_point(boat_xy, centre_xy, radius_m: float, direction: str):
    """Tangent point of the orbit from the boat for a ``ccw`` or ``cw`` orbit, or None when the
    boat is inside (or on) the orbit. Flying straight at it, the boat meets the orbit moving
    along it in the requested sense, which is the sense the circle policy then keeps."""
    b, c = np.asarray(boat_xy, float), np.asarray(centre_xy, float)
    rel = b - c
    d = float(np.hypot(*rel))
    if d <= radius_m * 1.05:
        return None
    phi, beta = math.atan2(rel[1], rel[0]), math.acos(radius_m / d)
    for a in (phi + beta, phi - beta):
        t = c + radius_m * np.array([math.cos(a), math.sin(a)])
        v, r = t - b, t - c
        ccw = r[0] * v[1] - r[1] * v[0] > 0
        if ccw == (direction == "ccw"):
            return t
    return None


def course_after_lag(boat: BoatState, lag_s: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(position, velocity over ground) of the boat after ``lag_s`` at its present speed and
    yaw rate (a circular arc), then as it is now: the two courses the keep-out checks. The
    velocity points along the course over ground, or along the heading below
    :data:`HEADING_LEADS_BELOW_MPS`."""
    p, r = (boat.x_m, boat.y_m), boat.yaw_rate_rps
    speed = math.hypot(boat.vx_mps, boat.vy_mps)
    c0 = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad, HEADING_LEADS_BELOW_MPS)
    v = (speed * math.cos(c0), speed * math.sin(c0))
    if lag_s <= 0.0 or speed < 1e-9:
        return [(p, v)]
    c1 = c0 + r * lag_s
    if abs(r) < 1e-6:
        dx, dy = speed * lag_s * math.cos(c0), speed * lag_s * math.sin(c0)
    else:
        dx, dy = speed / r * (math.sin(c1) - math.sin(c0)), -speed / r * (math.cos(c1) - math.cos(c0))
    return [((p[0] + dx, p[1] + dy), (speed * math.cos(c1), speed * math.sin(c1))), (p, v)]


def mask_known_buoy(ranges_m, angles_rad, boat_xy, heading_rad, buoy_xy, mask_radius_m, range_max_m):
    """Remove returns that land within ``mask_radius_m`` of a known target buoy (no return instead)."""
    r = sanitize_ranges(ranges_m, range_max_m)
    world = np.asarray(angles_rad) + heading_rad
    end_x = boat_xy[0] + r * np.cos(world)
    end_y = boat_xy[1] + r * np.sin(world)
    on_buoy = np.hypot(end_x - buoy_xy[0], end_y - buoy_xy[1]) <= mask_radius_m
    return np.where(on_buoy & (r < range_max_m), range_max_m, r)


def lies_beyond(boat: BoatState, buoy_xy, target_xy, pass_m: float, turn_rad: float, abaft_rad: float) -> bool:
    """Would setting off for ``target_xy`` now take the boat across the buoy at ``buoy_xy``?
    Yes when the straight line to it passes the buoy closer than ``pass_m``, or when reaching
    it takes a turn of more than ``turn_rad`` towards the buoy's side of the course (a boat
    leaving an orbit turns on a radius of a metre or two: a large turn towards the buoy swings
    it across the orbit's inside even where the straight line is clear), unless the buoy
    bears more than ``abaft_rad`` from the course (well astern, off the turn's circle)."""
    p = np.array([boat.x_m, boat.y_m])
    towards = np.asarray(target_xy, float) - p
    span = float(np.hypot(*towards))
    if span < 1e-6:
        return False
    ahead, passing = pass_geometry(p, towards, buoy_xy)
    if 0.0 < ahead < span and passing < pass_m:
        return True
    course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
    ux, uy = math.cos(course), math.sin(course)
    to_buoy = np.asarray(buoy_xy, float) - p
    # course × offset is + for a point to port: the same sign puts buoy and target on one side
    same_side = (ux * to_buoy[1] - uy * to_buoy[0]) * (ux * towards[1] - uy * towards[0]) > 0.0
    turn = float(wrap_angle(math.atan2(towards[1], towards[0]) - course))
    buoy_off_bow = abs(float(wrap_angle(math.atan2(to_buoy[1], to_buoy[0]) - course)))
    return same_side and abs(turn) > turn_rad and buoy_off_bow <= abaft_rad
