"""The mission file's schema, as a JSON Schema (draft 2020-12) checked by ``jsonschema``.

The schema below is the single statement of what a mission file may contain: keys, types,
required keys, ranges and the two forms of a position. ``docs/mission-file.md`` explains
it for people; :mod:`runtime.mission` adds what a schema cannot say (unique ids, and the
geometry: overlapping orbits, a home inside an orbit, positions far from the origin).

JSON Schema types are widened to what YAML gives Python: ``object`` is any mapping,
``array`` a list or tuple, ``integer`` an int (never a bool, never ``2.0``) and ``number``
an int or a finite float (never a bool, NaN or infinity).

Each schema node also carries the words of its messages, in keywords ``jsonschema``
ignores: ``x-expected`` (what the value should be), ``x-say`` (a different wording for
one keyword: ``minimum``, ``required`` ...), ``x-keys`` (the keys an unknown-key message
lists), ``x-choices``/``x-aliases`` (for a did-you-mean) and ``x-form`` (on the check of a
position's form). :func:`validate_into` turns each ``jsonschema`` error into one
:class:`~runtime.mission_checks.MissionIssue` worded like the rest of the project::

    buoys[1].orbit_radius: expected a positive number of metres, got -3

Only the first failing keyword of a node is reported (the order of the keywords in the
node is the order of the checks), and a position's values are checked only once its form
is right, so one mistake gives one message.

``jsonschema`` is imported on first use, not with this module: importing the runtime
does not pay for it, only reading a mission file does.
"""

from __future__ import annotations

import functools
import math
import numbers
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Literal

from runtime.constants import BUOY_RADIUS_M, ORBIT_TOLERANCE_M
from runtime.mission_checks import (
    _Checker, _choice_hint, _describe, _describe_number, _join, _safe_repr, _unknown_key_message,
)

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

_DIRECTION_ALIASES = {
    "clockwise": "cw", "counterclockwise": "ccw", "anticlockwise": "ccw", "any": "either",
    "both": "either",
}

LOCAL_KEYS = ("x", "y")
GEODETIC_KEYS = ("lat", "lon")
_POSITION_EXPECTED = "a mapping {x, y} (metres east, north of the origin) or {lat, lon} (degrees)"
_FINITE = {"minimum": -sys.float_info.max, "maximum": sys.float_info.max}  # ints beyond a float's range


def _one_of_ignoring_case(words: Sequence[str]) -> str:
    """A regular expression for any of ``words`` in any ASCII case, with spaces around."""
    spelled = ("".join(f"[{c.lower()}{c.upper()}]" if c.isalpha() else re.escape(c) for c in w) for w in words)
    return rf"^\s*(?:{'|'.join(spelled)})\s*$"


# ------------------------------------------------------------------ the schema
def _degrees(name: str, limit: int) -> dict:
    between = f"a {name} between {-limit} and {limit} degrees"
    return {"type": "number", "minimum": -limit, "maximum": limit,
            "x-expected": f"a finite {name} in degrees", "x-say": {"minimum": between, "maximum": between}}


_METRES = {"type": "number", **_FINITE, "x-expected": "a finite number of metres"}
_VALUES = {"x": _METRES, "y": _METRES, "lat": _degrees("latitude", 90), "lon": _degrees("longitude", 180)}
_LOCAL_FORM = {"required": list(LOCAL_KEYS), "not": {"anyOf": [{"required": [k]} for k in GEODETIC_KEYS]}}
_GEODETIC_FORM = {"required": list(GEODETIC_KEYS), "not": {"anyOf": [{"required": [k]} for k in LOCAL_KEYS]}}


def _position(forms: list, expected: str, form: str, keys: Sequence[str]) -> dict:
    """A position: unknown keys, then its form (``forms``: the accepted ones), then, once the
    form is right, its values."""
    return {
        "type": "object", "x-expected": expected, "x-keys": list(keys),
        "properties": dict.fromkeys(LOCAL_KEYS + GEODETIC_KEYS, True), "additionalProperties": False,
        "if": {"oneOf": forms}, "then": {"properties": _VALUES},
        "else": {"oneOf": forms, "x-form": form, "x-expected": expected},
    }


POSITION = _position([_LOCAL_FORM, _GEODETIC_FORM], _POSITION_EXPECTED, "any", LOCAL_KEYS + GEODETIC_KEYS)
ORIGIN = _position([_GEODETIC_FORM], "a mapping {lat, lon} in degrees", "geodetic", GEODETIC_KEYS)
"""The origin anchors the local frame, so only its geodetic form exists (x and y are
recognised, to say so, rather than reported as unknown keys)."""

_ID_LENGTH = f"at most {MAX_ID_LENGTH} printable characters"
ID = {
    "type": ["string", "integer"], "x-expected": "a string (or a whole number)",
    # a whole number becomes its decimal string, which must fit the same length
    "minimum": -(10 ** (MAX_ID_LENGTH - 1) - 1), "maximum": 10 ** MAX_ID_LENGTH - 1,
    "pattern": r"\S", "maxLength": MAX_ID_LENGTH, "format": "printable",
    "x-say": {"minimum": f"at most {MAX_ID_LENGTH} characters", "maximum": f"at most {MAX_ID_LENGTH} characters",
              "pattern": "a non-empty string", "maxLength": _ID_LENGTH, "format": _ID_LENGTH,
              "required": "a non-empty string"},
}

_RADIUS = {
    "type": "number", "exclusiveMinimum": 0, "minimum": MIN_ORBIT_RADIUS_M, "maximum": MAX_ORBIT_RADIUS_M,
    "x-expected": "a positive number of metres",
    "x-say": {"minimum": f"at least {MIN_ORBIT_RADIUS_M:g} m (buoy radius {BUOY_RADIUS_M:g} m + orbit tolerance "
                         f"{ORBIT_TOLERANCE_M:g} m + clearance {ORBIT_CLEARANCE_M:g} m)",
              "maximum": f"at most {MAX_ORBIT_RADIUS_M:g} m"},
}

BUOY = {
    "type": "object", "x-expected": "a mapping with id and position",
    "additionalProperties": False, "required": ["id", "position"],
    "properties": {
        "id": ID,
        "position": POSITION,
        "orbit_radius": _RADIUS,
        "direction": {"type": "string", "pattern": _one_of_ignoring_case(DIRECTIONS),
                      "x-expected": f"one of {', '.join(DIRECTIONS)}", "x-choices": DIRECTIONS,
                      "x-aliases": _DIRECTION_ALIASES},
        "laps": {"type": "integer", "minimum": 1, "maximum": MAX_LAPS,
                 "x-expected": f"a whole number of laps from 1 to {MAX_LAPS}"},
    },
}

MISSION_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "type": "object", "x-expected": "a mapping with keys buoys, home, origin at the top level",
    "additionalProperties": False, "required": ["buoys"],
    "properties": {
        "buoys": {"type": "array", "minItems": 1, "items": BUOY, "x-expected": "a non-empty list of buoys"},
        "home": POSITION,
        "origin": ORIGIN,
    },
}

TOP_KEYS: tuple[str, ...] = tuple(MISSION_SCHEMA["properties"])
BUOY_KEYS: tuple[str, ...] = tuple(BUOY["properties"])


# ------------------------------------------------------------------ the validator
def _is_integer(_checker, value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(checker, value: Any) -> bool:
    if _is_integer(checker, value):
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and _finite(value)


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except (OverflowError, ValueError, TypeError):
        return False


@functools.cache
def _validator_class():
    """The draft 2020-12 validator with YAML's types, and the ``printable`` format."""
    from jsonschema import Draft202012Validator, FormatChecker, validators

    types = Draft202012Validator.TYPE_CHECKER.redefine_many({
        "integer": _is_integer, "number": _is_number,
        "object": lambda _checker, value: isinstance(value, Mapping),
        "array": lambda _checker, value: isinstance(value, (list, tuple)),
    })
    formats = FormatChecker(())
    formats.checks("printable")(lambda value: not isinstance(value, str) or value.isprintable())
    return validators.extend(Draft202012Validator, type_checker=types), formats


def validate_into(chk: _Checker, instance: Any, schema: Mapping, path: str = "") -> set[str]:
    """Check ``instance`` against ``schema`` (a node of the schema above, found at ``path``
    in the file), adding every problem to ``chk``. Returns the paths of the values found
    invalid (not those of unknown keys, which leave the rest of their mapping usable)."""
    cls, formats = _validator_class()
    try:
        try:
            errors = list(cls(schema, format_checker=formats).iter_errors(instance))
        except ValueError:  # jsonschema's own messages repr() the value: an int too long to print
            errors = list(cls(schema, format_checker=formats).iter_errors(_printable(instance, {})))
    except Exception as exc:  # noqa: BLE001 - whatever the input, a MissionIssue, never a traceback
        chk.add(path, f"cannot be checked: {type(exc).__name__}: {_safe_repr(str(exc))}")
        return {path}
    seen: set[str] = set()
    invalid: set[str] = set()
    for error in errors:
        for where, message, is_value in _messages(error, path):
            if is_value and where in seen:
                continue  # one message per value: the first failing keyword
            seen.add(where)
            if is_value:
                invalid.add(where)
            chk.add(where, message)
    return invalid


class _LongInt(int):
    """An int too long for ``repr`` (Python refuses more than 4300 digits), shown in hex."""

    def __repr__(self) -> str:
        return hex(self)[:42] + "…"


def _printable(value: Any, memo: dict[int, Any]) -> Any:
    """A copy of ``value`` with every int too long to print made a :class:`_LongInt`
    (equal to it, so it validates the same); cycles (YAML aliases) are kept."""
    if isinstance(value, int) and not isinstance(value, bool):
        return _LongInt(value) if value.bit_length() > 14_000 else value
    if id(value) in memo:
        return memo[id(value)]
    if isinstance(value, list):
        out: Any = memo.setdefault(id(value), [])
        out.extend(_printable(v, memo) for v in value)
        return out
    if isinstance(value, Mapping):
        out = memo.setdefault(id(value), {})
        out.update((_printable(k, memo), _printable(v, memo)) for k, v in value.items())
        return out
    if isinstance(value, tuple):
        return tuple(_printable(v, memo) for v in value)
    return value


def _messages(error, base: str) -> Iterator[tuple[str, str, bool]]:
    """(field path, message, whether the value is invalid) for one ``jsonschema`` error."""
    path = base
    for part in error.absolute_path:
        path = _join(path, part)
    node, keyword, value = error.schema, error.validator, error.instance
    if keyword == "additionalProperties":
        known = node.get("x-keys", list(node["properties"]))
        for key in value:
            if not (isinstance(key, str) and key in node["properties"]):
                yield _join(path, key), _unknown_key_message(key, known), False
    elif keyword == "required":
        for key in error.validator_value:
            if key not in value:
                child = node["properties"][key]
                yield _join(path, key), f"required key missing: expected {_say(child, 'required')}", True
    elif "x-form" in node:
        if isinstance(value, Mapping):
            yield *_form_issue(value, path, node), True
    else:
        found = _describe_number(value) if keyword == "type" and node.get("type") == "number" else _describe(value)
        hint = _choice_hint(value, node["x-choices"], node["x-aliases"]) if "x-choices" in node else ""
        yield path, f"expected {_say(node, keyword)}, got {found}{hint}", True


def _say(node: Mapping, keyword: str) -> str:
    return node.get("x-say", {}).get(keyword, node["x-expected"])


def _form_issue(value: Mapping, path: str, node: Mapping) -> tuple[str, str]:
    """Why a position has the wrong form: local keys in an origin, a mix of both forms,
    neither form, or half of one."""
    keys = [k for k in LOCAL_KEYS + GEODETIC_KEYS if k in value]
    local = [k for k in keys if k in LOCAL_KEYS]
    geo = [k for k in keys if k in GEODETIC_KEYS]
    if node["x-form"] == "geodetic" and local:
        written = ", ".join(k if isinstance(k, str) and k.isidentifier() else _safe_repr(k) for k in value)
        return path, ("expected {lat, lon} in degrees (the origin anchors the local frame, so it cannot be given "
                      f"in local x/y), got keys {written}")
    if local and geo:
        return path, f"expected either {{x, y}} (metres) or {{lat, lon}} (degrees), not a mix, got keys {', '.join(keys)}"
    if not keys:
        return path, f"expected {node['x-expected']}, got {'an empty mapping' if not value else 'none of x, y, lat, lon'}"
    pair = LOCAL_KEYS if local else GEODETIC_KEYS
    missing = next(k for k in pair if k not in value)
    return _join(path, missing), f"required key missing: {{{', '.join(pair)}}} needs both, got only {', '.join(keys)}"


def id_text(value: Any) -> str:
    """A valid id as the mission keeps it: whole numbers as their decimal string."""
    return value if isinstance(value, str) else str(int(value))
