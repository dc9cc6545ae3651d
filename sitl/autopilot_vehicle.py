"""The mock autopilot's functional core: an ArduRover boat as pure state on a simulation clock.

:class:`Vehicle` holds the mode, armed flag, parameters, RC overrides with their times, servo
outputs, hull state, simulation clock, home and per-link stream intervals.
:meth:`Vehicle.step` advances the simulation (boot, GPS/EKF readiness, GCS failsafe, the
MANUAL/HOLD outputs through ArduRover's RC → servo arithmetic, the hull of :mod:`sitl.hulls`,
the due telemetry); :meth:`~sitl.autopilot_handlers.MessageHandlers.handle` takes one decoded
MAVLink message. Both return the messages to send as ``(link, message)`` pairs (``link`` None =
every link). No sockets and no wall clock, so the logic is tested without the network.

The MAVLink sides are mixins: :class:`~sitl.autopilot_handlers.MessageHandlers` (incoming)
and :class:`~sitl.autopilot_telemetry.TelemetryStreams` (outgoing).
"""

from __future__ import annotations

import math
import time

from runtime.conventions import enu_to_geodetic, heading_ned_to_enu
from sitl import hulls as H
from sitl.autopilot_handlers import MessageHandlers
from sitl.autopilot_modes import AUTO, HOLD, INITIALISING, LOITER, MANUAL, MODES, RTL, SMART_RTL
from sitl.autopilot_params import M, Params
from sitl.autopilot_presets import VehicleConfig, param_specs
from sitl.autopilot_telemetry import SEV_CRITICAL, SEV_INFO, SEV_WARNING, LinkState, Out, TelemetryStreams
from sitl.vessel import X, Y

PREARM_DISPLAY_PERIOD_S = 30.0
FIRMWARE_TEXT = "ArduRover V4.7.0-dev (usv-mock-autopilot)"
"""The boot text of the default firmware version (:func:`firmware_text`)."""


def firmware_text(version: tuple[int, int, int]) -> str:
    return "ArduRover V{}.{}.{}-dev (usv-mock-autopilot)".format(*version)
PREARM_NOT_READY = "AHRS: not using configured AHRS type"
"""What ArduPilot's SITL reports while its EKF is still starting."""


class Vehicle(MessageHandlers, TelemetryStreams):
    """The mock autopilot's functional core (module docstring); MAVLink in and out are its mixins."""

    def __init__(self, config: VehicleConfig | None = None, hull: H.Hull | None = None):
        self.config = config or VehicleConfig()
        cfg = self.config
        if hull is None:
            wind_to_enu = heading_ned_to_enu(math.radians(cfg.wind_from_deg + 180.0))
            hull = H.make_hull(cfg.hull, wind_speed_mps=cfg.wind_speed_mps, wind_direction_rad=float(wind_to_enu),
                               **({"params": cfg.vessel_params, "throttle_map": cfg.throttle_map}
                                  if cfg.hull == "ours" else {}))
        self.hull = hull
        self.params = Params(param_specs(cfg.hull))
        self.params.set("INITIAL_MODE", cfg.initial_mode)
        self.params.set("SIM_SPEEDUP", cfg.speedup)
        self.sysid, self.compid = cfg.sysid, cfg.compid
        self.params.set("MAV_SYSID", cfg.sysid)
        for name, value in cfg.param_values:
            if not self.params.set(name, value, force=True):
                raise ValueError(f"parameter {name} = {value:g}: unknown or out of range")
        self.refused_params = {self.params.canonical(n) or n for n in cfg.refused_params}
        self.modes = {n: info for n, info in MODES.items() if n not in cfg.without_modes}
        """The modes this firmware has (``--without-mode`` removes some)."""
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
        if number not in self.modes:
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
            out.append(self.statustext(SEV_INFO, firmware_text(self.config.firmware_version)))
            out.append((None, self.message("HEARTBEAT")))
        self.time_us += int(round(dt_s * 1e6))
        t = self.time_s
        if self.mode == INITIALISING and t >= self.config.init_time_s:
            initial = int(self.params["INITIAL_MODE"])
            if initial in self.modes and initial != INITIALISING:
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
