"""Per-hull presets of the mock autopilot: its launch configuration and parameter defaults.

:class:`VehicleConfig` is everything :class:`sitl.autopilot_vehicle.Vehicle` is started with
(the command line of ``usv-mock-autopilot`` fills it); :func:`param_specs` is the parameter
table for a hull preset of :mod:`sitl.hulls`, with the defaults that differ per hull
(cruise speed and throttle), and :data:`READY_AFTER_DEFAULT_S` the simulated GPS/EKF
settling time per hull.
"""

from __future__ import annotations

from dataclasses import dataclass

from sitl import hulls as H
from sitl.autopilot_modes import MANUAL
from sitl.autopilot_params import M, ParamSpec
from sitl.vessel import VesselParams


def param_specs(hull: str) -> list[ParamSpec]:
    """The parameters of the mock autopilot for hull preset ``hull``, with their defaults."""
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
        # stored only (no behaviour): ArduRover 4.7 SITL's values with rover.parm + motorboat.parm, which are
        # the firmware's defaults except BATT_MONITOR (rover.parm sets 4; the firmware's default is 0)
        *(ParamSpec(f"RC{ch}_OPTION", 0, M.MAV_PARAM_TYPE_INT16) for ch in range(1, 17)),
        ParamSpec("RC_OPTIONS", 32, M.MAV_PARAM_TYPE_INT32),
        ParamSpec("FENCE_ENABLE", 0, M.MAV_PARAM_TYPE_INT8, minimum=0, maximum=1),
        ParamSpec("FENCE_TYPE", 6, M.MAV_PARAM_TYPE_INT8),
        ParamSpec("FENCE_ACTION", 1, M.MAV_PARAM_TYPE_INT8),
        ParamSpec("FENCE_RADIUS", 300.0),
        ParamSpec("FENCE_MARGIN", 2.0),
        ParamSpec("FS_EKF_ACTION", 1, M.MAV_PARAM_TYPE_INT8),
        ParamSpec("FS_EKF_THRESH", 0.8),
        ParamSpec("BATT_MONITOR", 4, M.MAV_PARAM_TYPE_INT8),
        *(ParamSpec(name, 0.0) for name in ("BATT_LOW_VOLT", "BATT_CRT_VOLT")),
        *(ParamSpec(name, 0, M.MAV_PARAM_TYPE_INT32) for name in ("BATT_LOW_MAH", "BATT_CRT_MAH")),
        ParamSpec("BATT_LOW_TIMER", 10, M.MAV_PARAM_TYPE_INT32),
        *(ParamSpec(name, 0, M.MAV_PARAM_TYPE_INT8) for name in ("BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT")),
    ]


READY_AFTER_DEFAULT_S = {"ours": 0.0, "ardurover": 2.0}
"""Default readiness delay (sim s) per hull; the real SITL arms after ~33 s (docs/interfaces.md)."""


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
    param_values: tuple[tuple[str, float], ...] = ()
    """Parameters set at boot, read-only ones too (``FRAME_CLASS`` 1 makes a ground rover)."""
    refused_params: tuple[str, ...] = ()
    """Parameters whose PARAM_SET is refused, as ArduPilot refuses a read-only one."""
    without_modes: tuple[int, ...] = ()
    """Modes the firmware was built without: not in AVAILABLE_MODES, "No such mode" when asked for."""
    firmware_version: tuple[int, int, int] = (4, 7, 0)
    autopilot_type: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    """HEARTBEAT ``autopilot`` (MAV_AUTOPILOT): 3 ArduPilot; another value plays another firmware."""

    def resolved_ready_after_s(self) -> float:
        if self.ready_after_s is not None:
            return float(self.ready_after_s)
        return READY_AFTER_DEFAULT_S.get(self.hull, 0.0)
