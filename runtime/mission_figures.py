"""A run's figures, computed one way from its tick records: the runtime's summary, the embedded
run's figures file and chart, and ``usv-replay`` all take them from here, so they agree to the
last digit on the same run, whether it completed or was interrupted.

A tick record is the status record of one control tick (``t``, ``phase``, ``module``; the
log's and the recording's, docs/interfaces.md); the last one of a completed mission is the tick
that found it complete (``outcome`` ``mission complete``).
"""

from __future__ import annotations

POLICY_MODULES = ("goal", "circle", "avoid")
"""The modules that steer the boat; a change between two of them is a module switch."""


def mission_time_s(ticks) -> float | None:
    """Vehicle seconds from the first tick record to the last; None without any."""
    times = [r["t"] for r in ticks if r.get("t") is not None]
    return times[-1] - times[0] if times else None


def module_switches(ticks) -> list[tuple[float, str, str]]:
    """(mission time, from, to) of every change of the policy that steered, over the ticks a
    policy decided (a stop, a yield or the mission's end between two is no switch)."""
    out, last = [], None
    for r in ticks:
        if r.get("phase") is None or r.get("module") not in POLICY_MODULES:
            continue
        if last is not None and r["module"] != last:
            out.append((r["t"], last, r["module"]))
        last = r["module"]
    return out
