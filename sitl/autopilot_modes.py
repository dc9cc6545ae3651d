"""ArduRover's mode table for the mock autopilot (:mod:`sitl.mock_autopilot`).

The numbers are ``Mode::Number`` of ``Rover/mode.h``; the flags are what HEARTBEAT reports
for each mode and whether entering it while armed needs a position estimate.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModeInfo:
    name: str
    short_name: str = ""
    """The four-letter name ArduRover's AVAILABLE_MODES reports (``Mode::name4``)."""
    manual_input: bool = False
    """MAV_MODE_FLAG_MANUAL_INPUT_ENABLED in HEARTBEAT (``has_manual_input``)."""
    autopilot: bool = False
    """MAV_MODE_FLAG_GUIDED_ENABLED in HEARTBEAT (``is_autopilot_mode``)."""
    needs_position: bool = True
    """``requires_position() || requires_velocity()``: entering it while armed needs a position estimate."""


MANUAL, ACRO, STEERING, HOLD, LOITER, FOLLOW, SIMPLE, DOCK = 0, 1, 3, 4, 5, 6, 7, 8
CIRCLE, AUTO, RTL, SMART_RTL, GUIDED, INITIALISING = 9, 10, 11, 12, 15, 16

MODES: dict[int, ModeInfo] = {
    MANUAL: ModeInfo("MANUAL", "MANU", manual_input=True, needs_position=False),
    ACRO: ModeInfo("ACRO", "ACRO", manual_input=True),
    STEERING: ModeInfo("STEERING", "STER", manual_input=True),
    HOLD: ModeInfo("HOLD", "HOLD", needs_position=False),
    LOITER: ModeInfo("LOITER", "LOIT", autopilot=True),
    FOLLOW: ModeInfo("FOLLOW", "FOLL", autopilot=True),
    SIMPLE: ModeInfo("SIMPLE", "SMPL"),
    DOCK: ModeInfo("DOCK", "DOCK", autopilot=True),
    CIRCLE: ModeInfo("CIRCLE", "CIRC", autopilot=True),
    AUTO: ModeInfo("AUTO", "AUTO", autopilot=True),
    RTL: ModeInfo("RTL", "RTL", autopilot=True),
    SMART_RTL: ModeInfo("SMART_RTL", "SRTL", autopilot=True),
    GUIDED: ModeInfo("GUIDED", "GUID", autopilot=True),
    INITIALISING: ModeInfo("INITIALISING", "INIT", manual_input=True, needs_position=False),
}
"""Rover/mode.h ``Mode::Number`` (DOCK where compiled in). Only MANUAL drives; the others hold."""
MODE_NUMBERS = {info.name: number for number, info in MODES.items()}
