"""Resuming an interrupted mission from the runtime's own JSON-lines log (``--resume``): the
same origin and home, the buoys already inspected skipped, θ_total of the current buoy kept."""

from __future__ import annotations

import json
from pathlib import Path

from runtime.settings import EXIT_OK


class ResumeError(ValueError):
    """The log given to --resume cannot be continued (missing, another mission, no start)."""


def resume_state_from_records(records, mission_sha256: str, source: str = "the log") -> dict:
    """The state to continue from, out of a runtime log's records (oldest first): the last
    ``mission_start`` record (origin, home) and the ``progress`` of the last tick after it.
    Returns ``{"complete": True}`` when that run ended with the mission complete."""
    start_i = None
    for i, r in enumerate(records):
        if isinstance(r, dict) and isinstance(r.get("mission_start"), dict):
            start_i = i
    if start_i is None:
        raise ResumeError(f"{source} holds no mission start record: nothing to resume")
    start = records[start_i]["mission_start"]
    if start.get("mission_sha256") != mission_sha256:
        raise ResumeError(f"{source} is the log of another mission file (sha256 {str(start.get('mission_sha256'))[:12]}…, "
                          f"this one is {mission_sha256[:12]}…): refusing to resume it")
    progress, t_last = None, None
    for r in records[start_i + 1:]:
        if not isinstance(r, dict):
            continue
        if isinstance(r.get("progress"), dict):
            progress, t_last = r["progress"], r.get("t")
        if r.get("exit_code") == EXIT_OK:
            return {"complete": True}
    try:
        origin = (float(start["origin"][0]), float(start["origin"][1]))
        home_xy = (float(start["home_xy"][0]), float(start["home_xy"][1]))
    except (KeyError, TypeError, ValueError, IndexError):
        raise ResumeError(f"{source}: the mission start record lacks a valid origin and home") from None
    return {"complete": False, "origin": origin, "home_xy": home_xy, "progress": progress, "t": t_last}


def read_resume_state(log_path: Path, mission_sha256: str) -> dict:
    """:func:`resume_state_from_records` of a JSON-lines log file; a line cut short by a kill is skipped."""
    try:
        text = Path(log_path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise ResumeError(f"cannot read the log {log_path} to resume from: {e.strerror or e}") from None
    records = []
    for line in text.splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return resume_state_from_records(records, mission_sha256, source=str(log_path))
