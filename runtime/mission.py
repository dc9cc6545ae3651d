"""The mission file: an ordered list of buoys to inspect, a home and a local origin.

Functional core: parsing and validation are pure (the only I/O is reading the file in
:func:`load_mission`). Nothing is sent to the boat until a :class:`Mission` exists, and
a :class:`Mission` exists only when the whole file is valid. The schema, every limit
and example messages are in ``docs/mission-file.md``; DESIGN.md ("Mission file") fixes
the wire format.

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

import difflib
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import yaml

from runtime.constants import BUOY_RADIUS_M, ORBIT_RADIUS_M, ORBIT_TOLERANCE_M
from runtime.conventions import geodetic_to_enu

__all__ = [
    "Buoy", "Direction", "DIRECTIONS", "Mission", "MissionError", "MissionIssue", "Position",
    "ResolvedMission", "load_mission", "parse_mission",
    "MIN_ORBIT_RADIUS_M", "MAX_ORBIT_RADIUS_M", "ORBIT_MARGIN_M", "MAX_LAPS",
    "MAX_RANGE_M", "MAX_ID_LENGTH",
]

# ------------------------------------------------------------------ limits
ORBIT_CLEARANCE_M = 0.7
"""Extra clearance kept between the inner edge of the orbit band and the buoy's
collision circle (covers position noise and the boat's own half-beam)."""

MIN_ORBIT_RADIUS_M = round(BUOY_RADIUS_M + ORBIT_TOLERANCE_M + ORBIT_CLEARANCE_M, 6)
"""2.0 m: the orbit band's inner edge (radius − D_t, D_t = 0.5 m) must stay clear of
the buoy's collision circle (R_buoy = 0.8 m) by ``ORBIT_CLEARANCE_M``."""

MAX_ORBIT_RADIUS_M = 100.0
"""A typo guard (``50`` for ``5.0``): the circle policy was trained at R_r = 5 m and
bigger circles are far outside what it has seen."""

ORBIT_MARGIN_M = round(BUOY_RADIUS_M + ORBIT_TOLERANCE_M, 6)
"""1.3 m: each buoy keeps clear a disc of ``orbit_radius + ORBIT_MARGIN_M`` (the outer
edge of the D_t tolerance band plus R_buoy). Two such discs must not intersect, and
home (and the boat's start) must lie outside all of them."""

MAX_LAPS = 100
"""Upper bound on ``laps`` (a typo guard)."""

MAX_RANGE_M = 10_000.0
"""Every position (buoys, home) must lie within this distance of the local origin: a
typo guard for coordinates (a swapped digit in a latitude is kilometres away), and
where the flat local ENU plane stops being a good model."""

MAX_ID_LENGTH = 64

Direction = Literal["cw", "ccw", "either"]
DIRECTIONS: tuple[str, ...] = ("cw", "ccw", "either")

TOP_KEYS = ("buoys", "home", "origin")
BUOY_KEYS = ("id", "position", "orbit_radius", "direction", "laps")
LOCAL_KEYS = ("x", "y")
GEODETIC_KEYS = ("lat", "lon")
ORIGIN_KEYS = GEODETIC_KEYS

_ALIASES = {  # common spellings difflib would not find
    "latitude": "lat", "longitude": "lon", "lng": "lon", "long": "lon",
    "east": "x", "north": "y", "radius": "orbit_radius", "orbit_radius_m": "orbit_radius",
    "r": "orbit_radius", "dir": "direction", "name": "id", "pos": "position",
    "loops": "laps", "turns": "laps",
}

_DIRECTION_ALIASES = {
    "clockwise": "cw", "counterclockwise": "ccw", "anticlockwise": "ccw", "any": "either",
    "both": "either",
}

_POSITION_EXPECTED = "a mapping {x, y} (metres east, north of the origin) or {lat, lon} (degrees)"


# ------------------------------------------------------------------ errors
@dataclass(frozen=True)
class MissionIssue:
    """One problem: where (field path, line) and what (expected, found)."""

    path: str
    """Field path such as ``buoys[1].orbit_radius``; empty for the document itself."""
    message: str
    line: int | None = None
    column: int | None = None

    def format(self, source: str) -> str:
        where = source
        if self.line is not None:
            where += f":{self.line}"
            if self.column is not None:
                where += f":{self.column}"
        return f"{where}: {self.path}: {self.message}" if self.path else f"{where}: {self.message}"


class MissionError(ValueError):
    """An invalid mission. ``str()`` gives every problem, one per line."""

    def __init__(self, source: str, issues: Sequence[MissionIssue]):
        self.source = source
        self.issues = tuple(issues)
        super().__init__("\n".join(issue.format(source) for issue in self.issues))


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


# ------------------------------------------------------------------ helpers
def _short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[:limit] + "…"


def _safe_repr(value: Any) -> str:
    try:
        return _short(repr(value))
    except Exception:  # noqa: BLE001 - e.g. an int too long to print; never fail describing
        return f"a {type(value).__name__}"


def _describe(value: Any) -> str:
    """What was found, short and YAML-flavoured, safe for any object."""
    if value is None:
        return "null (no value)"
    if isinstance(value, (bool, np.bool_)):
        return f"{'true' if value else 'false'} (a boolean)"
    if isinstance(value, str):
        return f"{_safe_repr(value)} (a string)" if value else "'' (an empty string)"
    if isinstance(value, numbers.Number):
        return _safe_repr(value)
    if isinstance(value, Mapping):
        return "a mapping" if value else "an empty mapping"
    if isinstance(value, (list, tuple)):
        return (f"a list of {len(value)} item{'s' if len(value) != 1 else ''}" if value else "an empty list")
    return f"a {type(value).__name__}"


def _join(path: str, key: Any) -> str:
    """Extend a field path by a sequence index or a mapping key."""
    if isinstance(key, int) and not isinstance(key, bool):
        return f"{path}[{_safe_repr(key)}]"
    if isinstance(key, str) and key.isidentifier():
        return f"{path}.{key}" if path else key
    return f"{path}[{_safe_repr(key)}]"


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _as_finite(value: Any) -> float | None:
    """A finite float, or None when ``value`` is not a finite real number."""
    if not _is_number(value):
        return None
    try:
        out = float(value)
    except (OverflowError, ValueError, TypeError):
        return None
    return out if math.isfinite(out) else None


def _number_or_issue(value: Any, path: str, issues: list, expected: str) -> float | None:
    out = _as_finite(value)
    if out is None:
        quoted = isinstance(value, str) and _as_finite(_try_float(value)) is not None
        found = f"{_safe_repr(value)} (a string; write it without quotes)" if quoted else _describe(value)
        issues.append(MissionIssue(path, f"expected {expected}, got {found}"))
    return out


def _try_float(text: str) -> float | None:
    try:
        return float(text)
    except (ValueError, OverflowError):
        return None


class _Checker:
    """Collects issues and knows the YAML line of each field path (when read from a file)."""

    def __init__(self, lines: Mapping[str, int] | None):
        self.issues: list[MissionIssue] = []
        self.lines = lines or {}

    def line_of(self, path: str) -> int | None:
        probe = path
        while probe:
            if probe in self.lines:
                return self.lines[probe]
            cut = max(probe.rfind("."), probe.rfind("["))
            probe = probe[:cut] if cut > 0 else ""
        return None

    def add(self, path: str, message: str, line_path: str | None = None) -> None:
        self.issues.append(MissionIssue(path, message, self.line_of(line_path if line_path is not None else path)))

    def adopt(self, issues: list[MissionIssue]) -> None:
        for issue in issues:
            self.add(issue.path, issue.message)

    def unknown_keys(self, mapping: Mapping, path: str, known: Sequence[str]) -> None:
        for key in mapping:
            if isinstance(key, str) and key in known:
                continue
            close = None
            if isinstance(key, str) and key.strip():
                close = _ALIASES.get(key.strip().lower())
                if close not in known:
                    matches = difflib.get_close_matches(key.strip().lower(), known, n=1, cutoff=0.6)
                    close = matches[0] if matches else None
            hint = f"; did you mean {close!r}?" if close else ""
            self.add(_join(path, key), f"unknown key, expected one of {', '.join(known)}{hint}")

    def number(self, value: Any, path: str, expected: str) -> float | None:
        found: list[MissionIssue] = []
        out = _number_or_issue(value, path, found, expected)
        self.adopt(found)
        return out


def _check_position(chk: _Checker, value: Any, path: str, geodetic_only: bool = False) -> Position | None:
    expected = "a mapping {lat, lon} in degrees" if geodetic_only else _POSITION_EXPECTED
    if not isinstance(value, Mapping):
        chk.add(path, f"expected {expected}, got {_describe(value)}")
        return None
    known = GEODETIC_KEYS if geodetic_only else LOCAL_KEYS + GEODETIC_KEYS
    if geodetic_only and any(k in value for k in LOCAL_KEYS):
        chk.unknown_keys({k: v for k, v in value.items() if k not in LOCAL_KEYS}, path, known)
        chk.add(path, "expected {lat, lon} in degrees (the origin anchors the local frame, so it cannot be "
                      "given in local x/y), got keys " + ", ".join(k if isinstance(k, str) and k.isidentifier()
                                                                 else _safe_repr(k) for k in value))
        return None
    chk.unknown_keys(value, path, known)
    has = [k for k in known if k in value]
    local = [k for k in has if k in LOCAL_KEYS]
    geo = [k for k in has if k in GEODETIC_KEYS]
    if local and geo:
        chk.add(path, f"expected either {{x, y}} (metres) or {{lat, lon}} (degrees), not a mix, "
                      f"got keys {', '.join(has)}")
        return None
    if not has:
        got = "an empty mapping" if not value else "none of x, y, lat, lon"
        chk.add(path, f"expected {expected}, got {got}")
        return None
    pair = LOCAL_KEYS if local else GEODETIC_KEYS
    missing = [k for k in pair if k not in value]
    if missing:
        chk.add(_join(path, missing[0]), f"required key missing: {{{', '.join(pair)}}} needs both, "
                                         f"got only {', '.join(has)}", line_path=path)
        return None
    if local:
        x = chk.number(value["x"], _join(path, "x"), "a finite number of metres")
        y = chk.number(value["y"], _join(path, "y"), "a finite number of metres")
        if x is None or y is None:
            return None
        return Position.local(x, y)
    lat = _check_angle(chk, value["lat"], _join(path, "lat"), "latitude", 90.0)
    lon = _check_angle(chk, value["lon"], _join(path, "lon"), "longitude", 180.0)
    ok = lat is not None and lon is not None
    return Position.geodetic(lat, lon) if ok else None


def _check_angle(chk: _Checker, value: Any, path: str, name: str, limit: float) -> float | None:
    out = chk.number(value, path, f"a finite {name} in degrees")
    if out is not None and not -limit <= out <= limit:
        chk.add(path, f"expected a {name} between {-limit:g} and {limit:g} degrees, got {_describe(value)}")
        return None
    return out


def _check_id(chk: _Checker, value: Any, path: str) -> str | None:
    """A string, or a whole number converted to its decimal string (``id: 7`` is ``'7'``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (str, numbers.Integral)):
        chk.add(path, f"expected a string (or a whole number), got {_describe(value)}")
        return None
    if not isinstance(value, str) and abs(int(value)) >= 10 ** MAX_ID_LENGTH:
        chk.add(path, f"expected at most {MAX_ID_LENGTH} characters, got {_describe(value)}")
        return None
    text = value if isinstance(value, str) else str(int(value))
    if not text.strip():
        chk.add(path, f"expected a non-empty string, got {_describe(value)}")
        return None
    if len(text) > MAX_ID_LENGTH or not text.isprintable():
        chk.add(path, f"expected at most {MAX_ID_LENGTH} printable characters, got {_describe(value)}")
        return None
    return text


def _check_radius(chk: _Checker, value: Any, path: str) -> float | None:
    r = chk.number(value, path, "a positive number of metres")
    if r is None:
        return None
    if r <= 0.0:
        chk.add(path, f"expected a positive number of metres, got {_describe(value)}")
    elif r < MIN_ORBIT_RADIUS_M:
        chk.add(path, f"expected at least {MIN_ORBIT_RADIUS_M:g} m (buoy radius {BUOY_RADIUS_M:g} m + orbit "
                      f"tolerance {ORBIT_TOLERANCE_M:g} m + clearance {ORBIT_CLEARANCE_M:g} m), got {_describe(value)}")
    elif r > MAX_ORBIT_RADIUS_M:
        chk.add(path, f"expected at most {MAX_ORBIT_RADIUS_M:g} m, got {_describe(value)}")
    else:
        return r
    return None


def _check_choice(chk: _Checker, value: Any, path: str, choices: Sequence[str], aliases: Mapping[str, str],
                  underscores: bool = False) -> str | None:
    """One of ``choices`` (case-insensitive, trimmed), else an issue with a did-you-mean drawn
    from ``aliases`` (keys without separators) or difflib (on the word with ``-``/spaces read
    as ``_`` when ``underscores``)."""
    if isinstance(value, str) and value.strip().lower() in choices:
        return value.strip().lower()
    hint = ""
    if isinstance(value, str):
        word = value.strip().lower()
        close = aliases.get(word.replace("-", "").replace(" ", "").replace("_", ""))
        if close is None:
            probe = word.replace("-", "_").replace(" ", "_") if underscores else word
            matches = difflib.get_close_matches(probe, choices, n=1, cutoff=0.6)
            close = matches[0] if matches else None
        hint = f"; did you mean {close!r}?" if close else ""
    chk.add(path, f"expected one of {', '.join(choices)}, got {_describe(value)}{hint}")
    return None


def _check_direction(chk: _Checker, value: Any, path: str) -> str | None:
    return _check_choice(chk, value, path, DIRECTIONS, _DIRECTION_ALIASES)


def _check_laps(chk: _Checker, value: Any, path: str) -> int | None:
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)) and 1 <= value <= MAX_LAPS:
        return int(value)
    chk.add(path, f"expected a whole number of laps from 1 to {MAX_LAPS}, got {_describe(value)}")
    return None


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
def parse_mission(data: Any, source: str = "<mission>", *, lines: Mapping[str, int] | None = None) -> Mission:
    """Validate already-loaded YAML data and build a :class:`Mission`.

    ``source`` names the file in every message; ``lines`` (optional) maps field paths
    such as ``buoys[1].orbit_radius`` to YAML line numbers. Raises :class:`MissionError`
    listing every problem; never any other exception, whatever ``data`` is.
    """
    chk = _Checker(lines)
    if not isinstance(data, Mapping):
        chk.add("", f"expected a mapping with keys {', '.join(TOP_KEYS)} at the top level, got {_describe(data)}")
        raise MissionError(source, chk.issues)
    chk.unknown_keys(data, "", TOP_KEYS)

    buoys: list[Buoy | None] = []
    raw_buoys = data.get("buoys", _MISSING)
    if raw_buoys is _MISSING:
        chk.add("buoys", "required key missing: expected a non-empty list of buoys", line_path="")
    elif not isinstance(raw_buoys, (list, tuple)) or not raw_buoys:
        chk.add("buoys", f"expected a non-empty list of buoys, got {_describe(raw_buoys)}")
    else:
        seen: dict[str, int] = {}
        for i, raw in enumerate(raw_buoys):
            path = f"buoys[{i}]"
            if not isinstance(raw, Mapping):
                chk.add(path, f"expected a mapping with id and position, got {_describe(raw)}")
                buoys.append(None)
                continue
            chk.unknown_keys(raw, path, BUOY_KEYS)
            ok = True
            if "id" in raw:
                bid = _check_id(chk, raw["id"], f"{path}.id")
                if bid is not None and bid in seen:
                    chk.add(f"{path}.id", f"expected a unique id, got {bid!r} again (first at buoys[{seen[bid]}])")
                    ok = False
                elif bid is not None:
                    seen[bid] = i
            else:
                chk.add(f"{path}.id", "required key missing: expected a non-empty string", line_path=path)
                bid = None
            if "position" in raw:
                pos = _check_position(chk, raw["position"], f"{path}.position")
            else:
                chk.add(f"{path}.position", f"required key missing: expected {_POSITION_EXPECTED}", line_path=path)
                pos = None
            radius = _check_radius(chk, raw["orbit_radius"], f"{path}.orbit_radius") \
                if "orbit_radius" in raw else ORBIT_RADIUS_M
            direction = _check_direction(chk, raw["direction"], f"{path}.direction") \
                if "direction" in raw else "either"
            laps = _check_laps(chk, raw["laps"], f"{path}.laps") if "laps" in raw else 1
            ok = ok and None not in (bid, pos, radius, direction, laps)
            buoys.append(Buoy(bid, pos, radius, direction, laps) if ok else None)

    home = _check_position(chk, data["home"], "home") if "home" in data else None
    origin = None
    if "origin" in data:
        o = _check_position(chk, data["origin"], "origin", geodetic_only=True)
        origin = (o.lat_deg, o.lon_deg) if o is not None else None

    # Geometry on what can be placed now: local positions, and geodetic ones when the
    # file gives a valid origin. The rest waits for Mission.resolve.
    def place(p: Position | None):
        return None if p is None or (p.is_geodetic and origin is None) else p.to_enu(origin)

    placed = [(i, b) for i, b in enumerate(buoys) if b is not None]
    chk.adopt(_geometry_issues(placed, [place(b.position) for _, b in placed], [("home", place(home))]))

    if chk.issues:  # in file order (stable: same-line issues keep their order)
        raise MissionError(source, sorted(chk.issues, key=lambda i: (i.line is None, i.line or 0)))
    return Mission(buoys=tuple(b for _, b in placed), home=home, origin=origin, source=source,
                   lines=dict(lines) if lines else None)


class _Missing:
    def __repr__(self):
        return "<missing>"


_MISSING = _Missing()


# ------------------------------------------------------------------ YAML
class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate mapping keys (safe_load keeps the last)."""

    def construct_object(self, node, deep=False):
        # PyYAML's scalar constructors let plain Python errors escape for values that match a
        # tag's pattern but do not convert: an int of more than 4300 digits (int() limit),
        # "2001-13-45" (a timestamp with month 13), "!!int 09", "!!float abc", "!!bool maybe"
        # (a KeyError), "!!timestamp yesterday" (an AttributeError). Re-raise them as a
        # ConstructorError with the node's position, so read_yaml_file reports file:line.
        try:
            return super().construct_object(node, deep=deep)
        except (yaml.YAMLError, RecursionError):
            raise  # read_yaml_file reports these itself
        except Exception as exc:  # noqa: BLE001 - whatever a constructor lets out is a bad value
            value = node.value if isinstance(node, yaml.ScalarNode) else node.tag
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read {_safe_repr(value)} as {node.tag.rsplit(':', 1)[-1]}: {exc}",
                node.start_mark) from None

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _value in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    continue  # unhashable: the base class reports it
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"found duplicate key {_safe_repr(key)} (first at line {first.line + 1})",
                        key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


def _node_lines(node, path: str, out: dict[str, int], depth: int = 0) -> None:
    """Field path → 1-based line, for the levels the schema has (aliases may make cycles)."""
    if depth > 4:
        return
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                key: Any = key_node.value
                if key_node.tag == "tag:yaml.org,2002:int":
                    try:
                        key = int(key)
                    except ValueError:
                        pass
                p = _join(path, key)
                out.setdefault(p, key_node.start_mark.line + 1)
                _node_lines(value_node, p, out, depth + 1)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            p = f"{path}[{i}]"
            out.setdefault(p, item.start_mark.line + 1)
            _node_lines(item, p, out, depth + 1)


def read_yaml_file(source: str, kind: str = "mission", error: type[MissionError] | None = None) -> tuple[Any, Any]:
    """(data, root node) of a YAML file read with the strict loader (duplicate keys refused).
    Every failure — missing or unreadable file, not UTF-8, YAML syntax (with line and column)
    — raises ``error`` (default :class:`MissionError`) naming the file; ``kind`` names the
    file in the messages ("mission", "scenario")."""
    error = error or MissionError

    def fail(message: str, line: int | None = None, column: int | None = None):
        return error(source, [MissionIssue("", message, line, column)])

    try:
        with open(source, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise fail(f"cannot read the {kind} file: no such file") from None
    except IsADirectoryError:
        raise fail(f"cannot read the {kind} file: it is a directory") from None
    except OSError as exc:
        raise fail(f"cannot read the {kind} file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"expected UTF-8 text, got byte 0x{raw[exc.start]:02x} at offset {exc.start}",
                   raw[:exc.start].count(b"\n") + 1) from None
    text = text.removeprefix("\ufeff")

    loader = None
    try:
        loader = _StrictLoader(text)
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = exc.problem or "invalid YAML"
        context = f" ({exc.context})" if exc.context else ""
        raise fail(f"invalid YAML: {problem}{context}", mark.line + 1 if mark else None,
                   mark.column + 1 if mark else None) from None
    except yaml.reader.ReaderError as exc:
        line = text[:exc.position].count("\n") + 1
        raise fail(f"invalid YAML: unacceptable character #x{exc.character:04x} ({exc.reason})", line) from None
    except yaml.YAMLError as exc:
        raise fail(f"invalid YAML: {exc}") from None
    except RecursionError:
        raise fail("invalid YAML: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, node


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
