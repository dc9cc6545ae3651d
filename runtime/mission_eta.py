"""How much of the mission is left: the path still to fly, and the time it takes at the boat's speed.

The path is the plan's, as the decide unit flies it: to the orbit of the buoy being inspected
(straight to its ring), the arc of that orbit still to go (laps × 2π − |θ_total|, times R),
then for each later buoy the leg from ring to ring and a whole orbit, then from the last ring
home. A detour round traffic or a re-approach is not foreseen, so the estimate is a lower
bound that the progress lines correct as the mission goes. Pure: plan and state in, metres out.
"""

from __future__ import annotations

import math

import numpy as np

PROGRESS_LEGEND = ("progress, every 10 s: [vehicle clock] · the module steering · the target (buoy n of N, θ: the "
                   "angle flown round it) · the boat in the mission's frame (east, north) · the nearest radar return "
                   "once the target buoy is masked (clear: none in range) · mission time flown, ~ time left (the "
                   "plan's path at the boat's speed; detours not foreseen)")
CRUISE_SPEED_GUESS_MPS = 2.0
"""The speed the time-left estimate starts from (the policies' training speed), until the boat's own is known."""
MIN_SPEED_MPS = 0.5
"""Below this the boat is not making way; the estimate uses this speed instead of dividing by ~0."""


def remaining_path_m(plan, phase: str, buoy_index: int, theta_total_rad: float, boat_xy) -> float:
    """Metres left to fly from ``boat_xy`` (local ENU) in ``phase`` (``circle``, ``home``, ``done``)."""
    boat = np.asarray(boat_xy, float)
    home = np.asarray(plan.home_xy, float)
    if phase == "done":
        return 0.0
    if phase != "circle":
        return float(np.hypot(*(home - boat)))
    centres, radii, laps = np.asarray(plan.buoy_xy, float), np.asarray(plan.orbit_radius_m, float), plan.laps
    i = int(buoy_index)
    to_ring = max(0.0, float(np.hypot(*(centres[i] - boat))) - radii[i])
    arc = max(0.0, 2 * math.pi * int(laps[i]) - abs(theta_total_rad)) * radii[i]
    path = to_ring + arc
    for j in range(i + 1, len(centres)):
        leg = float(np.hypot(*(centres[j] - centres[j - 1])))
        path += max(0.0, leg - radii[j - 1] - radii[j]) + 2 * math.pi * int(laps[j]) * radii[j]
    return path + max(0.0, float(np.hypot(*(home - centres[-1]))) - radii[-1])


def remaining_time_s(path_m: float, speed_mps: float) -> float:
    return path_m / max(speed_mps, MIN_SPEED_MPS)


def clock_text(seconds: float) -> str:
    """``1 min 05 s`` / ``42 s``: for a person reading a progress line."""
    s = int(round(max(0.0, seconds)))
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"
