"""Obstacle detection on the masked radar scan: when avoidance starts and ends (paper §3.4).

* Known buoys: returns within R_buoy + :attr:`DecideConfig.buoy_mask_margin_m` of the buoy
  being approached or circled (and of the one the boat is leaving round its orbit) are
  removed before detection and encoding; every other buoy stays an obstacle.
* Start: returns closer than R_radar in two consecutive scans (one alone may be clutter)
  whose nearest range closes faster than :attr:`DecideConfig.closing_speed_mps` since the
  first scan of that unbroken run of returns (within :attr:`DecideConfig.closing_window_s`),
  or a confirmed return inside :attr:`DecideConfig.imminent_range_m`. An opening return —
  the buoy just inspected, a vessel that has passed — starts nothing.
* A confirmed return on a known buoy counts only when the course over ground passes its
  centre closer than :attr:`DecideConfig.static_pass_m` within
  :attr:`DecideConfig.static_horizon_s`: its position is known, and a boat leaving an orbit
  closes on the buoy it circled without being on a course into it.
* On start the reference (x_ref, y_ref, θ_ref) is locked and the radar history cleared.
* End: every masked beam reads R_radar.

That is the ``range`` trigger (:attr:`DecideConfig.avoid_trigger`). The default ``tracks``
trigger feeds each new scan to the radar target tracker and decides start and end per
tracked target (:mod:`runtime.decide.encounters`); masking and the reference lock are the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime import constants as C
from runtime import observations as ob
from runtime.conventions import wrap_angle
from runtime.decide.encounters import Assessment, assess, avoidance_may_end, avoidance_start
from runtime.decide.geometry import mask_known_buoy, pass_geometry
from runtime.decide.plan import CIRCLE, BoatState, DecideConfig, MissionPlan, RadarScan
from runtime.decide.state import DecideState
from runtime.radar_image import sanitize_ranges
from runtime.tracking import TargetTrack, detect


@dataclass(frozen=True)
class RadarPicture:
    """The masked scan of one tick: None ranges when no scan came."""

    scan: RadarScan | None
    ranges_m: np.ndarray | None
    min_range_m: float
    obstacle: bool
    tracks: tuple[TargetTrack, ...] = ()
    """The radar target tracks at this tick (``tracks`` trigger)."""


def scan_pose(scan: RadarScan, boat: BoatState) -> tuple[float, float, float]:
    return scan.pose if scan.pose is not None else (boat.x_m, boat.y_m, boat.heading_rad)


def masked_ranges(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan):
    x, y, heading = scan_pose(scan, boat)
    r = sanitize_ranges(scan.ranges_m, scan.range_max_m)
    masked = ([s.target_xy(plan)] if s.phase == CIRCLE else []) + \
             ([plan.buoy_xy[s.departing]] if s.departing is not None else [])
    for centre in masked:
        r = mask_known_buoy(r, scan.angles_rad, (x, y), heading, centre,
                            C.BUOY_RADIUS_M + cfg.buoy_mask_margin_m, scan.range_max_m)
    return r


def watch_obstacles(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan | None,
                    events: list[str]) -> RadarPicture:
    """Mask the scan, then start or end the avoidance manoeuvre."""
    if scan is None:
        return RadarPicture(None, None, math.inf, False)
    ranges = masked_ranges(s, plan, cfg, boat, scan)
    min_range = float(ranges.min()) if ranges.size else math.inf
    obstacle = min_range < scan.range_max_m
    if cfg.avoid_trigger == "tracks":
        tracks = watch_tracks(s, plan, cfg, boat, scan, ranges, events)
        return RadarPicture(scan, ranges, min_range, obstacle or any(t.is_vessel for t in tracks), tracks)
    if not s.avoiding and should_avoid(s, plan, cfg, boat, scan, ranges, min_range):
        start_avoidance(s, plan, cfg, boat, scan, ranges, f"obstacle at {min_range:.1f} m", events)
    elif s.avoiding and not obstacle:
        s.avoiding = False
        events.append("radar clear")
    return RadarPicture(scan, ranges, min_range, obstacle)


def start_avoidance(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan,
                    ranges: np.ndarray, why: str, events: list[str], may_mirror: bool = True) -> None:
    """Lock the reference (§3.4) and say why."""
    s.avoiding = True
    s.lock_reference(boat.x_m, boat.y_m, boat.heading_rad)
    beside = mirrored_manoeuvre(plan, cfg, boat, scan, ranges) if cfg.avoid_mirror and may_mirror else None
    s.avoid_mirrored = beside is not None
    events.append(f"{why}: reference locked at "
                  f"({boat.x_m:.1f}, {boat.y_m:.1f}) heading {math.degrees(wrap_angle(boat.heading_rad)):.0f}°"
                  + ("" if beside is None else f"; buoy {plan.buoy_ids[beside]} on the starboard hand: "
                     "mirrored manoeuvre (turn to port)"))


def watch_tracks(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan,
                 ranges: np.ndarray, events: list[str]) -> tuple[TargetTrack, ...]:
    """Feed a new scan to the tracker, then start or end avoidance on the tracks."""
    pose = scan_pose(scan, boat)
    detections = detect(scan.ranges_m, scan.angles_rad, pose, scan.range_max_m, buoy_xy=plan.buoy_xy)
    updated = s.tracker.update(scan.stamp_s, detections, pose[:2], scan.range_max_m)
    tracks = tuple(s.tracker.tracks(boat.t_s, (boat.x_m, boat.y_m, boat.vx_mps, boat.vy_mps)))
    if updated:
        close = tuple((d.x_m, d.y_m) for d in detections if d.buoy_index is None and d.range_m < cfg.imminent_range_m
                      and not any(math.hypot(d.x_m - t.x_m, d.y_m - t.y_m) < 1.5 for t in tracks if t.is_vessel))
        repeated = any(math.dist(c, p) < cfg.untracked_repeat_m for c in close for p in s.untracked_close_xy)
        s.untracked_scans = s.untracked_scans + 1 if repeated else int(bool(close))
        s.untracked_close_xy = close
    masked = ([s.buoy_index] if s.phase == CIRCLE else []) + ([s.departing] if s.departing is not None else [])
    assessments = assess(cfg, boat, tracks, masked)
    untracked = s.untracked_scans >= 2
    if not s.avoiding:
        start = avoidance_start(s, cfg, boat, assessments, untracked, events)
        if start is not None:
            s.avoid_track = start.track.track_id if isinstance(start, Assessment) else "untracked"
            why = start.describe() if isinstance(start, Assessment) else "an untracked return inside " \
                f"{cfg.imminent_range_m:g} m"
            start_avoidance(s, plan, cfg, boat, scan, ranges, f"avoiding {why}", events,
                            may_mirror=not (isinstance(start, Assessment) and start.role == "stand on"))
    elif avoidance_may_end(s, plan, cfg, boat, assessments, untracked):
        s.avoiding = False
        events.append(f"tracks clear (avoidance for {s.avoid_track} ends): every target safe or opening, "
                      "on this course and the one resumed")
        s.avoid_track = None
    return tracks


def should_avoid(s: DecideState, plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan,
                 ranges: np.ndarray, min_range: float) -> bool:
    """Start avoidance? A return on a known buoy counts only on a course into it; anything
    else when it is approaching (:func:`approaching`)."""
    centre = known_buoy_hit(plan, cfg, boat, scan, ranges, min_range)
    confirmed = approaching(s, cfg, boat.t_s, min_range, scan.range_max_m)   # keeps the window in step
    if centre is None:
        return confirmed
    speed = math.hypot(boat.vx_mps, boat.vy_mps)
    if not confirmed or speed < 0.2:
        return False
    ahead, passing = pass_geometry((boat.x_m, boat.y_m), (boat.vx_mps, boat.vy_mps), centre)
    return ahead > 0 and ahead / speed < cfg.static_horizon_s and passing < cfg.static_pass_m


def known_buoy_hit(plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan, ranges: np.ndarray,
                   min_range: float):
    """The centre of the known buoy the nearest return lies on, or None (a vessel, unknown)."""
    if not np.isfinite(min_range) or min_range >= scan.range_max_m or not len(plan.buoy_ids):
        return None
    x, y, heading = scan_pose(scan, boat)
    a = float(np.asarray(scan.angles_rad)[int(np.argmin(ranges))]) + heading
    end = np.array([x + min_range * math.cos(a), y + min_range * math.sin(a)])
    dist = np.hypot(*(plan.buoy_xy - end).T)
    k = int(np.argmin(dist))
    return plan.buoy_xy[k] if dist[k] <= C.BUOY_RADIUS_M + cfg.buoy_mask_margin_m else None


def approaching(s: DecideState, cfg: DecideConfig, t_s: float, min_range: float, range_max: float) -> bool:
    """A return confirmed on two consecutive scans that is imminent or closing fast enough."""
    window = s.min_ranges
    window.append((t_s, min_range))
    while window and window[0][0] < t_s - cfg.closing_window_s:
        window.popleft()
    if min_range >= range_max:
        return False
    if len(window) < 2 or window[-2][1] >= range_max:
        return False   # a return in one scan only (clutter, a glitch): confirm it on the next scan
    if min_range < cfg.imminent_range_m:
        return True
    t0, r0 = window[-1]
    for t, r in reversed(window):   # back to the first scan of the current unbroken run of returns
        if r >= range_max:
            break
        t0, r0 = t, r
    return t_s - t0 > 0 and (r0 - min_range) / (t_s - t0) > cfg.closing_speed_mps


def mirrored_manoeuvre(plan: MissionPlan, cfg: DecideConfig, boat: BoatState, scan: RadarScan,
                       ranges: np.ndarray) -> int | None:
    """With :attr:`DecideConfig.avoid_mirror`: the known buoy on the starboard hand that makes
    this manoeuvre a mirrored one (a turn to port), or None — also when the obstacle bears
    well to port, where the trained starboard turn is the one away from it."""
    beside = buoy_to_starboard(plan, cfg, boat)
    if beside is None:
        return None
    heading = scan.pose[2] if scan.pose is not None else boat.heading_rad
    course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
    off = float(wrap_angle(float(np.asarray(scan.angles_rad)[int(np.argmin(ranges))]) + heading - course))
    return None if off > cfg.avoid_mirror_max_port_rad else beside


def buoy_to_starboard(plan: MissionPlan, cfg: DecideConfig, boat: BoatState) -> int | None:
    """The nearest known buoy within :attr:`DecideConfig.avoid_mirror_range_m` whose bearing
    lies in :attr:`DecideConfig.avoid_mirror_sector_rad` to starboard of the course, or None."""
    course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
    lo, hi = cfg.avoid_mirror_sector_rad
    best = None
    for k, (bx, by) in enumerate(plan.buoy_xy):
        bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, bx, by)
        off = float(wrap_angle(float(bearing) - course))       # + : to port
        if d < cfg.avoid_mirror_range_m and lo <= -off <= hi and (best is None or d < best[0]):
            best = (float(d), k)
    return None if best is None else best[1]
