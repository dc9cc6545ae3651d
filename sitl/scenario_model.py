"""What a scenario of the world simulator is: the file's model, and its placement in local metres.

:class:`Scenario` is a valid scenario file as written (positions local ENU ``{x, y}`` or
WGS-84 ``{lat, lon}``, angles in compass degrees); :mod:`sitl.scenario` builds it from the
file and validates every field. :meth:`Scenario.resolve` places it around an origin (the
file's, its mission's, or the vehicle's home): a :class:`ResolvedScenario` in local ENU
metres and radians (counter-clockwise from east), what :class:`sitl.world_truth.World` runs.
The compass → ENU conversions go through :mod:`runtime.conventions` only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from runtime import conventions as cv
from runtime.constants import BUOY_RADIUS_M, OBSTACLE_RADIUS_M, RADAR_BEAMS, RADAR_RANGE_M
from runtime.mission import MAX_RANGE_M, Buoy, Mission, MissionError, Position
from runtime.mission import _Checker  # the mission file's issue collector, shared on purpose

MIN_ASSUMED_OWN_SPEED_MPS = 0.5
"""Floor on the measured own speed used for an encounter's geometry (a boat still at rest
would make every encounter a stationary-target case)."""
DEFAULT_RATE_HZ = 10.0
DEFAULT_FRAME_ID = "radar"


class ScenarioError(MissionError):
    """An invalid scenario. ``str()`` gives every problem, one per line (as :class:`MissionError`)."""


# ------------------------------------------------------------------ model (as written in the file)
@dataclass(frozen=True)
class RadarConfig:
    beams: int = RADAR_BEAMS
    range_m: float = RADAR_RANGE_M
    rate_hz: float = DEFAULT_RATE_HZ
    frame_id: str = DEFAULT_FRAME_ID

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def angle_increment_rad(self) -> float:
        return 2.0 * math.pi / self.beams


@dataclass(frozen=True)
class Wind:
    """Constant wind. The world simulator only records it; whoever launches the mock autopilot
    passes it on (``VesselParams(wind_speed_mps=..., wind_direction_rad=towards_enu_rad)``)."""

    speed_mps: float = 0.0
    towards_deg: float = 90.0
    """Compass direction the wind blows *towards* (90: towards east, the paper's "to the right")."""

    @property
    def towards_enu_rad(self) -> float:
        """The same direction in the world frame (ENU, CCW from east): sitl.vessel's convention."""
        return float(cv.heading_ned_to_enu(math.radians(self.towards_deg)))


@dataclass(frozen=True)
class Trigger:
    position: Position
    radius_m: float


@dataclass(frozen=True)
class ConstantObstacle:
    """A vessel present from the start of the simulation, holding course and speed unless its
    ``behaviour`` says otherwise."""

    id: str
    start: Position
    course_deg: float
    """Compass course (clockwise from north)."""
    speed_mps: float
    radius_m: float = OBSTACLE_RADIUS_M
    behaviour: str = "hold"
    """How it behaves towards the own ship: one of :data:`sitl.traffic.BEHAVIOURS`."""

    @property
    def course_enu_rad(self) -> float:
        return float(cv.heading_ned_to_enu(math.radians(self.course_deg)))


@dataclass(frozen=True)
class EncounterObstacle:
    """A vessel spawned on a collision course when the own ship first enters ``trigger``."""

    id: str
    encounter: str
    """One of :data:`sitl.world.ENCOUNTERS`."""
    trigger: Trigger
    distance_m: float
    """Centre-to-centre distance from the own ship at the moment of the spawn."""
    speed_mps: float
    course_offset_deg: float = 0.0
    """Added to the encounter's nominal course, compass sense (positive: clockwise)."""
    miss_m: float = 0.0
    """Signed miss distance of :func:`sitl.world.collision_course_start`: the obstacle's track
    relative to the own ship passes this far to the *left of that relative motion* (head-on:
    positive passes down the own ship's starboard side); 0 is a collision course."""
    radius_m: float = OBSTACLE_RADIUS_M
    assumed_own_speed_mps: float | None = None
    """Own speed the geometry assumes; None: the measured speed, at least
    :data:`MIN_ASSUMED_OWN_SPEED_MPS`."""
    behaviour: str = "hold"
    """How it behaves towards the own ship once spawned: one of :data:`sitl.traffic.BEHAVIOURS`."""

    @property
    def course_offset_enu_rad(self) -> float:
        # a relative angle: clockwise (compass) → counter-clockwise (ENU) is a sign flip,
        # the same map as runtime.conventions.yaw_rate_ned_to_enu
        return float(cv.yaw_rate_ned_to_enu(math.radians(self.course_offset_deg)))


Obstacle = ConstantObstacle | EncounterObstacle


# ------------------------------------------------------------------ model (placed in local metres)
@dataclass(frozen=True)
class ResolvedConstant:
    id: str
    start_xy: tuple[float, float]
    course_rad: float
    """ENU course, CCW from east."""
    speed_mps: float
    radius_m: float
    behaviour: str = "hold"

    @property
    def velocity_xy(self) -> tuple[float, float]:
        return (self.speed_mps * math.cos(self.course_rad), self.speed_mps * math.sin(self.course_rad))


@dataclass(frozen=True)
class ResolvedEncounter:
    id: str
    encounter: str
    trigger_xy: tuple[float, float]
    trigger_radius_m: float
    distance_m: float
    speed_mps: float
    course_offset_rad: float
    """ENU sense (CCW positive)."""
    miss_m: float
    radius_m: float
    assumed_own_speed_mps: float | None
    behaviour: str = "hold"


@dataclass(frozen=True)
class ResolvedScenario:
    """A scenario in local ENU metres, ready for :class:`sitl.world_truth.World`."""

    buoy_ids: tuple[str, ...]
    buoy_xy: np.ndarray
    """(N, 2) buoy centres, read-only."""
    buoy_radius_m: float
    obstacles: tuple[ResolvedConstant | ResolvedEncounter, ...]
    radar: RadarConfig
    wind: Wind
    duration_s: float | None
    origin: tuple[float, float] | None
    source: str
    mission_path: str | None = None


@dataclass(frozen=True)
class Scenario:
    """A valid scenario file. Build it with :func:`load_scenario` or :func:`parse_scenario`."""

    buoys: tuple[Buoy, ...] = ()
    mission: Mission | None = None
    """The mission file named by ``mission:`` (its buoys are :attr:`buoys`)."""
    mission_path: str | None = None
    """The mission file's path as opened (relative to the scenario file's folder when written so)."""
    file_origin: tuple[float, float] | None = None
    """The scenario's own ``origin`` (lat, lon)."""
    buoy_radius_m: float = BUOY_RADIUS_M
    obstacles: tuple[Obstacle, ...] = ()
    radar: RadarConfig = RadarConfig()
    wind: Wind = Wind()
    duration_s: float | None = None
    source: str = "<scenario>"
    lines: Mapping[str, int] | None = field(default=None, repr=False, compare=False)

    @property
    def origin(self) -> tuple[float, float] | None:
        """The scenario's ``origin``, else the mission's; None: the vehicle's home decides."""
        if self.file_origin is not None:
            return self.file_origin
        return self.mission.origin if self.mission is not None else None

    @property
    def origin_source(self) -> str | None:
        if self.file_origin is not None:
            return "scenario"
        return "mission" if self.origin is not None else None

    def _positions(self):
        yield from (b.position for b in self.buoys)
        for o in self.obstacles:
            yield o.start if isinstance(o, ConstantObstacle) else o.trigger.position

    @property
    def needs_origin(self) -> bool:
        """True when some position is geodetic and neither file names an origin."""
        return self.origin is None and any(p.is_geodetic for p in self._positions())

    def resolve(self, origin_lat: float | None = None, origin_lon: float | None = None) -> ResolvedScenario:
        """Place every position in local ENU metres. ``origin_lat/lon``: the vehicle's home, used
        when neither the scenario nor its mission names an origin (a file's origin wins)."""
        origin = self.origin
        if origin is None and origin_lat is not None and origin_lon is not None:
            origin = (float(origin_lat), float(origin_lon))
        chk = _Checker(self.lines)
        if origin is None and self.needs_origin:
            chk.add("origin", "geodetic positions need an origin: expected an 'origin' in the scenario or "
                              "its mission, or the vehicle's home position, got none")
            raise ScenarioError(self.source, chk.issues)

        def place(p: Position, path: str) -> tuple[float, float]:
            x, y = p.to_enu(origin)
            if math.hypot(x, y) > MAX_RANGE_M:
                chk.add(path, f"expected within {MAX_RANGE_M:g} m of the origin, got {math.hypot(x, y):.0f} m away")
            return float(x), float(y)

        buoy_xy = [place(b.position, f"buoys[{i}].position") for i, b in enumerate(self.buoys)]
        obstacles: list[ResolvedConstant | ResolvedEncounter] = []
        for i, o in enumerate(self.obstacles):
            if isinstance(o, ConstantObstacle):
                obstacles.append(ResolvedConstant(o.id, place(o.start, f"obstacles[{i}].start"), o.course_enu_rad,
                                                  o.speed_mps, o.radius_m, o.behaviour))
            else:
                obstacles.append(ResolvedEncounter(
                    o.id, o.encounter, place(o.trigger.position, f"obstacles[{i}].trigger"), o.trigger.radius_m,
                    o.distance_m, o.speed_mps, o.course_offset_enu_rad, o.miss_m, o.radius_m,
                    o.assumed_own_speed_mps, o.behaviour))
        if chk.issues:
            raise ScenarioError(self.source, chk.issues)
        xy = np.array(buoy_xy, dtype=float).reshape(-1, 2)
        xy.setflags(write=False)
        return ResolvedScenario(tuple(b.id for b in self.buoys), xy, self.buoy_radius_m, tuple(obstacles),
                                self.radar, self.wind, self.duration_s, origin, self.source, self.mission_path)
