"""Mock autopilot: a MAVLink vehicle that answers like an ArduRover boat (``usv-mock-autopilot``).

A functional core and an imperative shell:

* :class:`Vehicle` is pure state — mode, armed flag, parameters, RC overrides with their
  times, servo outputs, hull state, simulation clock, home, per-link stream intervals.
  :meth:`Vehicle.handle` takes one decoded MAVLink message and :meth:`Vehicle.step`
  advances the simulation; both return the messages to send as ``(link, message)`` pairs
  (``link`` None = every link). No sockets, no wall clock: everything runs on the
  simulation clock, so the logic is tested without the network.
* :class:`MockAutopilot` owns the pymavlink connections (one per ``--out`` / ``--listen``
  endpoint; system 1, component 1, MAVLink 2, ardupilotmega), receives from all of them
  without blocking, steps the vehicle at a fixed physics rate (50 Hz of simulation time
  by default) with the simulation clock running ``SIM_SPEEDUP`` × wall time, and sends
  what the core returns.

What follows ArduRover (late-2025 source: ``Rover/``, ``libraries/GCS_MAVLink``,
``libraries/RC_Channel``, ``libraries/AR_Motors``, ``libraries/SITL/SIM_Sailboat.cpp``) and
what differs is listed in ``docs/mock-autopilot.md``. The boat is one of the hull presets
of :mod:`sitl.hulls`, driven by servo 1 (steering) and servo 3 (throttle).

Frames: the hull state is world ENU (:mod:`sitl.vessel`); every MAVLink field is NED and
converted through :mod:`runtime.conventions` only.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from runtime.conventions import (enu_to_geodetic, geodetic_to_enu, heading_enu_to_ned, heading_ned_to_enu,
                                 velocity_enu_to_ned, yaw_rate_enu_to_ned)
from runtime.signing import SIGNATURE_INVALID, SigningKeyError, enable_signing, load_signing_key
from sitl import hulls as H
from sitl.vessel import PSI, R, X, Y, VesselParams

M = mavlink

# ------------------------------------------------------------------ ArduRover modes
@dataclass(frozen=True)
class ModeInfo:
    name: str
    manual_input: bool = False
    """MAV_MODE_FLAG_MANUAL_INPUT_ENABLED in HEARTBEAT (``has_manual_input``)."""
    autopilot: bool = False
    """MAV_MODE_FLAG_GUIDED_ENABLED in HEARTBEAT (``is_autopilot_mode``)."""
    needs_position: bool = True
    """``requires_position() || requires_velocity()``: entering it while armed needs a position estimate."""


MANUAL, ACRO, STEERING, HOLD, LOITER, FOLLOW, SIMPLE, DOCK = 0, 1, 3, 4, 5, 6, 7, 8
CIRCLE, AUTO, RTL, SMART_RTL, GUIDED, INITIALISING = 9, 10, 11, 12, 15, 16

MODES: dict[int, ModeInfo] = {
    MANUAL: ModeInfo("MANUAL", manual_input=True, needs_position=False),
    ACRO: ModeInfo("ACRO", manual_input=True),
    STEERING: ModeInfo("STEERING", manual_input=True),
    HOLD: ModeInfo("HOLD", needs_position=False),
    LOITER: ModeInfo("LOITER", autopilot=True),
    FOLLOW: ModeInfo("FOLLOW", autopilot=True),
    SIMPLE: ModeInfo("SIMPLE"),
    DOCK: ModeInfo("DOCK", autopilot=True),
    CIRCLE: ModeInfo("CIRCLE", autopilot=True),
    AUTO: ModeInfo("AUTO", autopilot=True),
    RTL: ModeInfo("RTL", autopilot=True),
    SMART_RTL: ModeInfo("SMART_RTL", autopilot=True),
    GUIDED: ModeInfo("GUIDED", autopilot=True),
    INITIALISING: ModeInfo("INITIALISING", manual_input=True, needs_position=False),
}
"""Rover/mode.h ``Mode::Number`` (DOCK where compiled in). Only MANUAL drives; the others hold."""
MODE_NUMBERS = {info.name: number for number, info in MODES.items()}

# ------------------------------------------------------------------ parameters

@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    ptype: int = M.MAV_PARAM_TYPE_REAL32
    readonly: bool = False
    minimum: float | None = None
    maximum: float | None = None


def _param_specs(hull: str) -> list[ParamSpec]:
    ardurover = hull == "ardurover"
    return [
        ParamSpec("MAV_SYSID", 1, M.MAV_PARAM_TYPE_INT16, minimum=1, maximum=255),
        ParamSpec("MAV_GCS_SYSID", 255, M.MAV_PARAM_TYPE_INT16, minimum=1, maximum=255),
        ParamSpec("RC_OVERRIDE_TIME", 3.0),
        ParamSpec("FS_TIMEOUT", 1.5, minimum=0.0),
        ParamSpec("FS_ACTION", 2, M.MAV_PARAM_TYPE_INT8, minimum=0, maximum=6),
        ParamSpec("FS_GCS_ENABLE", 0, M.MAV_PARAM_TYPE_INT8, minimum=0, maximum=2),
        ParamSpec("FS_GCS_TIMEOUT", 5.0, minimum=0.0),
        ParamSpec("FS_OPTIONS", 0, M.MAV_PARAM_TYPE_INT32),
        # Rover/config.h defaults (2 m/s, 50 %); the SITL rover.parm sets 5 m/s and 30 %.
        ParamSpec("CRUISE_SPEED", 5.0 if ardurover else 2.0, minimum=0.0),
        ParamSpec("CRUISE_THROTTLE", 30 if ardurover else 50, M.MAV_PARAM_TYPE_INT8, minimum=0, maximum=100),
        ParamSpec("INITIAL_MODE", MANUAL, M.MAV_PARAM_TYPE_INT8),
        ParamSpec("ARMING_CHECK", 1, M.MAV_PARAM_TYPE_INT32),
        ParamSpec("FRAME_CLASS", 2, M.MAV_PARAM_TYPE_INT8, readonly=True),
        ParamSpec("MOT_SLEWRATE", 100, M.MAV_PARAM_TYPE_INT16, minimum=0, maximum=1000),
        ParamSpec("MOT_THR_MAX", 100, M.MAV_PARAM_TYPE_INT8, minimum=5, maximum=100),
        ParamSpec("SIM_SPEEDUP", 1.0, minimum=0.01, maximum=1000.0),
        *(ParamSpec(f"RC{ch}_{k}", v, M.MAV_PARAM_TYPE_INT16)
          for ch in (1, 3) for k, v in (("MIN", H.RC_MIN_US), ("TRIM", H.RC_TRIM_US), ("MAX", H.RC_MAX_US),
                                         ("DZ", H.RC_DEAD_ZONE_US))),
        *(ParamSpec(f"SERVO{ch}_{k}", v, M.MAV_PARAM_TYPE_INT16)
          for ch in (1, 3) for k, v in (("MIN", H.SERVO_MIN_US), ("TRIM", H.SERVO_TRIM_US), ("MAX", H.SERVO_MAX_US))),
    ]


PARAM_ALIASES = {"SYSID_THISMAV": "MAV_SYSID", "SYSID_MYGCS": "MAV_GCS_SYSID"}
"""Names before ArduPilot 4.7 (late-2025 source: ``MAV_SYSID`` / ``MAV_GCS_SYSID``); both are listed."""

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

    def set(self, name: str, value: float) -> bool:
        """Set (cast to the parameter's type); False when unknown, read-only or out of range."""
        c = self.canonical(name)
        if c is None:
            return False
        spec = self.specs[c]
        value = float(value)
        if spec.readonly or not math.isfinite(value):
            return False
        if spec.ptype in _INT_RANGES:
            lo, hi = _INT_RANGES[spec.ptype]
            value = float(min(max(int(round(value)), lo), hi))
        if (spec.minimum is not None and value < spec.minimum) or (spec.maximum is not None and value > spec.maximum):
            return False
        self.values[c] = value
        return True

    def value_message(self, name: str) -> Any:
        c = self.canonical(name)
        return M.MAVLink_param_value_message(name.encode(), self.values[c], self.specs[c].ptype,
                                             len(self.names), self.names.index(name))


# ------------------------------------------------------------------ telemetry streams
STREAMS: dict[int, tuple[str, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW", "RC_CHANNELS"),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "EKF_STATUS_REPORT"),
}
"""ArduPilot's stream groups (GCS_MAVLink_Parameters.cpp), restricted to what the mock sends."""

MESSAGE_IDS = {
    "HEARTBEAT": 0, "SYS_STATUS": 1, "SYSTEM_TIME": 2, "GPS_RAW_INT": 24, "ATTITUDE": 30,
    "LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33, "SERVO_OUTPUT_RAW": 36, "RC_CHANNELS": 65,
    "VFR_HUD": 74, "AUTOPILOT_VERSION": 148, "EKF_STATUS_REPORT": 193, "HOME_POSITION": 242,
}
MESSAGE_NAMES = {v: k for k, v in MESSAGE_IDS.items()}

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = (M.MAV_SEVERITY_CRITICAL, M.MAV_SEVERITY_WARNING,
                                                   M.MAV_SEVERITY_NOTICE, M.MAV_SEVERITY_INFO)
FORCE_ARM_MAGIC = (2989.0, 21196.0)
"""COMMAND_LONG 400 param2 values that skip the arming checks (GCS.h)."""
PREARM_DISPLAY_PERIOD_S = 30.0
FIRMWARE_TEXT = "ArduRover V4.7.0-dev (usv-mock-autopilot)"
FLIGHT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV
PREARM_NOT_READY = "AHRS: not using configured AHRS type"
"""What ArduPilot's SITL reports while its EKF is still starting."""

Out = tuple  # (link id or None for every link, pymavlink message)

READY_AFTER_DEFAULT_S = {"ours": 0.0, "ardurover": 2.0}
"""Default readiness delay (sim s) per hull; the real SITL arms after ~33 s (DESIGN.md)."""


@dataclass
class VehicleConfig:
    hull: str = "ours"
    home_lat_deg: float = 22.25
    home_lon_deg: float = 113.53
    home_alt_m: float = 0.0
    heading_deg: float = 0.0
    """Initial MAVLink yaw, degrees clockwise from north."""
    wind_speed_mps: float = 0.0
    wind_from_deg: float = 0.0
    """Compass direction the wind comes from (like ArduPilot's SIM_WIND_DIR). Acts on ``ours`` only."""
    ready_after_s: float | None = None
    """Simulated GPS/EKF settling (sim s) before arming is allowed; None: the hull's default."""
    init_time_s: float = 1.0
    """How long the vehicle stays in INITIALISING after boot (sim s)."""
    initial_mode: int = MANUAL
    position_before_ready: bool = False
    """Report the position before readiness (ArduPilot reports lat/lon 0 until it has a fix)."""
    stream_rate_hz: float = 2.0
    """Default rate of every stream group until a GCS asks for another (ArduRover's MAVn_* default is 1)."""
    speedup: float = 1.0
    sysid: int = 1
    compid: int = 1
    vessel_params: VesselParams | None = None
    throttle_map: str = "speed"
    rc_input_us: tuple[int, ...] = (1500,) * 16
    """The virtual receiver: what a channel reads without an override."""

    def resolved_ready_after_s(self) -> float:
        if self.ready_after_s is not None:
            return float(self.ready_after_s)
        return READY_AFTER_DEFAULT_S.get(self.hull, 0.0)


@dataclass
class LinkState:
    intervals_ms: dict[str, int] = field(default_factory=dict)
    next_due_us: dict[str, int] = field(default_factory=dict)


def _text(s: str) -> bytes:
    return s.encode("ascii", errors="replace")[:50]


def _field_str(value) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    return str(value).split("\x00", 1)[0]


class Vehicle:
    """The mock autopilot's functional core (module docstring)."""

    def __init__(self, config: VehicleConfig | None = None, hull: H.Hull | None = None):
        self.config = config or VehicleConfig()
        cfg = self.config
        if hull is None:
            wind_to_enu = heading_ned_to_enu(math.radians(cfg.wind_from_deg + 180.0))
            hull = H.make_hull(cfg.hull, wind_speed_mps=cfg.wind_speed_mps, wind_direction_rad=float(wind_to_enu),
                               **({"params": cfg.vessel_params, "throttle_map": cfg.throttle_map}
                                  if cfg.hull == "ours" else {}))
        self.hull = hull
        self.params = Params(_param_specs(cfg.hull))
        self.params.set("INITIAL_MODE", cfg.initial_mode)
        self.params.set("SIM_SPEEDUP", cfg.speedup)
        self.sysid, self.compid = cfg.sysid, cfg.compid
        self.params.set("MAV_SYSID", cfg.sysid)
        self.ready_after_s = cfg.resolved_ready_after_s()

        self.time_us = 0
        self.mode = INITIALISING
        self.armed = False
        self.ready = False
        self.home: tuple[float, float, float] | None = None
        self.state = self.hull.make_state(yaw_ned_rad=math.radians(cfg.heading_deg))
        self.rc_input = list(cfg.rc_input_us) + [0] * (18 - len(cfg.rc_input_us))
        self.rc_override = [0] * 18
        self.rc_override_time_us = [0] * 18
        self.servo = [0] * 16
        self.servo[0] = self.servo[2] = H.SERVO_TRIM_US
        self.steering = 0.0          # centi-degrees, −4500 … 4500 (+ = right)
        self.throttle = 0.0          # percent after the slew limit, −100 … 100
        self.links: dict[int, LinkState] = {}
        self.gcs_last_seen_us: int | None = None
        self.first_gcs_heartbeat: tuple[int, int, int] | None = None
        """(sysid, compid, link) of the first GCS heartbeat, for the shell to announce."""
        self.failsafe_on = False
        self.failsafe_start_us = 0
        self.failsafe_triggered = False
        self._last_prearm_report_us: int | None = None
        self._boot_texts_sent = False
        self.stats = {"received": 0, "bad_data": 0, "unhandled": 0, "not_for_us": 0, "rejected_override": 0,
                      "refused_signature": 0}
        """``refused_signature``: packets the shell refused, with ``--signing-key``, for a missing or
        wrong MAVLink 2 signature (they never reach :meth:`handle`)."""
        self.unix_start_s = time.time()

    # -------------------------------------------------------------- clocks
    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

    @property
    def time_boot_ms(self) -> int:
        return (self.time_us // 1000) & 0xFFFFFFFF

    @property
    def speedup(self) -> float:
        return self.params["SIM_SPEEDUP"]

    @property
    def gcs_sysid(self) -> int:
        return int(self.params["MAV_GCS_SYSID"])

    # -------------------------------------------------------------- links and streams
    def link(self, link: int) -> LinkState:
        if link not in self.links:
            st = LinkState()
            rate = self.config.stream_rate_hz
            interval = int(round(1000.0 / rate)) if rate > 0 else 0
            for names in STREAMS.values():
                for name in names:
                    st.intervals_ms[name] = interval
            st.intervals_ms["HEARTBEAT"] = 1000
            self.links[link] = st
        return self.links[link]

    def _set_interval(self, link: int, name: str, interval_ms: int) -> None:
        st = self.link(link)
        st.intervals_ms[name] = max(0, int(interval_ms))
        st.next_due_us[name] = self.time_us  # start now on the new schedule

    def _default_interval_ms(self, name: str) -> int:
        if name == "HEARTBEAT":
            return 1000
        if any(name in names for names in STREAMS.values()):
            rate = self.config.stream_rate_hz
            return int(round(1000.0 / rate)) if rate > 0 else 0
        return 0

    def _due_streams(self) -> list[Out]:
        out: list[Out] = []
        cache: dict[str, Any] = {}
        for link_id, st in self.links.items():
            for name, interval_ms in st.intervals_ms.items():
                if interval_ms <= 0:
                    continue
                due = st.next_due_us.get(name, 0)
                if self.time_us < due:
                    continue
                interval_us = interval_ms * 1000
                due += interval_us
                st.next_due_us[name] = due if due > self.time_us else self.time_us + interval_us
                if name not in cache:
                    cache[name] = self.message(name)
                if cache[name] is not None:
                    out.append((link_id, cache[name]))
        return out

    # -------------------------------------------------------------- RC and servos
    def _override_active(self, i: int) -> bool:
        if self.rc_override[i] == 0:
            return False
        timeout_s = self.params["RC_OVERRIDE_TIME"]
        if timeout_s < 0:
            return True       # negative: overrides never time out
        if timeout_s == 0:
            return False      # zero: overrides disabled
        return self.time_us - self.rc_override_time_us[i] < timeout_s * 1e6

    def rc_channel(self, ch: int) -> int:
        """Effective input of RC channel ``ch`` (1-based): the override while active, else the receiver."""
        i = ch - 1
        return self.rc_override[i] if self._override_active(i) else self.rc_input[i]

    def _channel(self, prefix: str, ch: int) -> dict:
        p = self.params
        if prefix == "RC":
            return dict(rc_min_us=p[f"RC{ch}_MIN"], rc_trim_us=p[f"RC{ch}_TRIM"], rc_max_us=p[f"RC{ch}_MAX"],
                        dead_zone_us=p[f"RC{ch}_DZ"])
        return dict(servo_min_us=p[f"SERVO{ch}_MIN"], servo_trim_us=p[f"SERVO{ch}_TRIM"],
                    servo_max_us=p[f"SERVO{ch}_MAX"])

    def _update_outputs(self, dt_s: float) -> None:
        # mode update (Rover/mode_manual.cpp, mode_hold.cpp): desired steering and throttle
        if self.mode == MANUAL:
            steering = float(H.rc_to_control_in(self.rc_channel(1), H.STEERING_HIGH, **self._channel("RC", 1)))
            throttle = float(H.rc_to_control_in(self.rc_channel(3), H.THROTTLE_HIGH, **self._channel("RC", 3)))
        else:
            steering, throttle = 0.0, 0.0
        # AP_MotorsUGV: throttle only while armed, limited to MOT_THR_MAX, slew-limited
        thr_max = self.params["MOT_THR_MAX"]
        target = min(max(throttle, -thr_max), thr_max) if self.armed else 0.0
        slew = self.params["MOT_SLEWRATE"]
        if slew > 0:
            step = slew * dt_s
            target = min(max(target, self.throttle - step), self.throttle + step)
        self.throttle = target
        self.steering = steering
        self.servo[0] = int(H.control_to_servo(steering, H.STEERING_HIGH, **self._channel("SERVO", 1)))
        if self.armed:
            self.servo[2] = int(H.control_to_servo(self.throttle, H.THROTTLE_HIGH, **self._channel("SERVO", 3)))
        else:
            self.servo[2] = int(self.params["SERVO3_TRIM"])   # MOT_SAFE_DISARM 0: trim while disarmed

    # -------------------------------------------------------------- readiness and arming
    def prearm_failure(self) -> str | None:
        """Why arming would be refused now (None: it would be accepted)."""
        if self.mode == INITIALISING:
            return "Mode not armable"
        if not self.ready:
            return PREARM_NOT_READY
        return None

    def _arm(self, force: bool) -> tuple[int, list[Out]]:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED, []
        if not force and int(self.params["ARMING_CHECK"]) != 0:
            reason = self.prearm_failure()
            if reason is not None:
                return M.MAV_RESULT_FAILED, [self.statustext(SEV_CRITICAL, "Arm: " + reason)]
        self.armed = True
        return M.MAV_RESULT_ACCEPTED, [self.statustext(SEV_INFO, "Throttle armed")]

    def _disarm(self) -> tuple[int, list[Out]]:
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED, []
        self.armed = False
        return M.MAV_RESULT_ACCEPTED, [self.statustext(SEV_INFO, "Throttle disarmed")]

    def set_mode(self, number: int) -> tuple[bool, list[Out]]:
        """Rover::set_mode: unknown → "No such mode", INITIALISING / needs-position-while-armed → failed."""
        number = int(number)
        if number not in MODES:
            return False, [self.statustext(SEV_WARNING, f"No such mode {number & 0xFF}")]
        if number == self.mode:
            return True, []
        if number == INITIALISING or (self.armed and MODES[number].needs_position and not self.ready):
            return False, [self.statustext(SEV_WARNING, "Flight mode change failed")]
        self.mode = number
        return True, [(None, self.message("HEARTBEAT"))]

    # -------------------------------------------------------------- failsafe
    def _gcs_failsafe(self) -> list[Out]:
        """Rover::gcs_failsafe_check + failsafe_trigger (FS_GCS_ENABLE, FS_GCS_TIMEOUT, FS_TIMEOUT, FS_ACTION)."""
        p = self.params
        if int(p["FS_GCS_ENABLE"]) == 0 or self.gcs_last_seen_us is None:
            return []
        out: list[Out] = []
        on = self.time_us - self.gcs_last_seen_us >= p["FS_GCS_TIMEOUT"] * 1e6
        if on and not self.failsafe_on:
            self.failsafe_start_us = self.time_us
        if not on and self.failsafe_triggered:
            out.append(self.statustext(SEV_INFO, "GCS Failsafe Cleared"))
            self.failsafe_triggered = False
        self.failsafe_on = on
        hold_ok = self.mode != HOLD or (int(p["FS_OPTIONS"]) & 1)
        if (on and not self.failsafe_triggered and self.time_us - self.failsafe_start_us > p["FS_TIMEOUT"] * 1e6
                and self.mode != RTL and hold_ok):
            self.failsafe_triggered = True
            out.append(self.statustext(SEV_WARNING, "GCS Failsafe"))
            self.rc_override = [0] * 18
            action = int(p["FS_ACTION"])
            if action == 2 and int(p["FS_GCS_ENABLE"]) == 2 and self.mode == AUTO:
                out.append(self.statustext(SEV_WARNING, "Failsafe - Continuing Auto Mode"))
            elif action == 5:
                out += self._disarm()[1]
            elif action != 0:
                chain = {1: (RTL, HOLD), 2: (HOLD,), 3: (SMART_RTL, RTL, HOLD), 4: (SMART_RTL, HOLD),
                         6: (LOITER, HOLD)}.get(action, (HOLD,))
                for mode in chain:
                    ok, msgs = self.set_mode(mode)
                    if ok:
                        out += msgs
                        break
        return out

    # -------------------------------------------------------------- simulation step
    def step(self, dt_s: float) -> list[Out]:
        """Advance the simulation clock by ``dt_s`` (sim s): boot, readiness, failsafe, outputs, hull, streams."""
        out: list[Out] = []
        if not self._boot_texts_sent:
            self._boot_texts_sent = True
            out.append(self.statustext(SEV_INFO, FIRMWARE_TEXT))
            out.append((None, self.message("HEARTBEAT")))
        self.time_us += int(round(dt_s * 1e6))
        t = self.time_s
        if self.mode == INITIALISING and t >= self.config.init_time_s:
            initial = int(self.params["INITIAL_MODE"])
            if initial in MODES and initial != INITIALISING:
                self.mode = initial
                out.append((None, self.message("HEARTBEAT")))
        if not self.ready and t >= self.ready_after_s:
            self.ready = True
            lat, lon = enu_to_geodetic(float(self.state[0, X]), float(self.state[0, Y]),
                                       self.config.home_lat_deg, self.config.home_lon_deg)
            self.home = (float(lat), float(lon), self.config.home_alt_m)
            out.append(self.statustext(SEV_INFO, "EKF3 IMU0 is using GPS"))
            out.append((None, self.message("HOME_POSITION")))
        if not self.armed and self.mode != INITIALISING:
            reason = self.prearm_failure()
            last = self._last_prearm_report_us
            if reason and (last is None or self.time_us - last >= PREARM_DISPLAY_PERIOD_S * 1e6):
                self._last_prearm_report_us = self.time_us
                out.append(self.statustext(SEV_CRITICAL, "PreArm: " + reason))
        out += self._gcs_failsafe()
        self._update_outputs(dt_s)
        self.state = self.hull.step(self.state, self.servo[0], self.servo[2], dt_s)
        out += self._due_streams()
        return out

    # -------------------------------------------------------------- incoming messages
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def handle(self, msg, link: int = 0, src_system: int | None = None, src_component: int | None = None) -> list[Out]:
        """One decoded message from ``link`` → the replies. Never raises on bad input."""
        self.link(link)
        self.stats["received"] += 1
        try:
            mtype = msg.get_type()
        except Exception:
            self.stats["bad_data"] += 1
            return []
        if mtype == "BAD_DATA":
            self.stats["bad_data"] += 1
            return []
        if src_system is None:
            src_system = msg.get_srcSystem()
        if src_component is None:
            src_component = msg.get_srcComponent()
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is None:
            self.stats["unhandled"] += 1
            return []
        try:
            return handler(msg, link, src_system, src_component)
        except Exception:  # malformed field values: never fatal
            self.stats["bad_data"] += 1
            return []

    def _on_heartbeat(self, msg, link, src, comp):
        if src == self.gcs_sysid:
            self.gcs_last_seen_us = self.time_us
        if self.first_gcs_heartbeat is None and (src == self.gcs_sysid or msg.type == M.MAV_TYPE_GCS):
            self.first_gcs_heartbeat = (src, comp, link)
        return []

    def _ack(self, link, command, result, src, comp) -> Out:
        return (link, M.MAVLink_command_ack_message(command, result, 0, 0, src, comp))

    def _on_command_long(self, msg, link, src, comp):
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        return self._command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                           msg.param6, msg.param7), link, src, comp)

    def _on_command_int(self, msg, link, src, comp):
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        return self._command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z),
                             link, src, comp)

    def _command(self, command, p, link, src, comp) -> list[Out]:
        out: list[Out] = []
        result = M.MAV_RESULT_UNSUPPORTED
        after: list[Out] = []
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                result, out = self._arm(force=p[1] in FORCE_ARM_MAGIC)
            elif p[0] == 0.0:
                result, out = self._disarm()
        elif command == M.MAV_CMD_DO_SET_MODE:
            base = int(p[0])
            if base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ok, out = self.set_mode(int(p[1]))
                result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED
            else:
                result = M.MAV_RESULT_DENIED
        elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, out = self._set_message_interval(link, int(p[0]), p[1], p[2])
        elif command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            result, after = self._get_message_interval(link, int(p[0]))
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0])
            if msg_id == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
                result, after = self._get_message_interval(link, int(p[1]))
            elif msg_id in MESSAGE_NAMES:
                result = M.MAV_RESULT_ACCEPTED
                reply = self.message(MESSAGE_NAMES[msg_id])
                after = [(link, reply)] if reply is not None else []
            else:
                result = M.MAV_RESULT_FAILED
        elif command == M.MAV_CMD_GET_HOME_POSITION:
            if self.home is None:
                result = M.MAV_RESULT_FAILED
            else:
                result, after = M.MAV_RESULT_ACCEPTED, [(link, self.message("HOME_POSITION"))]
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = M.MAV_RESULT_ACCEPTED, [(link, self.message("AUTOPILOT_VERSION"))]
        # ArduPilot answers at once and queues its STATUSTEXTs and requested messages behind the ACK
        return [self._ack(link, command, result, src, comp)] + out + after

    def _set_message_interval(self, link, msg_id, interval_us, p3) -> tuple[int, list[Out]]:
        """GCS_MAVLINK::set_message_interval: 0 = default rate, −1 = stop, other negatives denied."""
        if p3 != 0:
            return M.MAV_RESULT_DENIED, []
        name = MESSAGE_NAMES.get(msg_id)
        if name is None:
            return M.MAV_RESULT_DENIED, [self.statustext(SEV_INFO, f"No ap_message for mavlink id ({msg_id})", link)]
        interval_us = int(interval_us)
        if interval_us == 0:
            interval_ms = self._default_interval_ms(name)
        elif interval_us == -1:
            interval_ms = 0
        elif interval_us < 0:
            return M.MAV_RESULT_DENIED, []
        else:
            interval_ms = max(1, min(interval_us // 1000, 60000))
        self._set_interval(link, name, interval_ms)
        return M.MAV_RESULT_ACCEPTED, []

    def _get_message_interval(self, link, msg_id) -> tuple[int, list[Out]]:
        name = MESSAGE_NAMES.get(msg_id)
        if name is None:
            return M.MAV_RESULT_FAILED, [(link, M.MAVLink_message_interval_message(msg_id, 0))]
        interval_ms = self.link(link).intervals_ms.get(name, 0)
        return M.MAV_RESULT_ACCEPTED, [(link, M.MAVLink_message_interval_message(
            msg_id, interval_ms * 1000 if interval_ms > 0 else -1))]

    def _on_set_mode(self, msg, link, src, comp):
        if msg.target_system not in (0, self.sysid):
            self.stats["not_for_us"] += 1
            return []
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self.set_mode(msg.custom_mode)[1]   # ArduPilot sends no COMMAND_ACK for SET_MODE
        return []

    def _on_request_data_stream(self, msg, link, src, comp):
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        if msg.start_stop == 0:
            rate = 0
        elif msg.start_stop == 1:
            rate = msg.req_message_rate
        else:
            return []
        interval_ms = int(round(1000.0 / rate)) if rate > 0 else 0
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(STREAMS.values())
        elif msg.req_stream_id in STREAMS:
            groups = [STREAMS[msg.req_stream_id]]
        else:
            return []
        for names in groups:
            for name in names:
                self._set_interval(link, name, interval_ms)
        return []

    def _on_rc_channels_override(self, msg, link, src, comp):
        if src != self.gcs_sysid:
            self.stats["rejected_override"] += 1
            return []    # GCS_MAVLINK::handle_rc_channels_override: only from our GCS
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        values = [getattr(msg, f"chan{i}_raw", 0) for i in range(1, 19)]
        for i, v in enumerate(values):
            if i < 8:
                if v != 65535:                       # UINT16_MAX: leave alone; 0: release
                    self.rc_override[i] = int(v)
                    self.rc_override_time_us[i] = self.time_us
            elif v not in (0, 65535):               # ch9-18: 0 and UINT16_MAX ignore, UINT16_MAX-1 releases
                self.rc_override[i] = 0 if v == 65534 else int(v)
                self.rc_override_time_us[i] = self.time_us
        self.gcs_last_seen_us = self.time_us
        return []

    def _on_param_request_list(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, self.params.value_message(name)) for name in self.params.names]

    def _on_param_request_read(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        name = _field_str(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                return []
            name = self.params.names[msg.param_index]
        if name not in self.params.names:
            return []
        return [(link, self.params.value_message(name))]

    def _on_param_set(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        name = _field_str(msg.param_id)
        if name not in self.params.names:
            return []
        self.params.set(name, msg.param_value)
        return [(None, self.params.value_message(name))]   # ArduPilot announces the new value on every link

    def _on_mission_request_list(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, M.MAVLink_mission_count_message(src, comp, 0, getattr(msg, "mission_type", 0)))]

    def _on_mission_clear_all(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, M.MAVLink_mission_ack_message(src, comp, M.MAV_MISSION_ACCEPTED,
                                                     getattr(msg, "mission_type", 0)))]

    def _on_mission_count(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_NO_SPACE
        return [(link, M.MAVLink_mission_ack_message(src, comp, result, getattr(msg, "mission_type", 0)))]

    def _on_mission_request_int(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, M.MAVLink_mission_ack_message(src, comp, M.MAV_MISSION_INVALID_SEQUENCE,
                                                     getattr(msg, "mission_type", 0)))]

    _on_mission_request = _on_mission_request_int

    def _on_timesync(self, msg, link, src, comp):
        if msg.tc1 != 0:
            return []
        return [(link, M.MAVLink_timesync_message(self.time_us * 1000, msg.ts1))]

    # -------------------------------------------------------------- outgoing messages
    def statustext(self, severity: int, text: str, link: int | None = None) -> Out:
        return (link, M.MAVLink_statustext_message(severity, _text(text)))

    def _kinematics(self):
        s = self.state[0]
        vx, vy = self.hull.world_velocity(self.state)
        vx, vy = float(np.asarray(vx).ravel()[0]), float(np.asarray(vy).ravel()[0])
        vn, ve, vd = velocity_enu_to_ned(vx, vy, 0.0)
        yaw = float(heading_enu_to_ned(s[PSI]))
        yaw_rate = float(yaw_rate_enu_to_ned(s[R]))
        return float(s[X]), float(s[Y]), vn, ve, vd, yaw, yaw_rate

    def _latlon_e7(self, x, y):
        if not self.ready and not self.config.position_before_ready:
            return 0, 0
        lat, lon = enu_to_geodetic(x, y, self.config.home_lat_deg, self.config.home_lon_deg)
        return int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))

    def base_mode(self) -> int:
        info = MODES[self.mode]
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if info.manual_input:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if info.autopilot:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed and self.mode != INITIALISING:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def system_status(self) -> int:
        if self.failsafe_triggered:
            return M.MAV_STATE_CRITICAL
        if self.mode == INITIALISING:
            return M.MAV_STATE_CALIBRATING
        if self.mode == HOLD:
            return M.MAV_STATE_STANDBY
        return M.MAV_STATE_ACTIVE

    def message(self, name: str):
        """Build telemetry message ``name`` from the current state (None when there is nothing to send)."""
        boot_ms, boot_us = self.time_boot_ms, self.time_us
        if name == "HEARTBEAT":
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                               self.base_mode(), self.mode, self.system_status(), 3)
        x, y, vn, ve, vd, yaw, yaw_rate = self._kinematics()
        ground_speed = math.hypot(vn, ve)
        yaw_deg = math.degrees(yaw) % 360.0
        if name == "GLOBAL_POSITION_INT":
            lat, lon = self._latlon_e7(x, y)
            return M.MAVLink_global_position_int_message(
                boot_ms, lat, lon, int(round(self.config.home_alt_m * 1000)), 0,
                int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), int(round(yaw_deg * 100)) % 36000)
        if name == "LOCAL_POSITION_NED":
            north, east, _ = velocity_enu_to_ned(x, y, 0.0)   # the same axis swap for positions
            return M.MAVLink_local_position_ned_message(boot_ms, north, east, 0.0, vn, ve, vd)
        if name == "ATTITUDE":
            return M.MAVLink_attitude_message(boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, yaw_rate)
        if name == "VFR_HUD":
            return M.MAVLink_vfr_hud_message(ground_speed, ground_speed, int(yaw_deg) % 360, int(round(self.throttle)),
                                             self.config.home_alt_m, 0.0)
        if name == "SERVO_OUTPUT_RAW":
            return M.MAVLink_servo_output_raw_message(boot_us & 0xFFFFFFFF, 0, *self.servo)
        if name == "RC_CHANNELS":
            chans = [self.rc_channel(ch) for ch in range(1, 17)] + [65535, 65535]
            return M.MAVLink_rc_channels_message(boot_ms, 16, *chans, 255)
        if name == "SYS_STATUS":
            base = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_SENSOR_BATTERY)
            present = base | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK
            health = base
            if self.ready:
                health |= M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS
            if self.prearm_failure() is None:
                health |= M.MAV_SYS_STATUS_PREARM_CHECK
            return M.MAVLink_sys_status_message(present, present, health, 0, 12600, 0, 100, 0, 0, 0, 0, 0, 0)
        if name == "GPS_RAW_INT":
            lat, lon = self._latlon_e7(x, y)
            fix = M.GPS_FIX_TYPE_3D_FIX if self.ready else M.GPS_FIX_TYPE_NO_FIX
            cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000 if ground_speed > 0.05 else 0
            return M.MAVLink_gps_raw_int_message(
                boot_us, fix, lat, lon, int(round(self.config.home_alt_m * 1000)), 121 if self.ready else 65535,
                200 if self.ready else 65535, min(int(round(ground_speed * 100)), 65534), cog,
                10 if self.ready else 0)
        if name == "SYSTEM_TIME":
            return M.MAVLink_system_time_message(int((self.unix_start_s + self.time_s) * 1e6), boot_ms)
        if name == "EKF_STATUS_REPORT":
            if self.ready:
                flags = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL
                         | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_REL
                         | M.EKF_PRED_POS_HORIZ_ABS)
            else:
                flags = M.EKF_ATTITUDE | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS | M.EKF_CONST_POS_MODE
            return M.MAVLink_ekf_status_report_message(flags, 0.01, 0.01, 0.01, 0.01, 0.0, 0.0)
        if name == "HOME_POSITION":
            if self.home is None:
                return None
            lat, lon, alt = self.home
            hx, hy = geodetic_to_enu(lat, lon, self.config.home_lat_deg, self.config.home_lon_deg)
            hn, he, _ = velocity_enu_to_ned(float(hx), float(hy), 0.0)
            return M.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000)), hn, he, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                   0.0, 0.0, 0.0, boot_us)
        if name == "AUTOPILOT_VERSION":
            caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
            return M.MAVLink_autopilot_version_message(caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                       0, 0, 0)
        raise KeyError(name)


# ====================================================================== the shell
_PREFIXES = ("udp:", "udpin:", "udpout:", "udpbcast:", "tcp:", "tcpin:", "serial:", "/", "com", "COM")


def normalise_endpoint(conn: str, listen: bool) -> str:
    """``host:port`` without a scheme: ``udpout:`` for ``--out``, ``udpin:`` for ``--listen``.

    A bare port is 127.0.0.1 for ``--out`` and all interfaces for ``--listen``.
    """
    conn = conn.strip()
    if conn.startswith(_PREFIXES):
        return conn
    if conn.isdigit():
        conn = f"0.0.0.0:{conn}" if listen else f"127.0.0.1:{conn}"
    return ("udpin:" if listen else "udpout:") + conn


class MockAutopilot:
    """The imperative shell: pymavlink endpoints, pacing, the physics loop, logging."""

    def __init__(self, vehicle: Vehicle, endpoints: list[str], physics_hz: float = 50.0,
                 duration_s: float | None = None, log_path: str | None = None, out=print,
                 max_lag_s: float = 0.25, signing_key: bytes | None = None):
        if not endpoints:
            raise ValueError("at least one endpoint (--out or --listen) is needed")
        self.vehicle = vehicle
        self.endpoint_names = list(endpoints)
        self.dt_s = 1.0 / physics_hz
        self.duration_s = duration_s
        self.log_path = log_path
        self.out = out
        self.max_lag_s = max_lag_s
        self.conns: list[Any] = []
        self.stop_requested = False
        self.lag_dropped_s = 0.0
        self._log = None
        self._announced_gcs = False
        self._last_tcp_check = 0.0
        self.signing_key = signing_key
        """MAVLink 2 signing key: sign everything, refuse what is not signed with it (runtime/signing.py)."""
        self._announced_refused = False

    # -------------------------------------------------------------- connections
    def open(self) -> None:
        os.environ.setdefault("MAVLINK20", "1")   # MAVLink 2 framing from pymavlink.mavutil
        from pymavlink import mavutil
        self._mavutil = mavutil
        for name in self.endpoint_names:
            conn = mavutil.mavlink_connection(name, source_system=self.vehicle.sysid,
                                              source_component=self.vehicle.compid, dialect="ardupilotmega",
                                              autoreconnect=True)
            conn.mav.robust_parsing = True
            if self.signing_key is not None:   # as ArduPilot once a key is set: RADIO_STATUS/RADIO pass unsigned
                enable_signing(conn, self.signing_key)
            self.conns.append(conn)
            self.vehicle.link(len(self.conns) - 1)   # stream to every endpoint from the start
        if self.log_path:
            self._log = open(self.log_path, "ab")

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.close()
            except Exception:
                pass
        self.conns = []
        if self._log:
            self._log.close()
            self._log = None

    def _log_buf(self, buf: bytes) -> None:
        if self._log and buf:
            self._log.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def send(self, outs: list[Out]) -> None:
        for link, msg in outs:
            targets = range(len(self.conns)) if link is None else [link]
            logged = False
            for i in targets:
                conn = self.conns[i]
                try:
                    conn.mav.send(msg)
                except Exception:
                    continue
                if not logged:
                    logged = True
                    self._log_buf(msg.get_msgbuf())

    def _check_tcp_clients(self) -> None:
        """pymavlink's tcpin never notices a client that hung up: reset it so the next one can connect."""
        mavtcpin = getattr(self._mavutil, "mavtcpin", None)
        for conn in self.conns:
            if mavtcpin is None or not isinstance(conn, mavtcpin) or conn.port is None:
                continue
            try:
                data = conn.port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if data == b"":
                try:
                    conn.port.close()
                except OSError:
                    pass
                conn.port = None
                conn.fd = conn.listen.fileno()

    def receive(self) -> int:
        n = 0
        for link, conn in enumerate(self.conns):
            for _ in range(200):
                try:
                    msg = conn.recv_msg()
                except Exception:
                    self.vehicle.stats["bad_data"] += 1
                    break
                if msg is None:
                    break
                n += 1
                if msg.get_type() == "BAD_DATA" and getattr(msg, "reason", None) == SIGNATURE_INVALID:
                    self.vehicle.stats["refused_signature"] += 1   # unsigned, wrongly signed or replayed
                    if not self._announced_refused:
                        self._announced_refused = True
                        self.out(f"usv-mock-autopilot: refused a packet without a valid signature on "
                                 f"{self.endpoint_names[link]} (signing is on; counted, not announced again)")
                    continue
                if msg.get_type() != "BAD_DATA":
                    self._log_buf(msg.get_msgbuf())
                self.send(self.vehicle.handle(msg, link))
                if not self._announced_gcs and self.vehicle.first_gcs_heartbeat is not None:
                    self._announced_gcs = True
                    sysid, compid, lk = self.vehicle.first_gcs_heartbeat
                    self.out(f"usv-mock-autopilot: GCS heartbeat from system {sysid} component {compid} "
                             f"on {self.endpoint_names[lk]}")
        return n

    def _fds(self) -> list[int]:
        fds = []
        for conn in self.conns:
            fd = getattr(conn, "fd", None)
            if isinstance(fd, int) and fd >= 0:
                fds.append(fd)
        return fds

    # -------------------------------------------------------------- the loop
    def run(self) -> int:
        v = self.vehicle
        last = time.monotonic()
        budget = 0.0
        while not self.stop_requested:
            now = time.monotonic()
            budget += (now - last) * v.speedup
            last = now
            self.receive()
            if now - self._last_tcp_check > 0.5:
                self._last_tcp_check = now
                self._check_tcp_clients()
            max_budget = max(self.max_lag_s * v.speedup, 4 * self.dt_s)
            if budget > max_budget:          # fell behind: run slower than asked instead of jumping
                self.lag_dropped_s += budget - max_budget
                budget = max_budget
            while budget >= self.dt_s and not self.stop_requested:
                self.send(v.step(self.dt_s))
                budget -= self.dt_s
                if self.duration_s is not None and v.time_s >= self.duration_s:
                    self.stop_requested = True
            wait = max(0.0, (self.dt_s - budget) / max(v.speedup, 1e-6))
            fds = self._fds()
            try:
                if fds:
                    select.select(fds, [], [], min(wait, 0.05))
                else:
                    time.sleep(min(wait, 0.05))
            except (OSError, ValueError):
                time.sleep(min(wait, 0.01))
        return 0


# ====================================================================== CLI
def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        a, b = (float(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be two numbers separated by a comma, got {text!r}")
    return a, b


def _mode(text: str) -> int:
    t = text.strip().upper()
    if t in MODE_NUMBERS:
        return MODE_NUMBERS[t]
    if t.isdigit() and int(t) in MODES:
        return int(t)
    raise argparse.ArgumentTypeError(f"unknown mode {text!r}; one of {', '.join(MODE_NUMBERS)}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="usv-mock-autopilot",
        description="A MAVLink vehicle that answers like an ArduRover boat, for the runtime and ground stations.")
    ap.add_argument("--out", action="append", default=[], metavar="CONN",
                    help="endpoint to send to, e.g. udpout:127.0.0.1:14550 (replies are read on the same socket); "
                         "repeatable")
    ap.add_argument("--listen", action="append", default=[], metavar="CONN",
                    help="endpoint to listen on: udpin:0.0.0.0:14550, udp:..., tcpin:127.0.0.1:5760; repeatable")
    ap.add_argument("--hull", choices=H.HULLS, default="ours", help="hull preset (default %(default)s)")
    ap.add_argument("--speedup", type=float, default=1.0, help="simulation clock / wall clock (default 1)")
    ap.add_argument("--home", type=lambda s: _pair(s, "--home"), default=(22.25, 113.53), metavar="LAT,LON",
                    help="start position and ENU origin (default 22.25,113.53)")
    ap.add_argument("--heading", type=float, default=0.0, metavar="DEG",
                    help="initial heading, degrees clockwise from north (default 0)")
    ap.add_argument("--wind", type=lambda s: _pair(s, "--wind"), default=(0.0, 0.0), metavar="SPEED,DIR_DEG",
                    help="wind m/s and the compass direction it comes from (ours hull only)")
    ap.add_argument("--ready-after", type=float, default=None, metavar="S",
                    help="sim seconds of simulated GPS/EKF settling before arming is accepted "
                         f"(default {READY_AFTER_DEFAULT_S['ours']:g} for ours, "
                         f"{READY_AFTER_DEFAULT_S['ardurover']:g} for ardurover)")
    ap.add_argument("--init-time", type=float, default=1.0, metavar="S",
                    help="sim seconds in INITIALISING after boot (default 1)")
    ap.add_argument("--initial-mode", type=_mode, default=MANUAL, metavar="NAME",
                    help="mode after INITIALISING (INITIAL_MODE; default MANUAL as in ArduRover)")
    ap.add_argument("--position-before-ready", action="store_true",
                    help="report lat/lon before readiness (ArduPilot reports 0,0 until it has a fix)")
    ap.add_argument("--stream-rate", type=float, default=2.0, metavar="HZ",
                    help="default rate of every telemetry stream group (default 2; ArduRover's is 1)")
    ap.add_argument("--physics-hz", type=float, default=50.0, help="physics rate in sim time (default 50)")
    ap.add_argument("--sysid", type=int, default=1, help="vehicle system id (default 1)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="stop after this many seconds of simulation time")
    ap.add_argument("--log", default=None, metavar="FILE", help="append every message sent and received as a .tlog")
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="MAVLink 2 signing: sign everything sent and refuse incoming packets not signed with this key "
                         "(RADIO_STATUS/RADIO excepted, as ArduPilot). FILE holds 64 hex digits or a passphrase "
                         "(key = SHA-256 of it, as MAVProxy's 'signing setup'); see docs/security.md")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    endpoints = [normalise_endpoint(c, listen=False) for c in args.out] + \
                [normalise_endpoint(c, listen=True) for c in args.listen]
    if not endpoints:
        endpoints = ["udpout:127.0.0.1:14550"]
    if args.speedup <= 0 or args.physics_hz <= 0:
        print("usv-mock-autopilot: --speedup and --physics-hz must be positive", file=sys.stderr)
        return 2
    signing_key = None
    if args.signing_key is not None:
        try:
            signing_key = load_signing_key(args.signing_key,
                                           warn=lambda w: print(f"usv-mock-autopilot: warning: {w}", file=sys.stderr))
        except SigningKeyError as e:
            print(f"usv-mock-autopilot: --signing-key: {e}", file=sys.stderr)
            return 2
    cfg = VehicleConfig(hull=args.hull, home_lat_deg=args.home[0], home_lon_deg=args.home[1],
                        heading_deg=args.heading, wind_speed_mps=args.wind[0], wind_from_deg=args.wind[1],
                        ready_after_s=args.ready_after, init_time_s=args.init_time, initial_mode=args.initial_mode,
                        position_before_ready=args.position_before_ready, stream_rate_hz=args.stream_rate,
                        speedup=args.speedup, sysid=args.sysid)
    vehicle = Vehicle(cfg)
    shell = MockAutopilot(vehicle, endpoints, physics_hz=args.physics_hz, duration_s=args.duration,
                          log_path=args.log, out=lambda s: print(s, flush=True), signing_key=signing_key)
    try:
        shell.open()
    except Exception as e:   # a port in use, an unreachable host
        print(f"usv-mock-autopilot: cannot open endpoint: {e}", file=sys.stderr)
        shell.close()
        return 2

    def _stop(signum, frame):
        shell.stop_requested = True

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"usv-mock-autopilot: {vehicle.hull.describe()}, system {vehicle.sysid}, speedup {args.speedup:g}, "
          f"ready after {vehicle.ready_after_s:g} s, on {', '.join(endpoints)}"
          f"{', MAVLink 2 signing on' if signing_key is not None else ''}", flush=True)
    try:
        rc = shell.run()
    finally:
        shell.close()
        for s, h in previous.items():
            signal.signal(s, h)
    st = vehicle.stats
    refused = f", {st['refused_signature']} refused for their signature" if signing_key is not None else ""
    print(f"usv-mock-autopilot: stopped at sim {vehicle.time_s:.1f} s; received {st['received']} "
          f"({st['bad_data']} bad, {st['unhandled']} unhandled, {st['rejected_override']} overrides from "
          f"other systems{refused})", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
