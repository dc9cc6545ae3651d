"""What the decide-and-encode unit reads and returns: the boat, a radar scan, the mission
plan, its settings and its per-tick decision. Plain data, no behaviour."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime import constants as C

CIRCLE, HOME, DONE = "circle", "home", "done"
"""Mission phases: circling buoy k, returning home, done (paper §4.2.4)."""

HOLD = "hold"
"""The module name of a tick on which no policy steers (mission complete or a safety stop)."""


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


@dataclass(frozen=True)
class DecideConfig:
    image_size_px: int = C.RADAR_IMAGE_SIZE_PX
    buoy_mask_margin_m: float = 0.75
    """Around R_buoy: covers 0.1 s of pose/scan misalignment at orbit speed (0.4 rad/s at 5 m)."""
    closing_speed_mps: float = 0.2
    """A confirmed return starts avoidance when its range closes faster than this …"""
    imminent_range_m: float = 3.0
    """… or when it lies closer than this."""
    untracked_repeat_m: float = 1.0
    """An untracked return inside the imminent range is one object on two scans only when the
    second lies this close to the first (sea clutter seldom repeats at one place)."""
    closing_window_s: float = 1.0
    """The closing speed is measured over at most this much radar history."""
    avoid_trigger: str = "tracks"
    """``tracks``: avoidance starts and ends on radar target tracks, per target, by CPA/TCPA and
    COLREGs rules 13–17 (:mod:`runtime.decide.encounters`); ``range``: on the nearest masked
    return closing faster than :attr:`closing_speed_mps`, ending when the scan is clear (§3.4
    as first built, kept for comparison)."""
    safe_cpa_m: float = 4.0
    """Tracks: a CPA (centre to centre) below this is a danger (contact is below R_usv + the
    vessel's 0.75 m: 1.75 m) …"""
    action_horizon_s: float = 15.0
    """… when it comes within this many seconds."""
    release_cpa_margin_m: float = 0.5
    """Avoidance ends only when every track passes at least safe_cpa_m plus this (or opens)."""
    stand_on_act_tcpa_s: float = 3.5
    """Stand-on vessel (rule 17(b)): act when a danger remains this close in time …"""
    stand_on_act_range_m: float = 6.0
    """… or this close in range: a vessel overtaking from astern closes slowly (1 m/s), and TCPA
    3.5 s alone finds it 3.5 m off, too close to turn clear."""
    head_on_doubt_tcpa_s: float = 5.0
    """A target within 20° of the bow whose role is in doubt (a young track) is met as head-on
    at once when its TCPA is below this (rule 14(c)); farther in time it is watched (7(c))."""
    avoid_horizon_steps: int = 100
    """The avoidance training episode's length: a longer manoeuvre re-locks its reference."""
    static_pass_m: float = C.BUOY_RADIUS_M + C.SAFETY_RADIUS_M + 1.0
    """A known buoy is avoided when the course passes its centre closer than this (2.8 m) …"""
    static_horizon_s: float = 10.0
    """… within this many seconds."""
    departure_turn_rad: float = math.radians(45.0)
    """Leaving an inspected buoy: the largest turn towards the buoy's side of the course the
    boat may start for its next target (beyond it, the boat goes on round the orbit)."""
    departure_abaft_rad: float = math.radians(120.0)
    """… counted only while the buoy bears no further aft than this from the course: a turn
    swings the hull round a circle abeam of it, which a buoy well astern is not on."""
    reapproach_after_rad: float = 2 * math.pi
    """Circling this far around the buoy outside the orbit band (θ_total stuck at 0) starts a
    re-approach: a policy that settled into a circle off the band never finishes on its own."""
    reapproach_progress_rad: float = 0.5
    """… with |θ_total| no larger than this all the way round (a brief pass through the band,
    which eq. 11 resets on leaving it, is no progress)."""
    reapproach_distance_m: float = 10.0
    """The re-approach point lies this far outside the orbit, on the boat's side of the buoy."""
    orbit_trim_time_constant_s: float = 5.0
    """The orbit's radial trim (:meth:`runtime.observations.OrbitProgress.update_trim`): the
    integral's time constant, a third of a lap of R = 5 m at 2 m/s (0: no trim) …"""
    orbit_trim_limit_m: float = 0.3
    """… its largest size …"""
    orbit_trim_band_m: float = 0.3
    """… the error it integrates is clipped to this …"""
    orbit_trim_after_rad: float = math.pi / 2
    """… and once this much of the lap is flown (the entry has settled)."""
    stand_off: bool = True
    """Leave the orbit and stop while a tracked vessel crosses it (:mod:`runtime.decide.stand_off`) …"""
    stand_off_horizon_s: float = 20.0
    """… when its straight track comes within the orbit radius + stand_off_margin_m of the buoy
    within this many seconds …"""
    stand_off_margin_m: float = 2.0
    stand_off_distance_m: float = 6.0
    """… waiting at most this far outside the orbit."""
    circle_sense: str | None = None
    """``cw``/``ccw``: the sense the circle policy flies when free to choose (its evaluation,
    :attr:`runtime.policy.OnnxPolicy.orbit_sense`; the control step fills it in). A buoy
    that asks for the other sense starts with the policy's world mirrored. None: learnt from
    the first buoy the policy holds, or from a wrong-way or off-band lap."""
    avoid_mirror: bool = False
    """Fly avoidance mirrored when a known buoy lies to starboard. Off by default: beside the
    keep-out it makes no measured difference to contacts (docs/results.md), it only spares
    the keep-out most of its turns."""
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
    keep_out_vessels: bool = True
    """The keep-out also turns away from a tracked vessel about to be hit (rules 2(b), 17(b))."""
    keep_out_vessel_pass_m: float = C.SAFETY_RADIUS_M + C.OBSTACLE_RADIUS_M + 0.5
    """Keep-out: no module may hold a course whose closest approach to a confirmed vessel
    track (relative motion, centres) is below this (2.25 m: contact at 1.75 m, 0.5 m of
    margin) …"""
    keep_out_vessel_horizon_s: float = 2.5
    """… within this many seconds: the last resort when the module steering fails to clear."""
    keep_out_lag_s: float = C.STEERING_LAG_S
    """Steering lag the keep-out allows for: the course is also checked as it will be after
    this long at the present yaw rate (a boat swinging towards a buoy keeps swinging until
    a new rudder takes hold). The control step sets it to the hull's steering lag plus the
    rudder filter's time constant (:class:`runtime.control.ControlConfig`)."""


@dataclass(frozen=True)
class KeepOutTurn:
    """The keep-out constraint's verdict: full rudder away from buoy ``buoy_index``, or from
    the vessel track ``track_id`` (``buoy_index`` None)."""

    buoy_index: int | None
    rudder_rad: float
    """+ turns the bow to port."""
    track_id: str | None = None


@dataclass(frozen=True)
class Decision:
    """The unit's output for one tick: who steers and what it sees, or why nobody does."""

    module: str
    """``circle``, ``goal``, ``avoid``, or :data:`HOLD` (no policy steers)."""
    inputs: dict[str, np.ndarray]
    phase: str
    buoy_index: int
    theta_total_rad: float
    obstacle: bool
    min_range_m: float
    events: tuple[str, ...] = ()
    rudder_sign: float = 1.0
    """Multiply the policy's rudder by this (−1 while a policy flies a mirrored world)."""
    keep_out: KeepOutTurn | None = None
    """Set when the keep-out constraint overrules the module: send its rudder instead."""
    mission_complete: bool = False
    """Home reached after the last buoy: the mission's end, never a safety stop."""
    tracks: tuple = ()
    """The radar target tracks this tick (:class:`runtime.tracking.TargetTrack`)."""
    avoid_track: str | None = None
    """While avoiding: the track the manoeuvre was started for."""
    safety_stop: str | None = None
    """Why the boat must stop (no policy steers, throttle neutral), or None."""

    @property
    def keep_out_buoy(self) -> int | None:
        return None if self.keep_out is None else self.keep_out.buoy_index


@dataclass
class Proposal:
    """A behaviour's bid for the helm: the module, its encoded inputs and why."""

    module: str
    inputs: dict[str, np.ndarray]
    reason: str
    rudder_sign: float = 1.0
    safety_stop: str | None = None
