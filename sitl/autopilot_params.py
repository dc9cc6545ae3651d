"""The mock autopilot's parameter table: ArduPilot-style typed parameters with legacy aliases.

:class:`Params` holds the values of a list of :class:`ParamSpec` (the per-hull list is
:func:`sitl.autopilot_presets.param_specs`), casts writes to the parameter's MAVLink type and
refuses unknown, read-only, non-finite and out-of-range values, as ``PARAM_SET`` does in
ArduPilot. :meth:`Params.value_message` builds the ``PARAM_VALUE`` reply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    ptype: int = M.MAV_PARAM_TYPE_REAL32
    readonly: bool = False
    minimum: float | None = None
    maximum: float | None = None


PARAM_ALIASES = {"SYSID_THISMAV": "MAV_SYSID", "SYSID_MYGCS": "MAV_GCS_SYSID"}
"""Names before ArduPilot 4.7 (from 4.7 on: ``MAV_SYSID`` / ``MAV_GCS_SYSID``); both are listed."""

_INT_RANGES = {M.MAV_PARAM_TYPE_INT8: (-128, 127), M.MAV_PARAM_TYPE_INT16: (-32768, 32767),
               M.MAV_PARAM_TYPE_INT32: (-2**31, 2**31 - 1)}


class Params:
    """A small ArduPilot-style parameter table: canonical names plus the legacy aliases."""

    def __init__(self, specs: list[ParamSpec]):
        self.specs = {s.name: s for s in specs}
        self.values = {s.name: float(s.default) for s in specs}
        self.names = [s.name for s in specs] + [a for a, c in PARAM_ALIASES.items() if c in self.specs]

    def canonical(self, name: str) -> str | None:
        name = PARAM_ALIASES.get(name, name)
        return name if name in self.specs else None

    def __getitem__(self, name: str) -> float:
        return self.values[self.canonical(name)]

    def __contains__(self, name: str) -> bool:
        return self.canonical(name) is not None

    def set(self, name: str, value: float, force: bool = False) -> bool:
        """Set (cast to the parameter's type); False when unknown, read-only (unless ``force``:
        the vehicle's own configuration at boot) or out of range."""
        c = self.canonical(name)
        if c is None:
            return False
        spec = self.specs[c]
        value = float(value)
        if (spec.readonly and not force) or not math.isfinite(value):
            return False
        if spec.ptype in _INT_RANGES:
            lo, hi = _INT_RANGES[spec.ptype]
            value = float(min(max(int(round(value)), lo), hi))
        if (spec.minimum is not None and value < spec.minimum) or (spec.maximum is not None and value > spec.maximum):
            return False
        self.values[c] = value
        return True

    def writable(self, name: str) -> bool:
        c = self.canonical(name)
        return c is not None and not self.specs[c].readonly

    def value_message(self, name: str) -> Any:
        c = self.canonical(name)
        return M.MAVLink_param_value_message(name.encode(), self.values[c], self.specs[c].ptype,
                                             len(self.names), self.names.index(name))

