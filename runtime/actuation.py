"""Shaping of the rudder command between the policy and the autopilot.

:class:`RudderFilter` is a first-order low-pass on the commanded rudder, discretised
exactly for the control period: δ_out ← δ_out + (1 − e^(−Δt/τ))·(δ_cmd − δ_out).

Why: the policies were trained on hulls whose yaw rate lags the rudder (Nomoto T up to
1.5 s) and learned to damp the turn through the yaw-rate input. On a hull with no lag at
all — ArduPilot's SITL motorboat turns at the commanded rate instantly — that damping
feeds the policy's previous rudder straight back into the next one, and a stiff boat
(K·u > 1/gain) swings rudder stop to rudder stop. A steering actuator with a time
constant, which any real rudder servo has, gives the loop back the lag the policy knows.
Measured with ``usv-eval circle`` on a lag-free K = 0.71 hull: docs/runtime.md, "Rudder filter for lag-free hulls".
"""

from __future__ import annotations

import math

import numpy as np


class RudderFilter:
    """First-order low-pass of the rudder (rad); ``time_constant_s`` 0 passes commands through."""

    def __init__(self, time_constant_s: float, period_s: float, initial_rad=0.0):
        if time_constant_s < 0 or period_s <= 0:
            raise ValueError("time constant must be ≥ 0 and the period > 0")
        self.alpha = 1.0 if time_constant_s == 0 else 1.0 - math.exp(-period_s / time_constant_s)
        self.state = np.asarray(initial_rad, dtype=float).copy()

    def reset(self, value_rad=0.0, mask=None) -> None:
        if mask is None:
            self.state = np.broadcast_to(np.asarray(value_rad, dtype=float), np.shape(self.state)).copy()
        else:
            self.state[mask] = value_rad

    def __call__(self, command_rad):
        cmd = np.asarray(command_rad, dtype=float)
        if np.shape(self.state) != np.shape(cmd):
            self.state = np.broadcast_to(self.state, np.shape(cmd)).copy()
        self.state = self.state + self.alpha * (cmd - self.state)
        return float(self.state) if self.state.ndim == 0 else self.state.copy()
