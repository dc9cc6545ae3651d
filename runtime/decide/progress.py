"""Mission progress: the first thing the unit does each tick, before any behaviour bids.

* Inspection (paper §3.2.3, eq. 11): θ_total of the buoy being circled; the buoy is done
  when the progress in the requested sense reaches laps·2π − E_c (a full lap the other
  way also ends it, with a warning, so the mission always goes on). A buoy that asks for
  ``cw``/``ccw`` while the orbit builds up 0.5 rad the wrong way has the circle policy's
  world mirrored (once per buoy).
* Off the band: a full lap around the buoy off the orbit band with θ_total stuck at 0 sets
  a re-approach point 10 m outside the orbit. For a buoy that asks for a sense, the circle
  policy's world is also mirrored then (once per buoy): a policy that cannot hold the orbit
  in that sense holds the other one, mirrored.
* The sense the unmirrored circle policy settles into is remembered from any buoy it
  inspects, so a later buoy that asks for the other sense starts mirrored.
* Departure watch: after a buoy, while the next target lies beyond it, the boat goes on
  round its orbit (at most one more lap).
* Home: reached within E_g after the last buoy (§3.2.1).
"""

from __future__ import annotations

import math

import numpy as np

from runtime import constants as C
from runtime import observations as ob
from runtime.conventions import wrap_angle
from runtime.decide.geometry import lies_beyond
from runtime.decide.plan import CIRCLE, DONE, HOME, BoatState, DecideConfig, MissionPlan
from runtime.decide.state import DecideState


def next_leg_crosses(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, k: int) -> bool:
    """Would the leg to the current target take the boat across buoy ``k``?"""
    return lies_beyond(boat, plan.buoy_xy[k], s.target_xy(plan), cfg.static_pass_m, cfg.departure_turn_rad,
                       cfg.departure_abaft_rad)


def update_inspection(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState,
                      events: list[str]) -> None:
    """θ_total of the buoy being circled (θ_total keeps counting during avoidance, eq. 11),
    the mirrored world for a requested sense, and the end of the buoy's inspection."""
    if s.phase != CIRCLE:
        return
    k = s.buoy_index
    bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, *plan.buoy_xy[k])
    d_e = float(d - plan.orbit_radius_m[k])
    s.orbit.update(float(bearing), d_e)
    s.orbit.update_trim(boat.t_s, d_e, cfg.orbit_trim_time_constant_s, cfg.orbit_trim_limit_m, cfg.orbit_trim_band_m,
                        settled=not (s.entering or s.avoiding or s.reapproach_xy is not None)
                        and abs(s.orbit.theta_total_rad) >= cfg.orbit_trim_after_rad)
    watch_off_band(s, plan, cfg, boat, float(bearing), float(d), events)
    wanted = plan.direction(k)
    theta = s.orbit.theta_total_rad
    done = int(plan.laps[k]) * 2 * math.pi - C.ORBIT_ANGLE_TOLERANCE_RAD
    progress = abs(theta) if wanted == "either" else (theta if wanted == "ccw" else -theta)
    if wanted != "either" and progress < -0.5 and s.mirror_flips < 1 and not s.entering:
        if not s.mirrored:
            s.preferred_sense = "cw" if wanted == "ccw" else "ccw"
        s.mirrored = not s.mirrored
        s.mirror_flips += 1
        s.orbit = ob.OrbitProgress()
        theta, progress = 0.0, 0.0
        events.append(f"orbiting {plan.buoy_ids[k]} the wrong way: circle policy "
                      f"{'mirrored' if s.mirrored else 'unmirrored'}")
    if progress >= done or abs(theta) >= done:
        flown = "ccw" if theta > 0 else "cw"
        if not s.mirrored and s.preferred_sense is None:
            s.preferred_sense = flown                # the sense the policy itself settled into
        events.append(f"buoy {plan.buoy_ids[k]} inspected ({theta:+.2f} rad, {flown})"
                      + ("" if progress >= done else f"; warning: {wanted} was requested"))
        finish_buoy(s, plan, cfg, boat, events)


def finish_buoy(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, events: list[str]) -> None:
    """On to the next buoy (or home); leave the one just inspected round its orbit when the
    next target lies beyond it."""
    s.buoy_index += 1
    s.orbit = ob.OrbitProgress()
    s.entering = True
    s.reapproach_xy, s.off_band_rad, s.off_band_bearing = None, 0.0, None
    s.mirror_flips = 0
    flown_mirrored = s.mirrored
    n = len(plan.buoy_ids)
    s.mirrored = s.starts_mirrored(plan)
    # the inspected buoy turns from masked target into an obstacle: its sudden appearance is
    # not a closing obstacle, so the closing-speed history restarts
    s.min_ranges.clear()
    if s.buoy_index >= n:
        s.phase = HOME
    done_k = s.buoy_index - 1
    s.last_inspected, s.departing_rad = done_k, 0.0
    s.departing_sign = -1.0 if flown_mirrored else 1.0   # the sense just flown round it
    if next_leg_crosses(s, plan, cfg, boat, done_k):
        s.departing, s.departing_rad, s.departing_bearing = done_k, 0.0, None
        events.append(f"leaving buoy {plan.buoy_ids[done_k]} round its orbit: the next target lies beyond it")


def watch_off_band(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, bearing: float, d: float,
                   events: list[str]) -> None:
    """Count the angle flown around the buoy while off the orbit band (and near the orbit)
    with no lasting progress (|θ_total| within :attr:`DecideConfig.reapproach_progress_rad`:
    brief passes through the band that eq. 11 resets do not count); past
    :attr:`DecideConfig.reapproach_after_rad` set a re-approach point."""
    k = s.buoy_index
    radius = float(plan.orbit_radius_m[k])
    near = abs(d - radius) < radius    # circling the buoy, not still on the way to it
    if s.entering or s.reapproach_xy is not None or s.avoiding or not near \
            or abs(s.orbit.theta_total_rad) > cfg.reapproach_progress_rad:
        s.off_band_rad, s.off_band_bearing = 0.0, None
        return
    if s.off_band_bearing is not None:
        s.off_band_rad += abs(float(wrap_angle(bearing - s.off_band_bearing)))
    s.off_band_bearing = bearing
    if s.off_band_rad >= cfg.reapproach_after_rad:
        centre = plan.buoy_xy[k]
        away = np.array([boat.x_m, boat.y_m]) - centre
        away = away / max(float(np.hypot(*away)), 1e-6)
        s.reapproach_xy = centre + (radius + cfg.reapproach_distance_m) * away
        s.reapproaches += 1
        s.off_band_rad, s.off_band_bearing = 0.0, None
        wanted = plan.direction(k)
        if wanted != "either" and s.mirror_flips < 1:
            if not s.mirrored:
                s.preferred_sense = "cw" if wanted == "ccw" else "ccw"
            s.mirrored = not s.mirrored
            s.mirror_flips += 1
            events.append(f"{plan.buoy_ids[k]} not held {wanted}: circle policy "
                          f"{'mirrored' if s.mirrored else 'unmirrored'} for the re-approach")
        events.append(f"a lap around buoy {plan.buoy_ids[k]} off the orbit band "
                      f"(|d_e| {abs(d - radius):.2f} m > {C.ORBIT_TOLERANCE_M} m): re-approaching from "
                      f"({s.reapproach_xy[0]:.1f}, {s.reapproach_xy[1]:.1f})")


def check_home(s: DecideState, plan: MissionPlan, boat: BoatState, events: list[str]) -> bool:
    """True once the mission is complete: home within E_g after the last buoy."""
    if s.phase == HOME and math.hypot(boat.x_m - plan.home_xy[0], boat.y_m - plan.home_xy[1]) < C.GOAL_TOLERANCE_M:
        s.phase = DONE
        events.append("home reached")
    return s.phase == DONE


def watch_departure(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState,
                    events: list[str]) -> None:
    """Start, go on with or end the departure round the buoy just inspected."""
    if s.departing is None and s.last_inspected is not None:
        k = s.last_inspected
        d_k = math.hypot(boat.x_m - plan.buoy_xy[k][0], boat.y_m - plan.buoy_xy[k][1])
        if d_k > float(plan.orbit_radius_m[k]) + 3.0:
            s.last_inspected = None            # away from it: an ordinary obstacle from now on
        elif s.departing_rad < 2 * math.pi and next_leg_crosses(s, plan, cfg, boat, k):
            s.departing, s.departing_bearing = k, None   # drifted back in front of the next leg
            events.append(f"buoy {plan.buoy_ids[k]} lies between the boat and its next target again: "
                          "going on round it")
    if s.departing is None:
        return
    k = s.departing
    b_k, _ = ob.goal_bearing(boat.x_m, boat.y_m, *plan.buoy_xy[k])
    if s.departing_bearing is not None:
        s.departing_rad += abs(float(wrap_angle(float(b_k) - s.departing_bearing)))
    s.departing_bearing = float(b_k)
    if not next_leg_crosses(s, plan, cfg, boat, k) or s.departing_rad >= 2 * math.pi:
        events.append(f"clear of buoy {plan.buoy_ids[k]}: on to "
                      + (f"buoy {plan.buoy_ids[s.buoy_index]}" if s.phase == CIRCLE else "home"))
        s.departing = None
