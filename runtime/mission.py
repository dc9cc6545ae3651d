"""The mission file: an ordered list of buoys to inspect, a home and a local origin.

Functional core: parsing and validation are pure (the only I/O is reading the file in
:func:`load_mission`). Nothing is sent to the boat until a :class:`Mission` exists, and
a :class:`Mission` exists only when the whole file is valid. The format, every limit and
example messages are in ``docs/mission-file.md``; docs/interfaces.md ("Mission file")
fixes the wire format.

Validation stands on a schema: keys, types, ranges and the forms of a position are the
JSON Schema in :mod:`runtime.mission_schema`, checked by ``jsonschema``; this module adds
the rules a schema cannot state (unique ids, geometry) and builds the model. The file is
read by :mod:`runtime.mission_yaml`, which also maps each field path to its line.

Errors are collected, not stopped at the first: a :class:`MissionError` carries every
problem found, one per line, each naming the file, the line (when read from a file),
the field path, what was expected and what was found::

    buoys.yaml:9: buoys[1].orbit_radius: expected a positive number of metres, got -3

Geometry (overlapping orbits, a home inside an orbit, positions absurdly far from the
origin) is checked as soon as positions can be placed in local metres: statically for
local ``{x, y}`` positions and for geodetic ones when the file gives an ``origin``;
otherwise in :meth:`Mission.resolve`, once the vehicle's home position is known.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.constants import ORBIT_RADIUS_M
from runtime.conventions import geodetic_to_enu
from runtime.mission_checks import (  # noqa: F401 - _MISSING, _check_choice, _describe: shared with sitl/scenario.py
    _MISSING, MissionError, MissionIssue, _Checker, _check_choice, _describe, _number_or_issue,
)
from runtime.mission_schema import (
    BUOY_KEYS, DIRECTIONS, GEODETIC_KEYS, ID, LOCAL_KEYS, MAX_ID_LENGTH, MAX_LAPS, MAX_ORBIT_RADIUS_M, MAX_RANGE_M,
    MIN_ORBIT_RADIUS_M, MISSION_SCHEMA, ORBIT_CLEARANCE_M, ORBIT_MARGIN_M, ORIGIN, POSITION, TOP_KEYS, Direction,
    id_text, validate_into,
)
from runtime.mission_yaml import _node_lines, read_yaml_file

__all__ = [
    "Buoy", "Direction", "DIRECTIONS", "Mission", "MissionError", "MissionIssue", "Position",
    "ResolvedMission", "load_mission", "parse_mission", "read_yaml_file",
    "MIN_ORBIT_RADIUS_M", "MAX_ORBIT_RADIUS_M", "ORBIT_MARGIN_M", "ORBIT_CLEARANCE_M", "MAX_LAPS",
    "MAX_RANGE_M", "MAX_ID_LENGTH", "TOP_KEYS", "BUOY_KEYS", "LOCAL_KEYS", "GEODETIC_KEYS",
]


# ------------------------------------------------------------------ model
@dataclass(frozen=True)
class Position:
    """A point given either in local ENU metres (``x_m`` east, ``y_m`` north of the
    origin) or geodetically (WGS-84 ``lat_deg``, ``lon_deg``). Exactly one pair is set."""

    x_m: float | None = None
    y_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None

    def __post_init__(self):
        local = self.x_m is not None and self.y_m is not None
        geo = self.lat_deg is not None and self.lon_deg is not None
        given = sum(v is not None for v in (self.x_m, self.y_m, self.lat_deg, self.lon_deg))
        if not ((local and given == 2) or (geo and given == 2)):
            raise ValueError("Position needs exactly one of (x_m, y_m) or (lat_deg, lon_deg)")

    @classmethod
    def local(cls, x_m: float, y_m: float) -> Position:
        return cls(x_m=float(x_m), y_m=float(y_m))

    @classmethod
    def geodetic(cls, lat_deg: float, lon_deg: float) -> Position:
        return cls(lat_deg=float(lat_deg), lon_deg=float(lon_deg))

    @property
    def is_geodetic(self) -> bool:
        return self.lat_deg is not None

    def to_enu(self, origin: tuple[float, float] | None) -> tuple[float, float]:
        """Local ENU metres ``(x, y)``; geodetic positions need the ``(lat, lon)`` origin."""
        if not self.is_geodetic:
            return float(self.x_m), float(self.y_m)
        if origin is None:
            raise ValueError("a geodetic position needs an origin to be placed in local metres")
        x, y = geodetic_to_enu(self.lat_deg, self.lon_deg, origin[0], origin[1])
        return float(x), float(y)


@dataclass(frozen=True)
class Buoy:
    id: str
    position: Position
    orbit_radius_m: float = ORBIT_RADIUS_M
    direction: Direction = "either"
    laps: int = 1


@dataclass(frozen=True)
class ResolvedMission:
    """A mission in local ENU metres (x east, y north), ready for the runtime."""

    ids: tuple[str, ...]
    centres_xy: np.ndarray
    """(N, 2) buoy centres, metres, read-only."""
    orbit_radii_m: np.ndarray
    """(N,) orbit radii, metres, read-only."""
    directions: tuple[str, ...]
    laps: tuple[int, ...]
    home_xy: tuple[float, float]
    origin: tuple[float, float] | None
    """The (lat, lon) origin of the local frame; None for an all-local mission resolved
    without one."""
    origin_from_file: bool
    home_from_boat: bool
    source: str

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class Mission:
    """A valid mission file. Build it with :func:`load_mission` or :func:`parse_mission`."""

    buoys: tuple[Buoy, ...]
    home: Position | None = None
    """None: where the boat is when the mission starts."""
    origin: tuple[float, float] | None = None
    """(lat, lon) degrees; None: the vehicle's home position."""
    source: str = "<mission>"
    lines: Mapping[str, int] | None = field(default=None, repr=False, compare=False)
    """Field path → line in the file, for messages raised by :meth:`resolve`."""

    @property
    def needs_origin(self) -> bool:
        """True when some position is geodetic and the file names no origin: the
        vehicle's home position must then be given to :meth:`resolve`."""
        return self.origin is None and any(p.is_geodetic for p in self._positions())

    def _positions(self):
        yield from (b.position for b in self.buoys)
        if self.home is not None:
            yield self.home

    def resolve(self, origin_lat: float | None = None, origin_lon: float | None = None,
                boat_xy: Sequence[float] | None = None) -> ResolvedMission:
        """Place every position in local ENU metres and fill the defaults.

        ``origin_lat``, ``origin_lon``: the vehicle's home position, the origin used when
        the file has no ``origin`` (the file's ``origin`` wins when both exist).
        ``boat_xy``: the boat's local position at the start; it becomes home when the
        file has none, and it must not lie inside an orbit. Raises :class:`MissionError`
        for a missing origin or home and for geometry that only now can be checked
        (overlapping orbits, home inside an orbit, positions too far from the origin).
        """
        issues: list[MissionIssue] = []
        origin = self.origin
        if origin is None and (origin_lat is not None or origin_lon is not None):
            lat = _number_or_issue(origin_lat, "origin_lat", issues, "a finite latitude in degrees")
            lon = _number_or_issue(origin_lon, "origin_lon", issues, "a finite longitude in degrees")
            if lat is not None and not -90.0 <= lat <= 90.0:
                issues.append(MissionIssue("origin_lat",
                                           f"expected a latitude between -90 and 90 degrees, got {_describe(origin_lat)}"))
            if lon is not None and not -180.0 <= lon <= 180.0:
                issues.append(MissionIssue("origin_lon",
                                           f"expected a longitude between -180 and 180 degrees, got {_describe(origin_lon)}"))
            if not issues:
                origin = (lat, lon)
        if origin is None and not issues and self.needs_origin:
            issues.append(MissionIssue("origin", "geodetic positions need an origin: expected an 'origin' in "
                                       "the file or the vehicle's home position (origin_lat, origin_lon), got neither"))
        boat = None
        if boat_xy is not None:
            try:
                bx, by = boat_xy
            except (TypeError, ValueError):
                issues.append(MissionIssue("boat_xy",
                                           f"expected two numbers (x, y) in metres, got {_describe(boat_xy)}"))
            else:
                x = _number_or_issue(bx, "boat_xy[0]", issues, "a finite number of metres")
                y = _number_or_issue(by, "boat_xy[1]", issues, "a finite number of metres")
                if x is not None and y is not None:
                    boat = (x, y)
        if self.home is None and boat_xy is None:
            issues.append(MissionIssue("home", "expected a 'home' in the file or boat_xy (where the boat is "
                                       "when the mission starts), got neither"))
        if issues:
            raise MissionError(self.source, issues)

        centres = [b.position.to_enu(origin) for b in self.buoys]
        home = self.home.to_enu(origin) if self.home is not None else boat
        if self.home is not None:
            points = [("home", home)] + ([("boat_xy (the boat at the start)", boat)] if boat is not None else [])
        else:
            points = [("home (boat_xy, the boat at the start)", home)]
        chk = _Checker(self.lines)
        chk.adopt(_geometry_issues(list(enumerate(self.buoys)), centres, points))
        if chk.issues:
            raise MissionError(self.source, chk.issues)

        centres_arr = np.array(centres, dtype=float).reshape(-1, 2)
        radii = np.array([b.orbit_radius_m for b in self.buoys], dtype=float)
        centres_arr.setflags(write=False)
        radii.setflags(write=False)
        return ResolvedMission(
            ids=tuple(b.id for b in self.buoys), centres_xy=centres_arr, orbit_radii_m=radii,
            directions=tuple(b.direction for b in self.buoys), laps=tuple(b.laps for b in self.buoys),
            home_xy=(float(home[0]), float(home[1])), origin=origin,
            origin_from_file=self.origin is not None, home_from_boat=self.home is None,
            source=self.source)


# ------------------------------------------------------------------ geometry
def _geometry_issues(buoys: Sequence[tuple[int, Buoy]], centres: Sequence[tuple[float, float] | None],
                     points: Sequence[tuple[str, tuple[float, float] | None]]) -> list[MissionIssue]:
    """Range, overlap and inside-an-orbit checks on what is placed so far.

    ``buoys``: (index in the file, buoy); ``centres``: their local positions, None for
    one not placed yet; ``points``: (field path, local position or None) of home and
    the boat's start, which must lie outside every orbit.
    """
    issues: list[MissionIssue] = []
    for (i, b), c in zip(buoys, centres):
        if c is not None and math.hypot(*c) > MAX_RANGE_M:
            issues.append(MissionIssue(f"buoys[{i}].position", f"expected within {MAX_RANGE_M:g} m of the origin, "
                                       f"got {math.hypot(*c):.0f} m away (buoy {b.id!r})"))
    for path, point in points:
        if point is not None and math.hypot(*point) > MAX_RANGE_M:
            issues.append(MissionIssue(path, f"expected within {MAX_RANGE_M:g} m of the origin, "
                                       f"got {math.hypot(*point):.0f} m away"))
    for b_ in range(len(buoys)):
        for a_ in range(b_):
            (i, bi), (j, bj) = buoys[a_], buoys[b_]
            ci, cj = centres[a_], centres[b_]
            if ci is None or cj is None:
                continue
            d = math.hypot(cj[0] - ci[0], cj[1] - ci[1])
            need = bi.orbit_radius_m + bj.orbit_radius_m + 2.0 * ORBIT_MARGIN_M
            if d < need:
                issues.append(MissionIssue(
                    f"buoys[{j}].position",
                    f"orbit of {bj.id!r} overlaps the orbit of {bi.id!r} (buoys[{i}]): centres {d:.2f} m apart, "
                    f"expected at least {need:.2f} m (orbit radii {bi.orbit_radius_m:g} + {bj.orbit_radius_m:g} m "
                    f"plus {ORBIT_MARGIN_M:g} m margin each)"))
    for path, point in points:
        if point is None:
            continue
        for (i, b), c in zip(buoys, centres):
            if c is None:
                continue
            d = math.hypot(point[0] - c[0], point[1] - c[1])
            need = b.orbit_radius_m + ORBIT_MARGIN_M
            if d < need:
                issues.append(MissionIssue(
                    path, f"inside the orbit of {b.id!r} (buoys[{i}]): {d:.2f} m from its centre, expected at "
                          f"least {need:.2f} m (orbit radius {b.orbit_radius_m:g} m + {ORBIT_MARGIN_M:g} m margin)"))
    return issues


# ------------------------------------------------------------------ parsing
def _position_of(raw: Mapping) -> Position:
    """The :class:`Position` of a mapping the schema accepted."""
    if "x" in raw:
        return Position.local(raw["x"], raw["y"])
    return Position.geodetic(raw["lat"], raw["lon"])


def _check_position(chk: _Checker, value: Any, path: str, geodetic_only: bool = False) -> Position | None:
    """A position checked against the schema (``geodetic_only``: as the origin), its
    problems added to ``chk``; None when it is invalid."""
    return None if validate_into(chk, value, ORIGIN if geodetic_only else POSITION, path) else _position_of(value)


def _check_id(chk: _Checker, value: Any, path: str) -> str | None:
    """An id checked against the schema: a string, or a whole number turned into its
    decimal string (``id: 7`` is ``'7'``); None when it is invalid."""
    return None if validate_into(chk, value, ID, path) else id_text(value)


def _valid(invalid: set[str], path: str) -> bool:
    """No value at ``path`` or inside it was found invalid."""
    return not any(p in ("", path) or p.startswith((path + ".", path + "[")) for p in invalid)


def _buoys(chk: _Checker, raw_buoys: Any, invalid: set[str]) -> list[tuple[int, Buoy]]:
    """(index, buoy) of each buoy whose fields are all valid, and the unique-id check."""
    if not isinstance(raw_buoys, (list, tuple)):
        return []
    out: list[tuple[int, Buoy]] = []
    seen: dict[str, int] = {}
    for i, raw in enumerate(raw_buoys):
        path = f"buoys[{i}]"
        if not isinstance(raw, Mapping):
            continue
        unique = True
        if "id" in raw and _valid(invalid, f"{path}.id"):
            bid = id_text(raw["id"])
            if bid in seen:
                chk.add(f"{path}.id", f"expected a unique id, got {bid!r} again (first at buoys[{seen[bid]}])")
                unique = False
            else:
                seen[bid] = i
        if unique and all(_valid(invalid, f"{path}.{key}") for key in BUOY_KEYS):
            out.append((i, Buoy(id_text(raw["id"]), _position_of(raw["position"]),
                                float(raw.get("orbit_radius", ORBIT_RADIUS_M)),
                                raw.get("direction", "either").strip().lower(), int(raw.get("laps", 1)))))
    return out


def _file_order(issue: MissionIssue) -> tuple:
    """Sort key: by line, then in document order (top-level keys, each buoy in turn and its
    fields in schema order, home, origin); stable, so issues of one field keep their order."""
    top = re.match(r"\w*", issue.path)[0]
    buoy = re.match(r"buoys\[(\d+)\](?:\.(\w+))?", issue.path)
    return (issue.line is None, issue.line or 0, TOP_KEYS.index(top) + 1 if top in TOP_KEYS else 0,
            int(buoy[1]) if buoy else -1, BUOY_KEYS.index(buoy[2]) if buoy and buoy[2] in BUOY_KEYS else -1)


def parse_mission(data: Any, source: str = "<mission>", *, lines: Mapping[str, int] | None = None) -> Mission:
    """Validate already-loaded YAML data and build a :class:`Mission`.

    ``source`` names the file in every message; ``lines`` (optional) maps field paths
    such as ``buoys[1].orbit_radius`` to YAML line numbers. Raises :class:`MissionError`
    listing every problem; never any other exception, whatever ``data`` is.
    """
    chk = _Checker(lines)
    invalid = validate_into(chk, data, MISSION_SCHEMA)
    if not isinstance(data, Mapping):
        raise MissionError(source, chk.issues)
    placed = _buoys(chk, data.get("buoys"), invalid)
    home = _position_of(data["home"]) if "home" in data and _valid(invalid, "home") else None
    origin = None
    if "origin" in data and _valid(invalid, "origin"):
        o = _position_of(data["origin"])
        origin = (o.lat_deg, o.lon_deg)

    # Geometry on what can be placed now: local positions, and geodetic ones when the
    # file gives a valid origin. The rest waits for Mission.resolve.
    def place(p: Position | None):
        return None if p is None or (p.is_geodetic and origin is None) else p.to_enu(origin)

    chk.adopt(_geometry_issues(placed, [place(b.position) for _, b in placed], [("home", place(home))]))

    if chk.issues:
        raise MissionError(source, sorted(chk.issues, key=_file_order))
    return Mission(buoys=tuple(b for _, b in placed), home=home, origin=origin, source=source,
                   lines=dict(lines) if lines else None)


def load_mission(path: str | os.PathLike) -> Mission:
    """Read, parse and validate a mission file. Every failure is a :class:`MissionError`
    naming the file: missing or unreadable file, not UTF-8, empty, YAML syntax (with line
    and column), duplicate keys, and every schema and geometry problem."""
    source = os.fspath(path)
    data, node = read_yaml_file(source, "mission")
    if data is None:
        raise MissionError(source, [MissionIssue(
            "", "the file is empty: expected a mapping with a 'buoys' list (see docs/mission-file.md)")])
    lines: dict[str, int] = {}
    _node_lines(node, "", lines)
    return parse_mission(data, source, lines=lines)
