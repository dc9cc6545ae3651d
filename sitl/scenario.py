"""The scenario file of the world simulator (``usv-sim-world``): buoys, obstacle vessels, radar, wind.

Pure: parsing and validation only (the only I/O is reading the scenario file and the mission
file it names, in :func:`load_scenario`). A :class:`Scenario` exists only when the whole file is
valid; the model and :meth:`Scenario.resolve`, which places it in local metres, are in
:mod:`sitl.scenario_model` (importable from here too). The schema, units and example messages are in ``docs/scenario-file.md``; the example is
``examples/scenario_multi_buoy.yaml`` (the paper's §4.2.4 scenario).

Validation follows the mission file (:mod:`runtime.mission`) and reuses its helpers: every
problem is collected (not only the first), each naming the file, the line, the field path,
what was expected and what was found; unknown keys are errors with a did-you-mean::

    scenario.yaml:14: obstacles[0].encounter: expected one of overtaking, head_on,
    right_crossing, left_crossing, got 'head-on' (a string); did you mean 'head_on'?

Frames and angles: positions are local ENU metres ``{x, y}`` (x east, y north of the origin)
or WGS-84 ``{lat, lon}``; every angle in the file is in **compass degrees** (clockwise from
north: 0 north, 90 east), converted once, here, to the world frame's ENU radians
(counter-clockwise from east) with :mod:`runtime.conventions`.

Encounter geometry is :func:`sitl.world.encounter_course` and
:func:`sitl.world.collision_course_start`, the same as the avoidance training environment.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from runtime import conventions as cv
from runtime.constants import BUOY_RADIUS_M, OBSTACLE_RADIUS_M
from runtime.mission import MAX_RANGE_M, Mission, MissionError, MissionIssue, load_mission, parse_mission, read_yaml_file
# the mission file's validation helpers: one implementation of every message and rule
from runtime.mission import (  # private helpers, shared on purpose
    _MISSING, _Checker, _check_choice, _check_id, _check_position, _describe, _node_lines,
)
# the model of a scenario, importable from here too
from sitl.scenario_model import (
    DEFAULT_FRAME_ID, DEFAULT_RATE_HZ, MIN_ASSUMED_OWN_SPEED_MPS, ConstantObstacle, EncounterObstacle, Obstacle,
    RadarConfig, ResolvedConstant, ResolvedEncounter, ResolvedScenario, Scenario, ScenarioError, Trigger, Wind,
)
from sitl.traffic import BEHAVIOURS
from sitl.world import ENCOUNTERS

__all__ = [
    "ConstantObstacle", "EncounterObstacle", "RadarConfig", "ResolvedConstant", "ResolvedEncounter",
    "ResolvedScenario", "Scenario", "ScenarioError", "Trigger", "Wind", "load_scenario",
    "parse_scenario", "MIN_ASSUMED_OWN_SPEED_MPS", "MAX_SPEED_MPS",
]

# ------------------------------------------------------------------ limits and keys
MAX_SPEED_MPS = 20.0
"""Typo guard on every speed (obstacles, wind, assumed own speed)."""
MAX_RADIUS_M = 50.0
"""Typo guard on obstacle radii and trigger radii."""
MAX_BEAMS = 100_000
MAX_RADAR_RANGE_M = 1000.0
MAX_RATE_HZ = 100.0
MAX_DURATION_S = 86_400.0

TOP_KEYS = ("mission", "buoys", "origin", "buoy_radius_m", "obstacles", "radar", "wind", "duration_s")
CONSTANT_KEYS = ("id", "start", "course_deg", "speed_mps", "radius_m", "behaviour")
ENCOUNTER_KEYS = ("id", "encounter", "trigger", "distance_m", "speed_mps", "course_offset_deg", "miss_m",
                  "radius_m", "assumed_own_speed_mps", "behaviour")
ALL_OBSTACLE_KEYS = tuple(dict.fromkeys(CONSTANT_KEYS + ENCOUNTER_KEYS))
TRIGGER_KEYS = ("x", "y", "lat", "lon", "radius_m")
RADAR_KEYS = ("beams", "range_m", "rate_hz", "frame_id")
WIND_KEYS = ("speed_mps", "towards_deg", "from_deg")

_ENCOUNTER_ALIASES = {
    "headon": "head_on", "crossingright": "right_crossing", "crossingleft": "left_crossing",
    "starboardcrossing": "right_crossing", "portcrossing": "left_crossing", "overtake": "overtaking",
    "rightcrossing": "right_crossing", "leftcrossing": "left_crossing",
}
_BEHAVIOUR_ALIASES = {"giveway": "give_way", "colregs": "give_way", "constant": "hold", "standon": "hold",
                      "ignores": "ignore", "rogue": "ignore"}


# ------------------------------------------------------------------ field checks
def _range_number(chk: _Checker, value: Any, path: str, unit: str, *, lo: float | None = None,
                  lo_open: bool = False, hi: float | None = None) -> float | None:
    """A finite number with optional bounds (``lo_open``: strictly above ``lo``)."""
    if lo is not None and lo_open:
        expected = f"a positive number of {unit}" if lo == 0 else f"a number of {unit} above {lo:g}"
    elif lo is not None:
        expected = f"a non-negative number of {unit}" if lo == 0 else f"a number of {unit} of at least {lo:g}"
    else:
        expected = f"a finite number of {unit}"
    out = chk.number(value, path, expected)
    if out is None:
        return None
    if lo is not None and (out <= lo if lo_open else out < lo):
        chk.add(path, f"expected {expected}, got {_describe(value)}")
        return None
    if hi is not None and out > hi:
        chk.add(path, f"expected at most {hi:g} {unit}, got {_describe(value)}")
        return None
    return out


def _whole(chk: _Checker, value: Any, path: str, lo: int, hi: int, what: str) -> int | None:
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)) and lo <= value <= hi:
        return int(value)
    chk.add(path, f"expected a whole number of {what} from {lo} to {hi}, got {_describe(value)}")
    return None


def _mapping(chk: _Checker, value: Any, path: str, what: str) -> Mapping | None:
    if isinstance(value, Mapping):
        return value
    chk.add(path, f"expected a mapping ({what}), got {_describe(value)}")
    return None


def _check_encounter(chk: _Checker, value: Any, path: str) -> str | None:
    return _check_choice(chk, value, path, ENCOUNTERS, _ENCOUNTER_ALIASES, underscores=True)


def _check_behaviour(chk: _Checker, raw: Mapping, path: str) -> str | None:
    """The obstacle's ``behaviour`` (:data:`sitl.traffic.BEHAVIOURS`), ``hold`` when absent."""
    if "behaviour" not in raw:
        return "hold"
    return _check_choice(chk, raw["behaviour"], f"{path}.behaviour", BEHAVIOURS, _BEHAVIOUR_ALIASES,
                         underscores=True)


def _check_trigger(chk: _Checker, value: Any, path: str) -> Trigger | None:
    raw = _mapping(chk, value, path, "{x, y, radius_m} or {lat, lon, radius_m}: the own ship fires it on "
                                     "first coming within radius_m of the point")
    if raw is None:
        return None
    chk.unknown_keys(raw, path, TRIGGER_KEYS)
    point = {k: v for k, v in raw.items() if k != "radius_m" and k in TRIGGER_KEYS}
    pos = _check_position(chk, point, path)
    if "radius_m" in raw:
        radius = _range_number(chk, raw["radius_m"], f"{path}.radius_m", "metres", lo=0, lo_open=True,
                               hi=MAX_RADIUS_M)
    else:
        chk.add(f"{path}.radius_m", "required key missing: expected a positive number of metres", line_path=path)
        radius = None
    return Trigger(pos, radius) if pos is not None and radius is not None else None


def _check_obstacle(chk: _Checker, raw: Any, path: str) -> Obstacle | None:
    if not isinstance(raw, Mapping):
        chk.add(path, f"expected a mapping with id and either start (constant velocity) or encounter "
                      f"(triggered), got {_describe(raw)}")
        return None
    has_start, has_encounter = "start" in raw, "encounter" in raw
    if has_start and has_encounter:
        chk.add(path, "expected either start (a constant-velocity vessel) or encounter (a triggered "
                      "encounter), not both")
        chk.unknown_keys(raw, path, ALL_OBSTACLE_KEYS)
        return None
    if not has_start and not has_encounter:
        chk.unknown_keys(raw, path, ALL_OBSTACLE_KEYS)
        chk.add(path, "required key missing: expected start (a constant-velocity vessel: start, course_deg, "
                      "speed_mps) or encounter (a triggered encounter: encounter, trigger, distance_m, "
                      "speed_mps)")
        return None
    known = CONSTANT_KEYS if has_start else ENCOUNTER_KEYS
    chk.unknown_keys(raw, path, known)

    def required(key: str, expected: str):
        if key in raw:
            return raw[key]
        chk.add(f"{path}.{key}", f"required key missing: expected {expected}", line_path=path)
        return _MISSING

    oid = required("id", "a non-empty string")
    oid = _check_id(chk, oid, f"{path}.id") if oid is not _MISSING else None

    def speed(key: str, lo_open: bool) -> float | None:
        v = required(key, "a number of metres per second")
        return None if v is _MISSING else _range_number(chk, v, f"{path}.{key}", "metres per second", lo=0,
                                                         lo_open=lo_open, hi=MAX_SPEED_MPS)

    radius = _range_number(chk, raw["radius_m"], f"{path}.radius_m", "metres", lo=0, lo_open=True,
                           hi=MAX_RADIUS_M) if "radius_m" in raw else OBSTACLE_RADIUS_M
    behaviour = _check_behaviour(chk, raw, path)
    if has_start:
        start = _check_position(chk, raw["start"], f"{path}.start")
        course = required("course_deg", "a compass course in degrees (clockwise from north)")
        course = None if course is _MISSING else chk.number(course, f"{path}.course_deg",
                                                            "a compass course in degrees (clockwise from north)")
        spd = speed("speed_mps", lo_open=False)
        if None in (oid, start, course, spd, radius, behaviour):
            return None
        return ConstantObstacle(oid, start, course, spd, radius, behaviour)

    encounter = _check_encounter(chk, raw["encounter"], f"{path}.encounter")
    trig = required("trigger", "a mapping {x, y, radius_m}")
    trig = None if trig is _MISSING else _check_trigger(chk, trig, f"{path}.trigger")
    dist = required("distance_m", "a positive number of metres")
    dist = None if dist is _MISSING else _range_number(chk, dist, f"{path}.distance_m", "metres", lo=0,
                                                        lo_open=True, hi=MAX_RANGE_M)
    spd = speed("speed_mps", lo_open=False)
    offset = chk.number(raw["course_offset_deg"], f"{path}.course_offset_deg", "a finite number of degrees") \
        if "course_offset_deg" in raw else 0.0
    if offset is not None and abs(offset) > 180.0:
        chk.add(f"{path}.course_offset_deg", f"expected between -180 and 180 degrees, got {_describe(offset)}")
        offset = None
    miss = chk.number(raw["miss_m"], f"{path}.miss_m", "a finite number of metres (signed)") \
        if "miss_m" in raw else 0.0
    own = _range_number(chk, raw["assumed_own_speed_mps"], f"{path}.assumed_own_speed_mps", "metres per second",
                        lo=0, lo_open=True, hi=MAX_SPEED_MPS) if "assumed_own_speed_mps" in raw else None
    if None not in (dist, radius) and dist <= radius:
        chk.add(f"{path}.distance_m", f"expected more than radius_m ({radius:g} m): the obstacle would spawn "
                                      f"on top of the own ship, got {_describe(dist)}")
        dist = None
    if encounter == "overtaking" and own is not None and spd is not None and spd >= own:
        chk.add(f"{path}.speed_mps", f"expected less than assumed_own_speed_mps ({own:g} m/s): an overtaken "
                                     f"vessel must be slower than the own ship, got {_describe(spd)}")
        spd = None
    if None in (oid, encounter, trig, dist, spd, offset, miss, radius, behaviour) or (
            "assumed_own_speed_mps" in raw and own is None):
        return None
    return EncounterObstacle(oid, encounter, trig, dist, spd, offset, miss, radius, own, behaviour)


def _check_radar(chk: _Checker, value: Any) -> RadarConfig | None:
    raw = _mapping(chk, value, "radar", "beams, range_m, rate_hz, frame_id")
    if raw is None:
        return None
    chk.unknown_keys(raw, "radar", RADAR_KEYS)
    d = RadarConfig()
    beams = _whole(chk, raw["beams"], "radar.beams", 1, MAX_BEAMS, "beams") if "beams" in raw else d.beams
    rng = _range_number(chk, raw["range_m"], "radar.range_m", "metres", lo=0, lo_open=True,
                        hi=MAX_RADAR_RANGE_M) if "range_m" in raw else d.range_m
    rate = _range_number(chk, raw["rate_hz"], "radar.rate_hz", "hertz", lo=0, lo_open=True,
                         hi=MAX_RATE_HZ) if "rate_hz" in raw else d.rate_hz
    frame = raw.get("frame_id", d.frame_id)
    if not isinstance(frame, str) or not frame.strip() or not frame.isprintable():
        chk.add("radar.frame_id", f"expected a non-empty printable string, got {_describe(frame)}")
        frame = None
    if None in (beams, rng, rate, frame):
        return None
    return RadarConfig(beams, rng, rate, frame)


def _check_wind(chk: _Checker, value: Any) -> Wind | None:
    raw = _mapping(chk, value, "wind", "speed_mps and towards_deg (or from_deg)")
    if raw is None:
        return None
    ambiguous = [k for k in ("direction_deg", "direction") if k in raw]
    chk.unknown_keys({k: v for k, v in raw.items() if k not in ambiguous}, "wind", WIND_KEYS)
    for k in ambiguous:
        chk.add(f"wind.{k}", "unknown key: a wind direction is ambiguous (meteorology gives where the wind "
                             "comes from); expected towards_deg (where it blows to, 90 = towards east) or from_deg")
    if "speed_mps" in raw:
        spd = _range_number(chk, raw["speed_mps"], "wind.speed_mps", "metres per second", lo=0, hi=MAX_SPEED_MPS)
    else:
        chk.add("wind.speed_mps", "required key missing: expected a non-negative number of metres per second",
                line_path="wind")
        spd = None
    if "towards_deg" in raw and "from_deg" in raw:
        chk.add("wind", "expected one of towards_deg (where the wind blows to) or from_deg (where it comes "
                        "from, the meteorological convention), not both")
        return None
    if "towards_deg" in raw:
        towards = chk.number(raw["towards_deg"], "wind.towards_deg", "a compass direction in degrees")
    elif "from_deg" in raw:
        frm = chk.number(raw["from_deg"], "wind.from_deg", "a compass direction in degrees")
        towards = None if frm is None else (frm + 180.0) % 360.0
    elif spd is not None and spd > 0 and not ambiguous:
        chk.add("wind.towards_deg", "required key missing: expected towards_deg (compass degrees the wind blows "
                                    "towards, 90 = east) or from_deg", line_path="wind")
        towards = None
    else:
        towards = Wind().towards_deg
    if spd is None or towards is None:
        return None
    return Wind(spd, towards % 360.0)


def _check_mission_ref(chk: _Checker, value: Any, base_dir: str) -> tuple[Mission | None, str | None]:
    if not isinstance(value, str) or not value.strip():
        chk.add("mission", f"expected the path of a mission file (relative to the scenario file's folder), "
                           f"got {_describe(value)}")
        return None, None
    path = value if os.path.isabs(value) else os.path.join(base_dir, value)
    if not os.path.exists(path):
        chk.add("mission", f"expected an existing mission file (relative to the scenario file's folder), got "
                           f"{value!r}: no such file ({os.path.normpath(path)})")
        return None, path
    try:
        return load_mission(path), path
    except MissionError as exc:
        n = len(exc.issues)
        detail = "\n    ".join(str(exc).splitlines())
        chk.add("mission", f"expected a valid mission file, got {value!r} with {n} problem{'s' if n != 1 else ''}:"
                           f"\n    {detail}")
        return None, path


# ------------------------------------------------------------------ parsing
def _check_buoys(chk: _Checker, data: Mapping, source: str, lines: Mapping[str, int] | None,
                 base_dir: str) -> tuple[Mission | None, str | None, tuple, bool]:
    """``mission`` or ``buoys``: (mission, its path, the buoys, ok)."""
    mission, mission_path, buoys, ok = None, None, (), True
    if "mission" in data and "buoys" in data:
        chk.add("buoys", "expected either mission (a mission file whose buoys the world shows) or buoys (a list "
                         "in the mission-file format), not both")
        ok = False
    elif "mission" in data:
        mission, mission_path = _check_mission_ref(chk, data["mission"], base_dir)
        ok = mission is not None
        buoys = mission.buoys if mission is not None else ()
    elif "buoys" in data:
        try:
            buoys = parse_mission({"buoys": data["buoys"]}, source, lines=lines).buoys
        except MissionError as exc:
            chk.issues.extend(exc.issues)
            ok = False
    return mission, mission_path, buoys, ok


def _check_origin(chk: _Checker, value: Any, mission: Mission | None) -> tuple[tuple[float, float] | None, bool]:
    """The scenario's own ``origin``, which must agree with the mission's: (lat, lon) or None, ok."""
    o = _check_position(chk, value, "origin", geodetic_only=True)
    file_origin = (o.lat_deg, o.lon_deg) if o is not None else None
    ok = o is not None
    if o is not None and mission is not None and mission.origin is not None:
        dx, dy = cv.geodetic_to_enu(*mission.origin, *file_origin)
        if math.hypot(dx, dy) > 0.01:
            chk.add("origin", f"expected the mission's origin ({mission.origin[0]}, {mission.origin[1]}) or no "
                              f"origin (the runtime uses the mission's: both must share one frame), got "
                              f"({file_origin[0]}, {file_origin[1]}), {math.hypot(dx, dy):.1f} m away")
            ok = False
    return file_origin, ok


def _check_obstacles(chk: _Checker, raw_obstacles: Any) -> tuple[list[Obstacle], bool]:
    """The ``obstacles`` list, each valid and with a unique id: (obstacles, ok)."""
    obstacles: list[Obstacle] = []
    if raw_obstacles is None:
        raw_obstacles = []
    if not isinstance(raw_obstacles, (list, tuple)):
        chk.add("obstacles", f"expected a list of obstacle vessels, got {_describe(raw_obstacles)}")
        return obstacles, False
    ok = True
    seen: dict[str, int] = {}
    for i, raw in enumerate(raw_obstacles):
        obstacle = _check_obstacle(chk, raw, f"obstacles[{i}]")
        if obstacle is None:
            ok = False
            continue
        if obstacle.id in seen:
            chk.add(f"obstacles[{i}].id", f"expected a unique id, got {obstacle.id!r} again "
                                          f"(first at obstacles[{seen[obstacle.id]}])")
            ok = False
            continue
        seen[obstacle.id] = i
        obstacles.append(obstacle)
    return obstacles, ok


def parse_scenario(data: Any, source: str = "<scenario>", *, lines: Mapping[str, int] | None = None,
                   base_dir: str | os.PathLike | None = None) -> Scenario:
    """Validate already-loaded YAML data and build a :class:`Scenario`.

    ``base_dir``: where a relative ``mission:`` path is looked up (default: the folder of
    ``source``, or the working directory). Raises :class:`ScenarioError` listing every
    problem; never any other exception, whatever ``data`` is.
    """
    chk = _Checker(lines)
    if not isinstance(data, Mapping):
        chk.add("", f"expected a mapping with keys {', '.join(TOP_KEYS)} at the top level, got {_describe(data)}")
        raise ScenarioError(source, chk.issues)
    chk.unknown_keys(data, "", TOP_KEYS)
    if base_dir is None:
        base_dir = os.path.dirname(source) if not source.startswith("<") else os.getcwd()
    base_dir = os.fspath(base_dir) or "."

    mission, mission_path, buoys, ok = _check_buoys(chk, data, source, lines, base_dir)
    file_origin = None
    if "origin" in data:
        file_origin, origin_ok = _check_origin(chk, data["origin"], mission)
        ok = ok and origin_ok
    buoy_radius = BUOY_RADIUS_M
    if "buoy_radius_m" in data:
        buoy_radius = _range_number(chk, data["buoy_radius_m"], "buoy_radius_m", "metres", lo=0, lo_open=True,
                                    hi=MAX_RADIUS_M)
    obstacles, obstacles_ok = _check_obstacles(chk, data.get("obstacles", []))
    ok = ok and obstacles_ok
    radar = _check_radar(chk, data["radar"]) if "radar" in data else RadarConfig()
    wind = _check_wind(chk, data["wind"]) if "wind" in data else Wind()
    duration = None
    if "duration_s" in data and data["duration_s"] is not None:
        duration = _range_number(chk, data["duration_s"], "duration_s", "seconds", lo=0, lo_open=True,
                                 hi=MAX_DURATION_S)

    if chk.issues or not ok or None in (radar, wind, buoy_radius):
        if not chk.issues:  # defensive: every failed check adds an issue
            chk.add("", "invalid scenario")
        raise ScenarioError(source, sorted(chk.issues, key=lambda i: (i.line is None, i.line or 0)))
    return Scenario(buoys=tuple(buoys), mission=mission, mission_path=mission_path, file_origin=file_origin,
                    buoy_radius_m=buoy_radius, obstacles=tuple(obstacles), radar=radar, wind=wind,
                    duration_s=duration, source=source, lines=dict(lines) if lines else None)


# ------------------------------------------------------------------ reading
def load_scenario(path: str | os.PathLike, mission: str | os.PathLike | None = None) -> Scenario:
    """Read, parse and validate a scenario file (and the mission file it names, relative to the
    scenario file's folder, or ``mission`` instead). Every failure is a :class:`ScenarioError`
    naming the file."""
    source = os.fspath(path)
    data, node = read_yaml_file(source, "scenario", ScenarioError)
    if data is None:
        raise ScenarioError(source, [MissionIssue(
            "", "the file is empty: expected a mapping with buoys (or mission) and obstacles "
                "(see docs/scenario-file.md)")])
    if mission is not None and isinstance(data, dict):
        data["mission"] = os.path.abspath(os.fspath(mission))
    lines: dict[str, int] = {}
    _node_lines(node, "", lines)
    return parse_scenario(data, source, lines=lines, base_dir=os.path.dirname(os.path.abspath(source)))
