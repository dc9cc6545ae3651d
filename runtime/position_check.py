"""Is the boat's reported position one it could have reached? (A GPS glitch, an EKF reset.)

Each reported position is compared with where the last trusted one puts the boat now: the
trusted position carried on by its velocity, give or take what the boat could have done
meanwhile — a change of velocity of at most ``max_accel_mps2`` (a boat's thrust, or its drag
when it coasts), never faster than ``max_speed_mps``, and a fixed ``tolerance_m`` for GNSS
noise and the EKF's own corrections:

    ‖p − (p₀ + v₀·Δt)‖ ≤ tolerance_m + min(½·a_max·Δt², (v_max + ‖v₀‖)·Δt),   Δt = t − t₀ ≤ horizon_s

A position outside that is a *jump*: it is not steered on (the control step coasts: throttle
neutral, rudder amidships) and not trusted. Positions that fall back inside the bound end the
glitch. One that stays outside for ``hold_after_s`` is a glitch that persists: the step asks the
shell to put the vehicle in HOLD and wait for the operator, since nothing on board can say
which of the two positions is true. After ``horizon_s`` without a trusted position the
prediction is worth nothing and the check starts again from the next position (the boat was
not being steered on positions meanwhile).

Pure: values in, verdicts out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

POSITION_TOLERANCE_M = 3.0
"""GNSS noise and EKF corrections allowed at any Δt (an RTK-less GNSS wanders by a metre or two)."""
MAX_ACCEL_MPS2 = 2.0
"""The largest change of velocity a small boat makes in a second (full throttle from rest, or a
crash stop); ArduPilot's SITL motorboat reaches 2 m/s in about 2 s."""
MAX_SPEED_MPS = 5.0
"""Faster than any boat this runtime steers (the policies were trained at 2 m/s)."""
GLITCH_HOLD_AFTER_S = 5.0
"""A jump that persists this long (vehicle seconds) asks for HOLD."""
PREDICTION_HORIZON_S = 30.0


@dataclass(frozen=True)
class PositionVerdict:
    trusted: bool
    jump_m: float
    """How far the position lies outside where the boat could be (0 when trusted)."""
    glitch_s: float = 0.0
    """How long the jump has lasted (vehicle seconds)."""
    hold: bool = False
    """The jump has persisted for ``hold_after_s``: ask for HOLD."""
    event: str | None = None


class PositionCheck:
    def __init__(self, tolerance_m: float = POSITION_TOLERANCE_M, max_accel_mps2: float = MAX_ACCEL_MPS2,
                 hold_after_s: float = GLITCH_HOLD_AFTER_S, horizon_s: float = PREDICTION_HORIZON_S,
                 max_speed_mps: float = MAX_SPEED_MPS):
        self.tolerance_m, self.max_accel_mps2, self.max_speed_mps = tolerance_m, max_accel_mps2, max_speed_mps
        self.hold_after_s, self.horizon_s = hold_after_s, horizon_s
        self._trusted: tuple[float, float, float, float, float] | None = None
        self._glitch_since: float | None = None
        self._hold_asked = False
        self.jumps = 0

    def reset(self) -> None:
        """Trust the next position as it is (the operator has checked it)."""
        self._trusted, self._glitch_since, self._hold_asked = None, None, False

    def allowed_m(self, dt_s: float, speed_mps: float = 0.0) -> float:
        """How far from the straight-line prediction the boat can be after ``dt_s``, from ``speed_mps``."""
        return self.tolerance_m + min(0.5 * self.max_accel_mps2 * dt_s * dt_s, (self.max_speed_mps + speed_mps) * dt_s)

    def update(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> PositionVerdict:
        if self._trusted is None or t_s - self._trusted[0] > self.horizon_s or t_s < self._trusted[0]:
            self._trusted, self._glitch_since, self._hold_asked = (t_s, x_m, y_m, vx_mps, vy_mps), None, False
            return PositionVerdict(True, 0.0)
        t0, x0, y0, vx0, vy0 = self._trusted
        dt = t_s - t0
        off = math.hypot(x_m - (x0 + vx0 * dt), y_m - (y0 + vy0 * dt))
        allowed = self.allowed_m(dt, math.hypot(vx0, vy0))
        excess = off - allowed
        if excess <= 0.0:
            event = None
            if self._glitch_since is not None:
                event = (f"position consistent again after {t_s - self._glitch_since:.1f} s: steering on it "
                         f"again")
            self._trusted, self._glitch_since, self._hold_asked = (t_s, x_m, y_m, vx_mps, vy_mps), None, False
            return PositionVerdict(True, 0.0, event=event)
        event = None
        if self._glitch_since is None:
            self._glitch_since = t_s
            self.jumps += 1
            event = (f"position jump: the vehicle reports a position {off:.1f} m from where the boat can be "
                     f"({allowed:.1f} m allowed after {dt:.1f} s): not steering on it, coasting "
                     f"(throttle neutral, rudder amidships); HOLD if it lasts {self.hold_after_s:g} s")
        glitch_s = t_s - self._glitch_since
        hold = glitch_s >= self.hold_after_s and not self._hold_asked
        if hold:
            self._hold_asked = True
            event = (f"position jump for {glitch_s:.1f} s ({off:.1f} m off): the position cannot be trusted; "
                     "asking for HOLD")
        return PositionVerdict(False, excess, glitch_s, hold, event)
