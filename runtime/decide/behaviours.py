"""The behaviours that bid for the helm, highest priority first. Each makes one small
decision per tick: a :class:`Proposal` (the module, its inputs encoded exactly as in
training, and why) or None to let the next one bid. The unit takes the first bid
(:class:`runtime.decide.unit.DecideAndEncode`); the keep-out constraint stands apart
(:mod:`runtime.decide.keep_out`).

1. :func:`stand_off` — off the orbit and stopped, while traffic crosses it; during an
   avoidance manoeuvre only when its own course opens from every vessel.
2. :func:`avoidance` — the avoidance policy on the §3.4 local frame and radar image.
3. :func:`departure` — the circle policy round the buoy just inspected, while the next
   target lies beyond it.
4. :func:`reapproach` — the goal policy to a point outside the orbit, after a lap off the band.
5. :func:`orbit_entry` — the goal policy to the tangent entry of a ``cw``/``ccw`` orbit.
6. :func:`orbit` — the circle policy round the target buoy on its §3.2.3 state.
7. :func:`return_home` — the goal policy home on its §3.2.3 state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime import observations as ob
from runtime.decide import stand_off as so
from runtime.decide.detection import RadarPicture
from runtime.decide.geometry import orbit_entry_point
from runtime.decide.plan import CIRCLE, HOLD, BoatState, DecideConfig, MissionPlan, Proposal
from runtime.decide.state import DecideState


@dataclass(frozen=True)
class Situation:
    """What every behaviour reads this tick."""

    plan: MissionPlan
    cfg: DecideConfig
    boat: BoatState
    radar: RadarPicture
    course_rad: float
    """Course over ground."""
    target_xy: np.ndarray
    target_bearing_rad: float
    target_distance_m: float


def _goal_to(sit: Situation, point_xy, reason: str, turn_sign: float = 0.0) -> Proposal:
    """The goal policy to ``point_xy``. ``turn_sign`` +1 (port) or −1 (starboard): a point more
    than 90° off the course is reached turning that way, the long way round if need be (the
    policy sees it just short of dead astern on that side); 0: the policy's own way."""
    b = sit.boat
    bearing, dist = ob.goal_bearing(b.x_m, b.y_m, point_xy[0], point_xy[1])
    theta_e = ob.heading_error(sit.course_rad, bearing)   # + : the point lies to starboard
    if turn_sign and abs(theta_e) > math.pi / 2 and theta_e * turn_sign > 0:
        theta_e = -turn_sign * (math.pi - 0.01)
    obs = ob.goal_observation(theta_e, dist, b.yaw_rate_rps)
    return Proposal("goal", {"obs": obs[None]}, reason)


def avoidance(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """The avoidance policy sees the motion vector in the frame locked at the manoeuvre's start
    and the radar image drawn θ_ref up (§3.4, eq. 28–29; §3.3.3). A manoeuvre longer than the
    training horizon re-locks the reference, as a new training episode would start. Flown
    mirrored (image flipped, motion mirrored, rudder negated) when a buoy lay to starboard."""
    if not s.avoiding:
        return None
    radar, boat = sit.radar, sit.boat
    if radar.ranges_m is None:
        events.append("radar blind during avoidance")
        return Proposal(HOLD, {}, "radar blind during avoidance", safety_stop="radar blind during avoidance")
    if s.avoid_steps >= sit.cfg.avoid_horizon_steps:
        s.lock_reference(boat.x_m, boat.y_m, boat.heading_rad)
        events.append("avoidance horizon reached: reference re-locked")
    s.avoid_steps += 1
    x_ref, y_ref, theta_ref = s.reference
    motion = ob.to_local_frame(boat.x_m, boat.y_m, boat.heading_rad, boat.vx_mps, boat.vy_mps,
                               boat.yaw_rate_rps, x_ref, y_ref, theta_ref)
    image = s.encoder.encode(radar.ranges_m, radar.scan.angles_rad, boat.heading_rad, theta_ref)
    if s.avoid_mirrored:   # drawn θ_ref up about the centre column: a flip mirrors the world
        image, motion = np.ascontiguousarray(image[:, ::-1]), ob.mirror_local_motion(motion)
    return Proposal("avoid", {"radar_image": image[None, None], "motion": motion[None]},
                    f"approaching obstacle at {radar.min_range_m:.1f} m", rudder_sign=-1.0 if s.avoid_mirrored else 1.0)


def stand_off(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """Off the orbit to the stand-off point while a tracked vessel crosses it, stopped there;
    back to the buoy once none does (:mod:`runtime.decide.stand_off`). Only near the buoy
    being circled."""
    if not sit.cfg.stand_off or s.phase != CIRCLE:
        s.stand_off_xy = None
        return None
    plan, boat, k, cfg = sit.plan, sit.boat, s.buoy_index, sit.cfg
    centre, radius = plan.buoy_xy[k], float(plan.orbit_radius_m[k])
    near = sit.target_distance_m < radius + cfg.stand_off_distance_m + so.HOLD_WITHIN_M
    crossing = so.crossing_tracks(sit.radar.tracks, centre, radius, cfg) if near or s.stand_off_xy is not None else []
    if crossing:
        s.stand_off_clear_since = None
        moving = so.moving_vessels(sit.radar.tracks)   # the point keeps clear of every one of them
        if s.stand_off_xy is None or so.clearance_m(s.stand_off_xy, moving) < cfg.safe_cpa_m + so.CLEAR_MARGIN_M:
            first = s.stand_off_xy is None
            s.stand_offs += first
            s.stand_off_xy = so.stand_off_point((boat.x_m, boat.y_m), (boat.vx_mps, boat.vy_mps), centre, radius,
                                                moving, cfg)
            where = f"({s.stand_off_xy[0]:.1f}, {s.stand_off_xy[1]:.1f})"
            events.append(f"standing off buoy {plan.buoy_ids[k]} at {where}: "
                          f"{', '.join(sorted(t.track_id for t in crossing))} crossing its orbit" if first else
                          f"stand-off point of buoy {plan.buoy_ids[k]} moved to {where}: clear of "
                          f"{', '.join(sorted(t.track_id for t in moving))}")
    elif s.stand_off_xy is not None:
        if s.stand_off_clear_since is None:
            s.stand_off_clear_since = boat.t_s
        if boat.t_s - s.stand_off_clear_since >= so.CLEAR_FOR_S:
            s.stand_off_xy, s.stand_off_clear_since = None, None
            events.append(f"orbit of buoy {plan.buoy_ids[k]} clear: back to it")
    if s.stand_off_xy is None:
        return None
    speed = math.hypot(boat.vx_mps, boat.vy_mps)
    if s.avoiding and not so.course_is_clear((boat.x_m, boat.y_m), s.stand_off_xy, max(speed, 1.0), sit.radar.tracks,
                                             cfg, sit.course_rad if speed >= so.MAKING_WAY_MPS else None):
        return None   # the avoidance policy steers
    x, y = s.stand_off_xy
    if math.hypot(boat.x_m - x, boat.y_m - y) < so.HOLD_WITHIN_M:
        why = f"stopped at the stand-off point of buoy {plan.buoy_ids[k]}: traffic crossing its orbit"
        return Proposal(HOLD, {}, why, safety_stop=why)
    return _goal_to(sit, s.stand_off_xy, f"to the stand-off point of buoy {plan.buoy_ids[k]}",
                    so.turn_away((boat.x_m, boat.y_m), sit.course_rad, so.moving_vessels(sit.radar.tracks)))


def departure(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """Round the buoy just inspected, in the sense just flown, its returns still masked."""
    if s.departing is None:
        return None
    k, boat, plan = s.departing, sit.boat, sit.plan
    b_k, d_k = ob.goal_bearing(boat.x_m, boat.y_m, *plan.buoy_xy[k])
    sign = s.departing_sign
    obs = ob.circle_observation(sign * ob.heading_error(sit.course_rad, b_k), d_k - float(plan.orbit_radius_m[k]),
                                sign * boat.yaw_rate_rps, 0.0)
    return Proposal("circle", {"obs": obs[None]}, f"round buoy {plan.buoy_ids[k]} towards the next target",
                    rudder_sign=sign)


def reapproach(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """To the re-approach point; there the circle policy starts again as from the first approach."""
    if s.phase != CIRCLE or s.reapproach_xy is None:
        return None
    p, boat, plan, k = s.reapproach_xy, sit.boat, sit.plan, s.buoy_index
    if math.hypot(boat.x_m - p[0], boat.y_m - p[1]) < 2.0:
        s.reapproach_xy = None
        events.append(f"re-approach point reached: circling buoy {plan.buoy_ids[k]} again")
        return None
    vessels = [t for t in sit.radar.tracks if t.is_vessel and t.confirmed]
    clearance = so.clearance_m(p, vessels) if vessels else math.inf
    if clearance < sit.cfg.safe_cpa_m + so.CLEAR_MARGIN_M:      # a vessel lingers there: another point
        ring = float(math.hypot(*(np.asarray(p) - plan.buoy_xy[k])))
        moved = so.clear_ring_point(plan.buoy_xy[k], ring, p, vessels, sit.cfg)
        if so.clearance_m(moved, vessels) > clearance + 0.5:
            s.reapproach_xy = p = moved
            events.append(f"re-approach point of buoy {plan.buoy_ids[k]} moved to ({p[0]:.1f}, {p[1]:.1f}): "
                          f"clear of " + ", ".join(t.track_id for t in vessels))
    return _goal_to(sit, p, f"re-approach of buoy {plan.buoy_ids[k]}")


def orbit_entry(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """For a buoy that asks for ``cw`` or ``ccw``: to the orbit's tangent point for that sense,
    until 3 m before it or 1.5 m from the orbit."""
    if s.phase != CIRCLE or not s.entering:
        return None
    boat, plan, k = sit.boat, sit.plan, s.buoy_index
    wanted, radius = plan.direction(k), float(plan.orbit_radius_m[k])
    entry = None if wanted == "either" else orbit_entry_point((boat.x_m, boat.y_m), sit.target_xy, radius, wanted)
    if entry is None or math.hypot(boat.x_m - entry[0], boat.y_m - entry[1]) < 3.0 \
            or sit.target_distance_m - radius < 1.5:
        s.entering = False
        return None
    return _goal_to(sit, entry, f"to the {wanted} entry of buoy {plan.buoy_ids[k]}")


def orbit(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """The circle policy on (θ_e, d_e, r, θ_total) of the target buoy (§3.2.3). Beyond one lap it
    sees the progress of the current lap (it was trained on one); in a mirrored world it is fed
    [−θ_e, d_e, −r, −θ_total] and its rudder negated, so its preferred sense becomes the requested one."""
    if s.phase != CIRCLE:
        return None
    boat, plan, k = sit.boat, sit.plan, s.buoy_index
    theta = s.orbit.theta_total_rad
    theta_obs = math.copysign(math.fmod(abs(theta), 2 * math.pi), theta)
    sign = -1.0 if s.mirrored else 1.0
    theta_e = ob.heading_error(sit.course_rad, sit.target_bearing_rad)
    d_e = sit.target_distance_m - float(plan.orbit_radius_m[k]) + s.orbit.trim_m   # radial trim (progress.py)
    obs = ob.circle_observation(sign * theta_e, d_e, sign * boat.yaw_rate_rps, sign * theta_obs)
    return Proposal("circle", {"obs": obs[None]}, f"circle buoy {plan.buoy_ids[k]}", rudder_sign=sign)


def return_home(s: DecideState, sit: Situation, events: list[str]) -> Proposal | None:
    """The goal policy on (θ_e, d_g, r) to home (§3.2.3)."""
    theta_e = ob.heading_error(sit.course_rad, sit.target_bearing_rad)
    obs = ob.goal_observation(theta_e, sit.target_distance_m, sit.boat.yaw_rate_rps)
    return Proposal("goal", {"obs": obs[None]}, "return home")


BEHAVIOURS = (stand_off, avoidance, departure, reapproach, orbit_entry, orbit, return_home)
"""In priority order: the first that bids steers."""
