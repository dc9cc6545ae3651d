"""Issues and their wording, shared by the mission file and the scenario file.

A problem in an input file is a :class:`MissionIssue`: the field path, what is wrong and
what was expected, and the line in the file when it was read from one. A
:class:`MissionError` carries every issue found, one per line::

    buoys.yaml:9: buoys[1].orbit_radius: expected a positive number of metres, got -3

:class:`_Checker` collects issues and looks up each path's line. The ``_describe`` family
words what was found, short and YAML-flavoured, for any Python object (never raising), so
every message reads the same whichever check produced it: the mission schema
(:mod:`runtime.mission_schema`) or the scenario file's checks (``sitl/scenario.py``).
"""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

_ALIASES = {  # common spellings difflib would not find
    "latitude": "lat", "longitude": "lon", "lng": "lon", "long": "lon",
    "east": "x", "north": "y", "radius": "orbit_radius", "orbit_radius_m": "orbit_radius",
    "r": "orbit_radius", "dir": "direction", "name": "id", "pos": "position",
    "loops": "laps", "turns": "laps",
}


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


class _Missing:
    def __repr__(self):
        return "<missing>"


_MISSING = _Missing()
"""A key not given (distinct from a key given as null)."""


# ------------------------------------------------------------------ wording what was found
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


def _describe_number(value: Any) -> str:
    """As :func:`_describe`, telling to drop the quotes from a number written as a string."""
    if isinstance(value, str) and _as_finite(_try_float(value)) is not None:
        return f"{_safe_repr(value)} (a string; write it without quotes)"
    return _describe(value)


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


def _try_float(text: str) -> float | None:
    try:
        return float(text)
    except (ValueError, OverflowError):
        return None


def _number_or_issue(value: Any, path: str, issues: list, expected: str) -> float | None:
    out = _as_finite(value)
    if out is None:
        issues.append(MissionIssue(path, f"expected {expected}, got {_describe_number(value)}"))
    return out


# ------------------------------------------------------------------ did you mean
def _key_hint(key: Any, known: Sequence[str]) -> str:
    """``"; did you mean 'k'?"`` for an unknown key close to a known one, else ``""``."""
    close = None
    if isinstance(key, str) and key.strip():
        close = _ALIASES.get(key.strip().lower())
        if close not in known:
            matches = difflib.get_close_matches(key.strip().lower(), known, n=1, cutoff=0.6)
            close = matches[0] if matches else None
    return f"; did you mean {close!r}?" if close else ""


def _unknown_key_message(key: Any, known: Sequence[str]) -> str:
    return f"unknown key, expected one of {', '.join(known)}{_key_hint(key, known)}"


def _choice_hint(value: Any, choices: Sequence[str], aliases: Mapping[str, str], underscores: bool = False) -> str:
    """A did-you-mean for a string that is none of ``choices``, drawn from ``aliases`` (keys
    without separators) or difflib (on the word with ``-``/spaces read as ``_`` when
    ``underscores``); ``""`` when nothing is close."""
    if not isinstance(value, str):
        return ""
    word = value.strip().lower()
    close = aliases.get(word.replace("-", "").replace(" ", "").replace("_", ""))
    if close is None:
        probe = word.replace("-", "_").replace(" ", "_") if underscores else word
        matches = difflib.get_close_matches(probe, choices, n=1, cutoff=0.6)
        close = matches[0] if matches else None
    return f"; did you mean {close!r}?" if close else ""


# ------------------------------------------------------------------ collecting
class _Checker:
    """Collects issues and knows the YAML line of each field path (when read from a file)."""

    def __init__(self, lines: Mapping[str, int] | None):
        self.issues: list[MissionIssue] = []
        self.lines = lines or {}

    def line_of(self, path: str) -> int | None:
        """The line of ``path``, or of its nearest enclosing field in the file (a missing
        key is reported on the line of the mapping that lacks it)."""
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
            if not (isinstance(key, str) and key in known):
                self.add(_join(path, key), _unknown_key_message(key, known))

    def number(self, value: Any, path: str, expected: str) -> float | None:
        found: list[MissionIssue] = []
        out = _number_or_issue(value, path, found, expected)
        self.adopt(found)
        return out


def _check_choice(chk: _Checker, value: Any, path: str, choices: Sequence[str], aliases: Mapping[str, str],
                  underscores: bool = False) -> str | None:
    """One of ``choices`` (case-insensitive, trimmed), else an issue with a did-you-mean."""
    if isinstance(value, str) and value.strip().lower() in choices:
        return value.strip().lower()
    chk.add(path, f"expected one of {', '.join(choices)}, got {_describe(value)}"
                  f"{_choice_hint(value, choices, aliases, underscores)}")
    return None
