"""Outgoing side of the mock autopilot's MAVLink: telemetry messages and per-link stream schedules.

:class:`TelemetryStreams` is a mixin of :class:`sitl.autopilot_vehicle.Vehicle`: it builds each
telemetry message from the vehicle's state (:meth:`~TelemetryStreams.message`) and sends the
stream groups each link asked for (``REQUEST_DATA_STREAM``, ``SET_MESSAGE_INTERVAL``) when they
are due on the simulation clock. Every MAVLink field is NED, converted from the world-ENU
hull state through :mod:`runtime.conventions` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import development as D

from runtime.conventions import (enu_to_geodetic, geodetic_to_enu, heading_enu_to_ned, velocity_enu_to_ned,
                                 yaw_rate_enu_to_ned)
from sitl.autopilot_modes import HOLD, INITIALISING, MODES
from sitl.autopilot_params import M
from sitl.vessel import PSI, R, X, Y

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
FLIGHT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV
"""AUTOPILOT_VERSION ``flight_sw_version`` of the default firmware (4.7.0-dev)."""
AVAILABLE_MODES_ID = 435
"""AVAILABLE_MODES: MAVLink's development dialect, which pymavlink's ardupilotmega does not include."""


def flight_sw_version(version: tuple[int, int, int]) -> int:
    major, minor, patch = version
    return (major << 24) | (minor << 16) | (patch << 8) | M.FIRMWARE_VERSION_TYPE_DEV

Out = tuple  # (link id or None for every link, pymavlink message)


@dataclass
class LinkState:
    intervals_ms: dict[str, int] = field(default_factory=dict)
    next_due_us: dict[str, int] = field(default_factory=dict)


def _text(s: str) -> bytes:
    return s.encode("ascii", errors="replace")[:50]


class TelemetryStreams:
    """Telemetry of :class:`~sitl.autopilot_vehicle.Vehicle` (a mixin: it reads the vehicle's state)."""

    # -------------------------------------------------------------- links and stream schedules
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

    def available_modes(self, index: int) -> list:
        """AVAILABLE_MODES for mode ``index`` (1-based), or every mode for 0, in mode-number order
        (``GCS_MAVLINK::send_available_modes``; ArduRover lists DOCK last)."""
        modes = sorted(self.modes.items())
        picked = list(enumerate(modes, 1)) if index == 0 else (
            [(index, modes[index - 1])] if 0 < index <= len(modes) else [])
        return [D.MAVLink_available_modes_message(len(modes), i, 0, number, 0, info.short_name.encode())
                for i, (number, info) in picked]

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
            # Rover::is_boat(): FRAME_CLASS 2 reports a surface boat, any other frame a ground rover
            kind = M.MAV_TYPE_SURFACE_BOAT if int(self.params["FRAME_CLASS"]) == 2 else M.MAV_TYPE_GROUND_ROVER
            return M.MAVLink_heartbeat_message(kind, self.config.autopilot_type,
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
            return M.MAVLink_autopilot_version_message(caps, flight_sw_version(self.config.firmware_version), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                       0, 0, 0)
        raise KeyError(name)
