"""The preflight's output: a table for people, a JSON object for machines."""

from __future__ import annotations

import dataclasses
import shutil
import textwrap

from runtime.preflight.facts import CAUTIONS, FAIL, PASS, UNKNOWN, WARN, Check, ParamChange

SHOWN = {PASS: "pass", WARN: "WARN", UNKNOWN: "UNKNOWN", FAIL: "FAIL"}
LEVEL_W = 9


def _wrap(text: str, indent: int, width: int) -> list[str]:
    return textwrap.wrap(text, max(40, width - indent)) or [""]


def table(checks: list[Check], width: int | None = None) -> str:
    """One row per check: its name, pass / WARN / UNKNOWN / FAIL, the reason and (unless it
    passed) the fix."""
    width = width or min(shutil.get_terminal_size((110, 24)).columns, 130)
    name_w = max(len(c.id) for c in checks) + 2
    indent = name_w + LEVEL_W
    lines = [f"{'check':{name_w}}{'':{LEVEL_W}}reason"]
    for c in checks:
        reason = _wrap(c.reason, indent, width)
        lines.append(f"{c.id:{name_w}}{SHOWN[c.level]:{LEVEL_W}}{reason[0]}")
        lines += [" " * indent + r for r in reason[1:]]
        if c.fix and c.level != PASS:
            lines += [" " * indent + r for r in _wrap(f"fix: {c.fix}", indent, width)]
    return "\n".join(lines)


def summary(checks: list[Check], ready: bool, strict: bool = False) -> str:
    n = {level: sum(c.level == level for c in checks) for level in (PASS, WARN, UNKNOWN, FAIL)}
    counts = (f"{n[PASS]} passed, {n[WARN]} warning{'s' * (n[WARN] != 1)}"
              + (f", {n[UNKNOWN]} unknown" if n[UNKNOWN] else "") + f", {n[FAIL]} failed")
    if ready:
        return f"ready for usv-runtime: {counts}"
    blocking = [c.id for c in checks if c.level == FAIL or (strict and c.level in CAUTIONS)]
    cautions = n[WARN] + n[UNKNOWN]
    return f"NOT ready: {counts}{' (--strict: warnings count)' if strict and cautions else ''}: {', '.join(blocking)}"


def _number(value: float | None) -> str:
    return "not reported" if value is None else f"{value:g}"


def changes_text(changes: list[ParamChange]) -> str:
    return "\n".join(f"  {c.name}: {_number(c.current)} → {c.value:g} ({c.why})" for c in changes)


def as_json(link: str, url: str, checks: list[Check], ready: bool, exit_code: int,
            changes: list[ParamChange], fixed: dict | None = None) -> dict:
    """The JSON object of ``--json``: ``fixed`` maps each parameter written to ``{"written",
    "read_back", "error"}`` (``--fix`` only)."""
    return {"link": link, "mavsdk_url": url, "ready": ready, "exit_code": exit_code,
            "checks": [dataclasses.asdict(c) for c in checks],
            "recommended": [dataclasses.asdict(c) for c in changes], "fixed": fixed}
