"""Decide-and-encode unit (paper §3.4): which policy flies the boat, and what it sees.

A small state machine with no I/O: each control tick takes the boat's state (world ENU)
and the latest radar scan, and returns a :class:`Command` — the module to run and its
inputs, already encoded exactly as in training (:mod:`runtime.observations`,
:mod:`runtime.radar_image`). The shell (MAVLink, Zenoh, clocks) lives elsewhere.

Decision rules
--------------
* Phases: circle buoy 1 … circle buoy K → goal-directed navigation home → done. A buoy
  is finished when |θ_total| ≥ laps·2π − E_c; home is reached when d < E_g.
* Known buoys (DESIGN.md): returns within R_buoy + :attr:`DecideConfig.buoy_mask_margin_m`
  of the buoy being approached or circled are removed before detection and encoding;
  every other buoy stays an obstacle.
* Orbit direction: for a buoy that asks for ``cw`` or ``ccw`` the goal-directed policy first
  flies to the orbit's tangent point for that sense (:func:`orbit_entry_point`) and the
  circle policy takes over 3 m before it (or within 1.5 m of the orbit); only progress in
  the requested sense counts. A trained policy may prefer one sense; when the orbit builds
  up 0.5 rad the wrong way the unit *mirrors* the circle policy's world — it is fed
  [−θ_e, d_e, −r, −θ_total] and its rudder is negated, so the sense it prefers becomes the
  requested one (once per buoy: the turn-round takes the policy a while). Should the boat still settle into the other
  sense, a full lap that way also ends the inspection, with a warning, so the mission
  always goes on.
* Avoidance starts when the masked scans show an *approaching* obstacle: returns closer
  than R_radar in two consecutive scans (one scan alone may be clutter) whose nearest
  range is closing faster than :attr:`DecideConfig.closing_speed_mps` since the first
  scan of that unbroken run of returns (within the last second), or a confirmed return inside
  :attr:`DecideConfig.imminent_range_m`. (A return that is opening — the buoy just
  inspected, a vessel that has passed — does not start a manoeuvre.) At that moment
  (x_ref, y_ref, θ_ref) are locked, the radar history is cleared, and the avoidance
  policy gets the §3.4 local-frame motion vector and the radar image drawn with θ_ref
  up — the same frame its training episodes used.
* A confirmed return on a known buoy (an inspected one: the target is masked) starts
  avoidance only when the boat's course over ground passes the buoy's centre closer than
  :attr:`DecideConfig.static_pass_m` within :attr:`DecideConfig.static_horizon_s`: its
  position is known, so closing speed alone says little (a boat leaving an orbit closes on
  the buoy it circled), and the avoidance policy, trained on vessels, turns to starboard —
  into a buoy on the starboard bow (seen in the embedded simulator: over B1 at 0.002 m).
* Avoidance ends when every masked beam reads R_radar; the interrupted module resumes
  (the buoy's θ_total restarts its count if the boat left the orbit band, by eq. 11).
* An avoidance manoeuvre longer than the training horizon (100 steps) re-locks the
  reference where the boat is, as a new training episode would start.
* Departure: when the next target lies beyond the buoy just inspected (the straight line
  to it passes the buoy closer than :attr:`DecideConfig.static_pass_m`, or reaching it
  needs a turn of more than :attr:`DecideConfig.departure_turn_rad` towards the buoy's
  side while the buoy is not well astern), the circle policy goes on round that buoy's orbit — the buoy still masked — in
  the sense just flown, until both are clear (at most one more lap), so the boat never
  sets off across the buoy it circled.
* Avoidance beside a buoy (off unless :attr:`DecideConfig.avoid_mirror`): when avoidance
  starts with a known buoy (the target too) within :attr:`DecideConfig.avoid_mirror_range_m`
  on the starboard side of the course, and the obstacle not well to port, the whole
  manoeuvre is flown *mirrored*: the policy gets the radar image flipped left to right and
  the motion vector mirrored about the reference axis (:func:`runtime.observations.mirror_local_motion`),
  and its rudder is negated, so its trained starboard turn becomes a turn to port, away
  from the buoy.
* Keep-out (every steering module): when the boat's course over ground — as it is, or as
  it will be after :attr:`DecideConfig.keep_out_lag_s` at the present yaw rate — would
  pass a known buoy's centre — the target too, masked or not — closer than
  :attr:`DecideConfig.keep_out_pass_m` within :attr:`DecideConfig.keep_out_lookahead_m`, the
  unit sets :attr:`Command.rudder_override`: full rudder away from that buoy, held until
  the course passes it :attr:`DecideConfig.keep_out_release_m` wider (or it is no longer
  ahead). It needs no radar, so a blind tick (the shell's stale-radar rule) asks it too
  (:meth:`DecideAndEncode.keep_out`). The avoidance policy was trained on vessels in open
  water and never saw a buoy; in a clockwise orbit the buoy lies on the starboard hand, and
  its trained starboard turn for a head-on vessel met there took the boat through the
  masked buoy it was circling (18 of 25 such encounters in ``bench/bench_keepout.py``).
* Re-approach: a full lap around the buoy off the orbit band with θ_total stuck at 0 (a
  policy settled into a circle 1 m inside, after a link cut stopped the boat, say) sends
  the goal policy to a point 10 m outside the orbit on the boat's side, and the circle
  policy starts again from there, as from the first approach.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from runtime import constants as C
from runtime import observations as ob
from runtime.conventions import RUDDER_LIMIT_RAD, wrap_angle
from runtime.radar_image import RadarImageEncoder, sanitize_ranges

CIRCLE, HOME, DONE = "circle", "home", "done"


@dataclass(frozen=True)
class BoatState:
    """Own ship in the world frame (ENU metres, heading CCW from east)."""

    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    vx_mps: float
    vy_mps: float
    yaw_rate_rps: float


@dataclass(frozen=True)
class RadarScan:
    """One scan: ranges along beams at body angles CCW from the bow; no return = range_max."""

    stamp_s: float
    ranges_m: np.ndarray
    angles_rad: np.ndarray
    range_max_m: float = C.RADAR_RANGE_M
    pose: tuple[float, float, float] | None = None
    """Own ship (x, y, heading) when the scan was taken, if known; masking of the target buoy
    uses it, so a turning boat does not smear the buoy's returns out of the mask."""


@dataclass(frozen=True)
class MissionPlan:
    """What the unit needs of a resolved mission: buoys in order and home, in local ENU metres."""

    buoy_ids: tuple[str, ...]
    buoy_xy: np.ndarray
    orbit_radius_m: np.ndarray
    laps: np.ndarray
    home_xy: np.ndarray
    directions: tuple[str, ...] = ()
    """Per buoy ``cw``, ``ccw`` or ``either`` (empty: all ``either``)."""

    @classmethod
    def of(cls, buoy_xy, home_xy, orbit_radius_m=C.ORBIT_RADIUS_M, laps=1, buoy_ids=None,
           directions=None) -> "MissionPlan":
        xy = np.asarray(buoy_xy, dtype=float).reshape(-1, 2)
        k = xy.shape[0]
        ids = tuple(buoy_ids) if buoy_ids is not None else tuple(f"B{i + 1}" for i in range(k))
        dirs = tuple(directions) if directions is not None else ("either",) * k
        return cls(ids, xy, np.broadcast_to(np.asarray(orbit_radius_m, float), (k,)).copy(),
                   np.broadcast_to(np.asarray(laps, int), (k,)).copy(), np.asarray(home_xy, dtype=float), dirs)

    @classmethod
    def from_resolved(cls, resolved) -> "MissionPlan":
        """From a :class:`runtime.mission.ResolvedMission` (the mission file, placed in the local frame)."""
        return cls(tuple(resolved.ids), np.asarray(resolved.centres_xy, float),
                   np.asarray(resolved.orbit_radii_m, float), np.asarray(resolved.laps, int),
                   np.asarray(resolved.home_xy, float), tuple(resolved.directions))

    def direction(self, i: int) -> str:
        return self.directions[i] if self.directions else "either"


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


@dataclass(frozen=True)
class DecideConfig:
    image_size_px: int = C.RADAR_IMAGE_SIZE_PX
    buoy_mask_margin_m: float = 0.75
    """Around R_buoy: covers 0.1 s of pose/scan misalignment at orbit speed (0.4 rad/s at 5 m)."""
    closing_speed_mps: float = 0.2
    imminent_range_m: float = 3.0
    closing_window_s: float = 1.0
    avoid_horizon_steps: int = 100
    static_pass_m: float = C.BUOY_RADIUS_M + C.SAFETY_RADIUS_M + 1.0
    """A known buoy is avoided when the course passes its centre closer than this (2.8 m) …"""
    static_horizon_s: float = 10.0
    """… within this many seconds."""
    departure_turn_rad: float = math.radians(45.0)
    """Leaving an inspected buoy: the largest turn towards the buoy's side of the course the
    boat may start for its next target (beyond it, the boat goes on round the orbit)."""
    departure_abaft_rad: float = math.radians(120.0)
    """… counted only while the buoy bears no further aft than this from the course: a turn
    swings the hull round a circle abeam of it, which a buoy well astern is not on (without
    this, a boat turning away from the buoy it just left saw the buoy come round to the
    target's side astern and went back to circling it for one step, in the embedded mission)."""
    reapproach_after_rad: float = 2 * math.pi
    """Circling this far around the buoy outside the orbit band (θ_total stuck at 0) starts a
    re-approach: a policy that settled into a circle off the band never finishes on its own."""
    reapproach_distance_m: float = 10.0
    """The re-approach point lies this far outside the orbit, on the boat's side of the buoy."""
    avoid_mirror: bool = False
    """Fly avoidance mirrored when a known buoy lies to starboard. Off by default: in the 100
    encounter missions of ``bench/bench_keepout.py`` (with and without radar faults) beside
    the keep-out it gave 0 buoy and 5 vessel contacts, as the keep-out alone did (as
    trained: 57 and 4); it only spares the keep-out most of its turns."""
    avoid_mirror_range_m: float = C.ORBIT_RADIUS_M + 3.0
    """A known buoy this close (centre), on the starboard side of the course when avoidance
    starts, makes the manoeuvre a mirrored one (a turn to port)."""
    avoid_mirror_sector_rad: tuple[float, float] = (math.radians(10.0), math.radians(170.0))
    """… counted when its bearing from the course lies this far to starboard (not dead
    ahead, where either turn clears, nor dead astern)."""
    avoid_mirror_max_port_rad: float = math.radians(20.0)
    """… unless the obstacle bears further than this to port of the course: hazards on both
    hands, the trained starboard turn is the one away from the vessel (the keep-out minds the buoy)."""
    keep_out: bool = True
    """The keep-out turn away from known buoys (off: the modules steer unchecked)."""
    keep_out_pass_m: float = C.BUOY_RADIUS_M + C.SAFETY_RADIUS_M + 1.0
    """Keep-out: no module may hold a course over ground that passes a known buoy's centre
    closer than this (2.8 m: R_buoy, the 1 m safety radius and 1 m of margin) …"""
    keep_out_lookahead_m: float = 6.0
    """… within this distance ahead (3 s at 2 m/s). A distance, not a time: the hull's
    turning circle does not shrink with speed (steady yaw rate K·u·δ), so a boat slowed
    by a blind spell needs the same room to turn away."""
    keep_out_release_m: float = 0.5
    """Once turning away, the override holds until the course passes this much wider."""
    keep_out_lag_s: float = 0.8
    """Steering lag the keep-out allows for: the course is also checked as it will be after
    this long at the present yaw rate (a boat swinging towards a buoy keeps swinging until
    a new rudder takes hold). 0.8 s: our hull's Nomoto T; the shell adds its rudder filter's
    time constant."""


@dataclass
class Command:
    """The unit's output for one tick."""

    module: str
    """``circle``, ``goal``, ``avoid`` or ``stop`` (mission complete)."""
    inputs: dict[str, np.ndarray]
    phase: str
    buoy_index: int
    theta_total_rad: float
    obstacle: bool
    min_range_m: float
    events: list[str] = field(default_factory=list)
    rudder_sign: float = 1.0
    """Multiply the policy's rudder by this (−1 while the circle policy flies a mirrored world)."""
    rudder_override: float | None = None
    """Rudder (rad, + = port) to send instead of the module's output: the keep-out turn away
    from a known buoy (the module's output is not used while it is set)."""
    keep_out_buoy: int | None = None
    """Index of the buoy the keep-out turns away from, while :attr:`rudder_override` is set."""


def pass_geometry(from_xy, direction_xy, point_xy) -> tuple[float, float]:
    """(distance ahead, distance abeam) of ``point_xy`` along the ray from ``from_xy`` in
    ``direction_xy`` (any length, not zero): where a straight course passes the point."""
    u = np.asarray(direction_xy, float) / float(np.hypot(*direction_xy))
    rel = np.asarray(point_xy, float) - np.asarray(from_xy, float)
    return float(rel @ u), abs(float(rel[0] * u[1] - rel[1] * u[0]))


DEAD_AHEAD_M = 0.5
"""A course passing a buoy's centre closer than this has it dead ahead: the keep-out turns the
way the boat already turns (a swing under way clears sooner than one reversed)."""


def keep_out_turn(boat_xy, velocity_xy, yaw_rate_rps: float, buoys_xy, pass_m: float, lookahead_m: float,
                  only: int | None = None) -> tuple[int, float] | None:
    """The nearest-ahead known buoy that the course over ground ``velocity_xy`` runs into —
    passing its centre closer than ``pass_m`` within ``lookahead_m`` ahead — and the rudder sign that
    turns away from it (+1 port: the buoy lies on the starboard side of the course), or None.
    ``only``: look at that buoy alone (a latched turn checking its release)."""
    speed = float(np.hypot(*velocity_xy))
    if speed < 0.2 or not len(buoys_xy):
        return None      # a boat that is not making way runs into nothing
    hit = None
    for k, centre in enumerate(np.asarray(buoys_xy, float)):
        if only is not None and k != only:
            continue
        ahead, passing = pass_geometry(boat_xy, velocity_xy, centre)
        if 0.0 < ahead < lookahead_m and passing < pass_m and (hit is None or ahead < hit[0]):
            rel = centre - np.asarray(boat_xy, float)
            side = float(velocity_xy[0] * rel[1] - velocity_xy[1] * rel[0])   # + : buoy to port
            if (passing < DEAD_AHEAD_M and abs(yaw_rate_rps) > 0.05) or side == 0.0:
                sign = 1.0 if yaw_rate_rps >= 0.0 else -1.0      # dead ahead: keep turning the way it turns
            else:
                sign = -1.0 if side > 0.0 else 1.0
            hit = (ahead, k, sign)
    return None if hit is None else (hit[1], hit[2])


def course_after_lag(boat: BoatState, lag_s: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(position, velocity over ground) of the boat after ``lag_s`` at its present speed and
    yaw rate (a circular arc), then as it is now: the two courses the keep-out checks."""
    p, v = (boat.x_m, boat.y_m), (boat.vx_mps, boat.vy_mps)
    speed, r = math.hypot(*v), boat.yaw_rate_rps
    if lag_s <= 0.0 or speed < 1e-9:
        return [(p, v)]
    c0 = math.atan2(v[1], v[0])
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


class DecideAndEncode:
    def __init__(self, plan: MissionPlan, config: DecideConfig | None = None):
        self.plan, self.cfg = plan, config or DecideConfig()
        self.encoder = RadarImageEncoder(self.cfg.image_size_px)
        self.phase = CIRCLE if len(plan.buoy_ids) else HOME
        self.buoy_index = 0
        self.orbit = ob.OrbitProgress()
        self.entering = True
        self.reapproach_xy: np.ndarray | None = None
        """Where the goal policy flies before the circle policy tries this buoy again."""
        self.reapproaches = 0
        self.departing: int | None = None
        """Index of the buoy just inspected while the boat goes on round its orbit, because the
        next target lies beyond it; None otherwise."""
        self._departing_sign = 1.0
        self._departing_rad = 0.0
        self._last_inspected: int | None = None
        self._departing_bearing: float | None = None
        self._off_band_rad = 0.0
        self._off_band_bearing: float | None = None
        self.mirrored = False
        self.mirror_flips = 0
        self.preferred_sense: str | None = None
        """The sense the unmirrored circle policy settled into, once seen."""
        self.avoiding = False
        self.reference = (0.0, 0.0, math.pi / 2)
        self.avoid_steps = 0
        self._min_ranges: deque[tuple[float, float]] = deque()
        self.switches: list[tuple[float, str, str, str]] = []
        """(time, from module, to module, reason) of every module switch."""
        self._module = None
        self.avoid_mirrored = False
        """The avoidance manoeuvre in progress is flown mirrored (a known buoy to starboard)."""
        self._keep_out: tuple[int, float] | None = None
        """(buoy index, rudder sign) of the keep-out turn in progress, or None."""
        self.keep_out_turns = 0

    # ------------------------------------------------------------- persistence
    def progress_state(self) -> dict:
        """What a restarted runtime needs to go on with the mission (JSON-ready; logged each tick).
        The avoidance state is not kept: a restarted runtime looks at the radar afresh."""
        return {"phase": self.phase, "buoy_index": self.buoy_index, "theta_total": self.orbit.theta_total_rad,
                "entering": self.entering, "mirrored": self.mirrored, "mirror_flips": self.mirror_flips,
                "preferred_sense": self.preferred_sense}

    def forget_motion(self) -> None:
        """After a gap in what the runtime saw (lost link, autopilot restart): the arc flown
        meanwhile is not counted towards θ_total (nobody checked it was flown on the band),
        and the closing-speed history restarts."""
        self.orbit.forget_bearing()
        self._min_ranges.clear()

    def restore(self, state: dict) -> None:
        """Continue from :meth:`progress_state` of an earlier run of the same plan. θ_total is kept;
        the orbit's bearing history is not, so the arc flown while no runtime watched (or the
        boat drifted) is not counted — and if the boat has left the orbit band, eq. 11 restarts
        the count at the first tick."""
        phase, k = state["phase"], int(state["buoy_index"])
        if phase not in (CIRCLE, HOME, DONE) or not 0 <= k <= len(self.plan.buoy_ids) \
                or (phase == CIRCLE and k == len(self.plan.buoy_ids)):
            raise ValueError(f"progress {state!r} does not fit a plan of {len(self.plan.buoy_ids)} buoys")
        self.phase, self.buoy_index = phase, k
        self.orbit = ob.OrbitProgress()
        self.orbit.theta_total_rad = float(state.get("theta_total") or 0.0) if phase == CIRCLE else 0.0
        self.entering = bool(state.get("entering", True))
        self.mirrored = bool(state.get("mirrored", False))
        self.mirror_flips = int(state.get("mirror_flips", 0))
        self.preferred_sense = state.get("preferred_sense")
        self.avoiding = False
        self._min_ranges.clear()
        self._module = None
        self._keep_out = None

    # ------------------------------------------------------------- helpers
    @property
    def target_xy(self) -> np.ndarray:
        return self.plan.buoy_xy[self.buoy_index] if self.phase == CIRCLE else self.plan.home_xy

    def _masked(self, boat: BoatState, scan: RadarScan) -> np.ndarray:
        x, y, heading = scan.pose if scan.pose is not None else (boat.x_m, boat.y_m, boat.heading_rad)
        r = sanitize_ranges(scan.ranges_m, scan.range_max_m)
        masked = ([self.target_xy] if self.phase == CIRCLE else []) + \
                 ([self.plan.buoy_xy[self.departing]] if self.departing is not None else [])
        for centre in masked:
            r = mask_known_buoy(r, scan.angles_rad, (x, y), heading, centre,
                                C.BUOY_RADIUS_M + self.cfg.buoy_mask_margin_m, scan.range_max_m)
        return r

    def _lies_beyond(self, boat: BoatState, k: int, target_xy) -> bool:
        """Would setting off for ``target_xy`` now take the boat across buoy ``k``? Yes when the
        straight line to it passes the buoy closer than :attr:`DecideConfig.static_pass_m`, or
        when reaching it takes a turn of more than :attr:`DecideConfig.departure_turn_rad`
        towards the buoy's side of the course (a boat leaving an orbit turns on a radius of a
        metre or two: a large turn towards the buoy swings it across the orbit's inside even
        where the straight line is clear), unless the buoy bears more than
        :attr:`DecideConfig.departure_abaft_rad` from the course (well astern, off the turn's circle)."""
        p = np.array([boat.x_m, boat.y_m])
        towards = np.asarray(target_xy, float) - p
        span = float(np.hypot(*towards))
        if span < 1e-6:
            return False
        ahead, passing = pass_geometry(p, towards, self.plan.buoy_xy[k])
        if 0.0 < ahead < span and passing < self.cfg.static_pass_m:
            return True
        course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
        ux, uy = math.cos(course), math.sin(course)
        to_buoy = np.asarray(self.plan.buoy_xy[k], float) - p
        # course × offset is + for a point to port: the same sign puts buoy and target on one side
        same_side = (ux * to_buoy[1] - uy * to_buoy[0]) * (ux * towards[1] - uy * towards[0]) > 0.0
        turn = float(wrap_angle(math.atan2(towards[1], towards[0]) - course))
        buoy_off_bow = abs(float(wrap_angle(math.atan2(to_buoy[1], to_buoy[0]) - course)))
        return same_side and abs(turn) > self.cfg.departure_turn_rad and buoy_off_bow <= self.cfg.departure_abaft_rad

    def _watch_off_band(self, boat: BoatState, bearing: float, d: float, events: list[str]) -> None:
        """Count the angle flown around the buoy while off the orbit band (and near the orbit)
        with no progress; past :attr:`DecideConfig.reapproach_after_rad` set a re-approach point."""
        radius = float(self.plan.orbit_radius_m[self.buoy_index])
        near = abs(d - radius) < radius    # circling the buoy, not still on the way to it
        if self.entering or self.reapproach_xy is not None or self.avoiding or not near \
                or self.orbit.theta_total_rad != 0.0:
            self._off_band_rad, self._off_band_bearing = 0.0, None
            return
        if self._off_band_bearing is not None:
            self._off_band_rad += abs(float(wrap_angle(bearing - self._off_band_bearing)))
        self._off_band_bearing = bearing
        if self._off_band_rad >= self.cfg.reapproach_after_rad:
            centre = self.plan.buoy_xy[self.buoy_index]
            away = np.array([boat.x_m, boat.y_m]) - centre
            away = away / max(float(np.hypot(*away)), 1e-6)
            self.reapproach_xy = centre + (radius + self.cfg.reapproach_distance_m) * away
            self.reapproaches += 1
            self._off_band_rad, self._off_band_bearing = 0.0, None
            events.append(f"a lap around buoy {self.plan.buoy_ids[self.buoy_index]} off the orbit band "
                          f"(|d_e| {abs(d - radius):.2f} m > {C.ORBIT_TOLERANCE_M} m): re-approaching from "
                          f"({self.reapproach_xy[0]:.1f}, {self.reapproach_xy[1]:.1f})")

    def _known_buoy_hit(self, boat: BoatState, scan: RadarScan, ranges: np.ndarray, min_range: float):
        """The centre of the known buoy the nearest return lies on, or None (a vessel, unknown)."""
        if not np.isfinite(min_range) or min_range >= scan.range_max_m or not len(self.plan.buoy_ids):
            return None
        x, y, heading = scan.pose if scan.pose is not None else (boat.x_m, boat.y_m, boat.heading_rad)
        a = float(np.asarray(scan.angles_rad)[int(np.argmin(ranges))]) + heading
        end = np.array([x + min_range * math.cos(a), y + min_range * math.sin(a)])
        dist = np.hypot(*(self.plan.buoy_xy - end).T)
        k = int(np.argmin(dist))
        return self.plan.buoy_xy[k] if dist[k] <= C.BUOY_RADIUS_M + self.cfg.buoy_mask_margin_m else None

    def _should_avoid(self, boat: BoatState, scan: RadarScan, ranges: np.ndarray, min_range: float) -> bool:
        """Start avoidance? A return on a known (already inspected) buoy is a static obstacle whose
        position is known: it counts only when the boat's course would pass it closer than
        :attr:`DecideConfig.static_pass_m` within :attr:`DecideConfig.static_horizon_s` — a boat
        leaving an orbit closes on the buoy it circled without being on a course into it, and
        the avoidance policy's trained starboard turn would take it *into* a buoy on its
        starboard bow. Anything else: :meth:`_approaching`."""
        centre = self._known_buoy_hit(boat, scan, ranges, min_range)
        if centre is None:
            return self._approaching(boat.t_s, min_range, scan.range_max_m)
        confirmed = self._approaching(boat.t_s, min_range, scan.range_max_m)   # keeps the window in step
        speed = math.hypot(boat.vx_mps, boat.vy_mps)
        if not confirmed or speed < 0.2:
            return False
        ahead, passing = pass_geometry((boat.x_m, boat.y_m), (boat.vx_mps, boat.vy_mps), centre)
        return ahead > 0 and ahead / speed < self.cfg.static_horizon_s and passing < self.cfg.static_pass_m

    def _buoy_to_starboard(self, boat: BoatState) -> int | None:
        """The nearest known buoy within :attr:`DecideConfig.avoid_mirror_range_m` whose bearing
        lies in :attr:`DecideConfig.avoid_mirror_sector_rad` to starboard of the course, or None."""
        course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
        lo, hi = self.cfg.avoid_mirror_sector_rad
        best = None
        for k, (bx, by) in enumerate(self.plan.buoy_xy):
            bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, bx, by)
            off = float(wrap_angle(float(bearing) - course))       # + : to port
            if d < self.cfg.avoid_mirror_range_m and lo <= -off <= hi and (best is None or d < best[0]):
                best = (float(d), k)
        return None if best is None else best[1]

    def _approaching(self, t_s: float, min_range: float, range_max: float) -> bool:
        window = self._min_ranges
        window.append((t_s, min_range))
        while window and window[0][0] < t_s - self.cfg.closing_window_s:
            window.popleft()
        if min_range >= range_max:
            return False
        if len(window) < 2 or window[-2][1] >= range_max:
            return False   # a return in one scan only (clutter, a glitch): confirm it on the next scan
        if min_range < self.cfg.imminent_range_m:
            return True
        t0, r0 = window[-1]
        for t, r in reversed(window):   # back to the first scan of the current unbroken run of returns
            if r >= range_max:
                break
            t0, r0 = t, r
        return t_s - t0 > 0 and (r0 - min_range) / (t_s - t0) > self.cfg.closing_speed_mps

    def _lock(self, boat: BoatState) -> None:
        self.reference = (boat.x_m, boat.y_m, boat.heading_rad)
        self.avoid_steps = 0
        self.encoder.reset()

    def _switch(self, t_s: float, module: str, reason: str, events: list[str]) -> None:
        if module != self._module:
            self.switches.append((t_s, self._module or "-", module, reason))
            events.append(f"{self._module or '-'} -> {module}: {reason}")
            self._module = module

    # ------------------------------------------------------------- the tick
    def update(self, boat: BoatState, scan: RadarScan | None) -> Command:
        """One control tick: mission progress, obstacle detection, the module to run and its
        encoded inputs, then the keep-out check over every steering module's course."""
        cmd = self._decide(boat, scan)
        if cmd.module != "stop":
            cmd.rudder_override, cmd.keep_out_buoy = self.keep_out(boat, cmd.module, cmd.events)
        return cmd

    def keep_out(self, boat: BoatState, module: str, events: list[str]) -> tuple[float | None, int | None]:
        """The keep-out rudder (rad) and the buoy it turns away from, or (None, None) when the
        course is clear. Needs only the pose and the mission (no radar), so the shell also asks
        it on a blind tick, where the boat otherwise coasts with the rudder amidships."""
        cfg = self.cfg
        if not cfg.keep_out:
            return None, None
        courses = course_after_lag(boat, cfg.keep_out_lag_s)

        def check(pass_m, only=None):
            for p, v in courses:     # after the lag first: its side is the one the boat will be on
                hit = keep_out_turn(p, v, boat.yaw_rate_rps, self.plan.buoy_xy, pass_m, cfg.keep_out_lookahead_m, only)
                if hit is not None:
                    return hit
            return None

        if self._keep_out is not None:
            k, sign = self._keep_out
            if check(cfg.keep_out_pass_m + cfg.keep_out_release_m, only=k) is None:
                self._keep_out = None
                events.append(f"keep-out: course clear of buoy {self.plan.buoy_ids[k]}, "
                              + ("the rudder amidships again" if module == "blind" else f"{module} steers again"))
        if self._keep_out is None:
            hit = check(cfg.keep_out_pass_m)
            if hit is None:
                return None, None
            self._keep_out = hit
            self.keep_out_turns += 1
            k, sign = hit
            events.append(f"keep-out: the {module} course runs into buoy {self.plan.buoy_ids[k]}: "
                          f"full rudder to {'port' if sign > 0 else 'starboard'}")
        k, sign = self._keep_out
        return sign * RUDDER_LIMIT_RAD, k

    def _decide(self, boat: BoatState, scan: RadarScan | None) -> Command:
        events: list[str] = []
        # 1. mission progress (θ_total keeps counting during avoidance, eq. 11)
        if self.phase == CIRCLE:
            buoy = self.plan.buoy_xy[self.buoy_index]
            bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, buoy[0], buoy[1])
            self.orbit.update(float(bearing), float(d - self.plan.orbit_radius_m[self.buoy_index]))
            self._watch_off_band(boat, float(bearing), float(d), events)
            laps = int(self.plan.laps[self.buoy_index])
            wanted = self.plan.direction(self.buoy_index)
            theta = self.orbit.theta_total_rad
            done = laps * 2 * math.pi - C.ORBIT_ANGLE_TOLERANCE_RAD
            progress = abs(theta) if wanted == "either" else (theta if wanted == "ccw" else -theta)
            if wanted != "either" and progress < -0.5 and self.mirror_flips < 1 and not self.entering:
                if not self.mirrored:
                    self.preferred_sense = "cw" if wanted == "ccw" else "ccw"
                self.mirrored = not self.mirrored
                self.mirror_flips += 1
                self.orbit = ob.OrbitProgress()
                theta, progress = 0.0, 0.0
                events.append(f"orbiting {self.plan.buoy_ids[self.buoy_index]} the wrong way: circle policy "
                              f"{'mirrored' if self.mirrored else 'unmirrored'}")
            if progress >= done or abs(theta) >= done:
                flown = "ccw" if theta > 0 else "cw"
                events.append(f"buoy {self.plan.buoy_ids[self.buoy_index]} inspected ({theta:+.2f} rad, {flown})"
                              + ("" if progress >= done else f"; warning: {wanted} was requested"))
                self.buoy_index += 1
                self.orbit = ob.OrbitProgress()
                self.entering = True
                self.reapproach_xy, self._off_band_rad, self._off_band_bearing = None, 0.0, None
                self.mirror_flips = 0
                flown_mirrored = self.mirrored
                nxt = self.plan.direction(self.buoy_index) if self.buoy_index < len(self.plan.buoy_ids) else "either"
                self.mirrored = self.preferred_sense is not None and nxt not in ("either", self.preferred_sense)
                # the inspected buoy turns from masked target into an obstacle: its sudden
                # appearance is not a closing obstacle, so the closing-speed history restarts
                self._min_ranges.clear()
                if self.buoy_index >= len(self.plan.buoy_ids):
                    self.phase = HOME
                done_k = self.buoy_index - 1
                self._last_inspected, self._departing_rad = done_k, 0.0
                self._departing_sign = -1.0 if flown_mirrored else 1.0   # the sense just flown round it
                if self._lies_beyond(boat, done_k, self.target_xy):
                    self.departing, self._departing_rad, self._departing_bearing = done_k, 0.0, None
                    events.append(f"leaving buoy {self.plan.buoy_ids[done_k]} round its orbit: the next target lies "
                                  "beyond it")
        if self.phase == HOME and math.hypot(boat.x_m - self.plan.home_xy[0], boat.y_m - self.plan.home_xy[1]) < C.GOAL_TOLERANCE_M:
            self.phase = DONE
            events.append("home reached")
            self._switch(boat.t_s, "stop", "mission complete", events)
        if self.phase == DONE:
            return self._command("stop", {}, False, math.inf, events)
        if self.departing is None and self._last_inspected is not None:
            k = self._last_inspected
            d_k = math.hypot(boat.x_m - self.plan.buoy_xy[k][0], boat.y_m - self.plan.buoy_xy[k][1])
            if d_k > float(self.plan.orbit_radius_m[k]) + 3.0:
                self._last_inspected = None            # away from it: an ordinary obstacle from now on
            elif self._departing_rad < 2 * math.pi and self._lies_beyond(boat, k, self.target_xy):
                self.departing, self._departing_bearing = k, None   # drifted back in front of the next leg
                events.append(f"buoy {self.plan.buoy_ids[k]} lies between the boat and its next target again: "
                              "going on round it")
        if self.departing is not None:
            k = self.departing
            b_k, _ = ob.goal_bearing(boat.x_m, boat.y_m, *self.plan.buoy_xy[k])
            if self._departing_bearing is not None:
                self._departing_rad += abs(float(wrap_angle(float(b_k) - self._departing_bearing)))
            self._departing_bearing = float(b_k)
            if not self._lies_beyond(boat, k, self.target_xy) or self._departing_rad >= 2 * math.pi:
                events.append(f"clear of buoy {self.plan.buoy_ids[k]}: on to "
                              + (f"buoy {self.plan.buoy_ids[self.buoy_index]}" if self.phase == CIRCLE else "home"))
                self.departing = None

        target = self.target_xy
        bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, target[0], target[1])

        # 2. obstacles (target buoy masked)
        ranges, min_range, obstacle = None, math.inf, False
        if scan is not None:
            ranges = self._masked(boat, scan)
            min_range = float(ranges.min()) if ranges.size else math.inf
            obstacle = min_range < scan.range_max_m
            if not self.avoiding and self._should_avoid(boat, scan, ranges, min_range):
                self.avoiding = True
                self._lock(boat)
                beside = self._buoy_to_starboard(boat) if self.cfg.avoid_mirror else None
                if beside is not None:    # the return to port as well: squeezed, the turn away from it stands
                    heading = scan.pose[2] if scan.pose is not None else boat.heading_rad
                    course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
                    off = float(wrap_angle(float(np.asarray(scan.angles_rad)[int(np.argmin(ranges))]) + heading - course))
                    if off > self.cfg.avoid_mirror_max_port_rad:
                        beside = None
                self.avoid_mirrored = beside is not None
                events.append(f"obstacle at {min_range:.1f} m: reference locked at "
                              f"({boat.x_m:.1f}, {boat.y_m:.1f}) heading {math.degrees(wrap_angle(boat.heading_rad)):.0f}°"
                              + ("" if beside is None else f"; buoy {self.plan.buoy_ids[beside]} on the starboard hand: "
                                 "mirrored manoeuvre (turn to port)"))
                self._switch(boat.t_s, "avoid", f"approaching obstacle at {min_range:.1f} m", events)
            elif self.avoiding and not obstacle:
                self.avoiding = False
                events.append("radar clear")

        # 3. encode for the active module
        if self.avoiding and ranges is None:
            events.append("radar blind during avoidance")
            self._switch(boat.t_s, "stop", "radar blind during avoidance", events)
            return self._command("stop", {}, False, math.inf, events)
        if self.avoiding:
            if self.avoid_steps >= self.cfg.avoid_horizon_steps:
                self._lock(boat)
                events.append("avoidance horizon reached: reference re-locked")
            self.avoid_steps += 1
            x_ref, y_ref, theta_ref = self.reference
            motion = ob.to_local_frame(boat.x_m, boat.y_m, boat.heading_rad, boat.vx_mps, boat.vy_mps,
                                       boat.yaw_rate_rps, x_ref, y_ref, theta_ref)
            image = self.encoder.encode(ranges, scan.angles_rad, boat.heading_rad, theta_ref)
            if self.avoid_mirrored:   # drawn θ_ref up about the centre column: a flip mirrors the world
                image, motion = np.ascontiguousarray(image[:, ::-1]), ob.mirror_local_motion(motion)
            inputs = {"radar_image": image[None, None], "motion": motion[None]}
            cmd = self._command("avoid", inputs, obstacle, min_range, events)
            cmd.rudder_sign = -1.0 if self.avoid_mirrored else 1.0
            return cmd

        course = ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad)
        theta_e = ob.heading_error(course, bearing)
        if self.departing is not None:
            k = self.departing
            b_k, d_k = ob.goal_bearing(boat.x_m, boat.y_m, *self.plan.buoy_xy[k])
            sign = self._departing_sign
            obs = ob.circle_observation(sign * ob.heading_error(course, b_k), d_k - float(self.plan.orbit_radius_m[k]),
                                        sign * boat.yaw_rate_rps, 0.0)
            self._switch(boat.t_s, "circle", f"round buoy {self.plan.buoy_ids[k]} towards the next target", events)
            cmd = self._command("circle", {"obs": obs[None]}, obstacle, min_range, events)
            cmd.rudder_sign = sign
            return cmd
        if self.phase == CIRCLE and self.reapproach_xy is not None:
            p = self.reapproach_xy
            if math.hypot(boat.x_m - p[0], boat.y_m - p[1]) < 2.0:
                self.reapproach_xy = None
                events.append(f"re-approach point reached: circling buoy {self.plan.buoy_ids[self.buoy_index]} again")
            else:
                r_bearing, r_dist = ob.goal_bearing(boat.x_m, boat.y_m, p[0], p[1])
                obs = ob.goal_observation(ob.heading_error(course, r_bearing), r_dist, boat.yaw_rate_rps)
                self._switch(boat.t_s, "goal", f"re-approach of buoy {self.plan.buoy_ids[self.buoy_index]}", events)
                return self._command("goal", {"obs": obs[None]}, obstacle, min_range, events)
        if self.phase == CIRCLE and self.entering:
            wanted = self.plan.direction(self.buoy_index)
            radius = float(self.plan.orbit_radius_m[self.buoy_index])
            entry = None if wanted == "either" else orbit_entry_point((boat.x_m, boat.y_m), target, radius, wanted)
            if entry is None or math.hypot(boat.x_m - entry[0], boat.y_m - entry[1]) < 3.0 or d - radius < 1.5:
                self.entering = False
            else:
                e_bearing, e_dist = ob.goal_bearing(boat.x_m, boat.y_m, entry[0], entry[1])
                obs = ob.goal_observation(ob.heading_error(course, e_bearing), e_dist, boat.yaw_rate_rps)
                self._switch(boat.t_s, "goal", f"to the {wanted} entry of buoy {self.plan.buoy_ids[self.buoy_index]}",
                             events)
                return self._command("goal", {"obs": obs[None]}, obstacle, min_range, events)
        if self.phase == CIRCLE:
            radius = float(self.plan.orbit_radius_m[self.buoy_index])
            # beyond one lap the policy sees the progress of the current lap (it was trained on one)
            theta_obs = math.copysign(math.fmod(abs(self.orbit.theta_total_rad), 2 * math.pi), self.orbit.theta_total_rad)
            sign = -1.0 if self.mirrored else 1.0
            obs = ob.circle_observation(sign * theta_e, d - radius, sign * boat.yaw_rate_rps, sign * theta_obs)
            self._switch(boat.t_s, "circle", f"circle buoy {self.plan.buoy_ids[self.buoy_index]}", events)
            cmd = self._command("circle", {"obs": obs[None]}, obstacle, min_range, events)
            cmd.rudder_sign = sign
            return cmd
        obs = ob.goal_observation(theta_e, d, boat.yaw_rate_rps)
        self._switch(boat.t_s, "goal", "return home", events)
        return self._command("goal", {"obs": obs[None]}, obstacle, min_range, events)

    def _command(self, module, inputs, obstacle, min_range, events) -> Command:
        return Command(module, inputs, self.phase, self.buoy_index, self.orbit.theta_total_rad, obstacle,
                       min_range, events)
