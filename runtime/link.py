"""MAVLink link to an ArduRover boat (pymavlink, ardupilotmega dialect, MAVLink 2).

The imperative shell between the vehicle and the runtime's pure core. It is the only
place that sees NED, geodetic degrees·10⁷, centi-degrees and PWM: everything it hands
inwards is world ENU in SI units (:class:`Telemetry`), converted once through
:mod:`runtime.conventions`.

Behaviour follows ArduRover:

* the runtime is a GCS-class peer (system 255 by default; ArduPilot accepts RC overrides
  only from SYSID_MYGCS) and sends HEARTBEAT at 1 Hz;
* GLOBAL_POSITION_INT and ATTITUDE are requested with MAV_CMD_SET_MESSAGE_INTERVAL
  (REQUEST_DATA_STREAM as a fallback for older firmware);
* every mode change and arming is confirmed from the vehicle's HEARTBEAT, never assumed;
  arming is retried while pre-arm checks fail, quoting the autopilot's STATUSTEXT;
* steering and throttle go out as RC_CHANNELS_OVERRIDE (1500 µs neutral, UINT16_MAX =
  leave the channel alone, 0 = release it), re-sent every control tick, well inside
  RC_OVERRIDE_TIME (3 s).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil

from runtime import conventions as cv
from runtime.signing import enable_signing, note_vehicle_time
from runtime.tlog import TelemetryLog

MAV = mavutil.mavlink
ARDUROVER_MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
                   "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15, "INITIALISING": 16}
MODE_NAMES = {v: k for k, v in ARDUROVER_MODES.items()}
UINT16_IGNORE = 65535


def _superseded(previous_s: float | None, boot_s: float) -> bool:
    """A reading stamped at or before the last one of its kind, by less than a reboot's 1 s."""
    return previous_s is not None and previous_s - 1.0 <= boot_s <= previous_s


def _finite_fields(msg) -> bool:
    """Every numeric field of a message is finite (ATTITUDE carries floats that may be NaN)."""
    return all(math.isfinite(v) for v in msg.to_dict().values() if isinstance(v, float))


class LinkError(RuntimeError):
    """The vehicle did not answer as required (timeout, refused command)."""


@dataclass
class LinkConfig:
    source_system: int = 255
    source_component: int = MAV.MAV_COMP_ID_MISSIONPLANNER
    target_system: int | None = None
    """Accept vehicle messages from this system only; None: the first autopilot heard."""
    steering_channel: int = 1
    throttle_channel: int = 3
    steering_pwm_us: tuple[int, int, int] = (1000, 1500, 2000)
    """(min, trim, max) of the steering RC channel; ArduRover SITL's RC1_MIN/TRIM/MAX. The
    runtime reads the vehicle's own RCn_MIN/TRIM/MAX at start-up (:meth:`VehicleLink.read_rc_ranges`)."""
    throttle_pwm_us: tuple[int, int, int] = (1000, 1500, 2000)
    cruise_throttle: float = 0.1
    """Normalised throttle while the mission runs: 0.1 → 1550 µs on a 1000–2000 channel, 1521 µs
    at the servo after ArduRover's 30 µs dead zone, ≈ 2.06 m/s on ArduPilot's SITL motorboat
    (v = sqrt(0.2·(servo − 1500)))."""
    telemetry_rate_hz: float = 10.0
    rc_channels_rate_hz: float = 5.0
    heartbeat_rate_hz: float = 5.0
    """The vehicle's HEARTBEAT rate asked for (the one message that carries its mode)."""
    heartbeat_period_s: float = 1.0
    signing_key: bytes | None = None
    tlog: Path | None = None
    """Write every packet of this link to a telemetry log (:mod:`runtime.tlog`)."""


@dataclass
class Telemetry:
    """Latest vehicle state, world ENU / SI, with the vehicle clock of each part."""

    heartbeat_wall_s: float = -math.inf
    message_wall_s: float = -math.inf
    """Local monotonic time of the newest message of any kind from the target vehicle."""
    mode: int | None = None
    armed: bool = False
    system_status: int | None = None
    boot_s: float | None = None
    """Vehicle clock (time_boot_ms / 1000) of the newest timed message."""
    boot_wall_s: float = -math.inf
    """Local monotonic time when ``boot_s`` was received."""
    position_boot_s: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    attitude_boot_s: float | None = None
    heading_rad: float | None = None
    yaw_rate_rps: float = 0.0
    home: tuple[float, float] | None = None
    statustext: deque = field(default_factory=lambda: deque(maxlen=20))
    statustext_total: int = 0
    """STATUSTEXTs received so far (the newest ``statustext_total - seen`` of ``statustext`` are new)."""
    rc_channels_pwm: tuple[int, ...] | None = None
    """The vehicle's RC_CHANNELS chan1…chan18_raw (µs; an active GCS override is reported as its value)."""
    rc_channels_wall_s: float = -math.inf
    fence_breaches: int | None = None
    """FENCE_STATUS breach_count (the vehicle sends it while a fence is enabled); None: never reported."""
    fence_breached: bool = False
    params: dict = field(default_factory=dict)
    ignored_foreign: int = 0
    bad_data: int = 0
    out_of_order: int = 0
    """Position/attitude messages older than (or as old as) the last of their kind: ignored."""
    positions: int = 0
    """GLOBAL_POSITION_INT messages taken so far (their rate: is the vehicle sending what was asked?)."""
    reboots: int = 0
    """Autopilot restarts seen: the vehicle clock (time_boot_ms) went back by more than 1 s."""
    time_unix_usec: int = 0
    """SYSTEM_TIME: the vehicle's Unix time (µs; 0 while it has none, e.g. no GPS time yet)…"""
    system_time_boot_ms: int | None = None
    """…and its time_boot_ms at the same instant (runtime/stamps.py relates radar stamps by them)."""

    @property
    def has_fix(self) -> bool:
        # ArduPilot reports 0, 0 before it has a position
        return self.lat_deg is not None and not (self.lat_deg == 0.0 and self.lon_deg == 0.0)

    def pose_at(self, t_s: float, origin: tuple[float, float],
                max_extrapolation_s: float = 0.5) -> tuple[float, float, float] | None:
        """(x, y, heading) in the local ENU frame around ``origin`` (lat, lon) at vehicle time
        ``t_s``. Position and attitude come in separate messages: each is carried to ``t_s`` by
        its own rate (velocity, yaw rate). None without a fix, or when either message lies more
        than ``max_extrapolation_s`` from ``t_s``."""
        if not self.has_fix or self.heading_rad is None or self.position_boot_s is None \
                or self.attitude_boot_s is None:
            return None
        dt_pos, dt_att = t_s - self.position_boot_s, t_s - self.attitude_boot_s
        if abs(dt_pos) > max_extrapolation_s or abs(dt_att) > max_extrapolation_s:
            return None
        x, y = cv.geodetic_to_enu(self.lat_deg, self.lon_deg, *origin)
        return (float(x) + self.vx_mps * dt_pos, float(y) + self.vy_mps * dt_pos,
                float(cv.wrap_angle(self.heading_rad + self.yaw_rate_rps * dt_att)))


OVERRIDE_TIMEOUT_PARAM = "RC_OVERRIDE_TIME"
OVERRIDE_TIMEOUT_ADVISED_S = 1.0


def override_timeout_verdict(value_s: float | None) -> tuple[str, str]:
    """What the vehicle's RC_OVERRIDE_TIME means for a link cut, as (level, text) with level
    ``"pass"``, ``"warn"`` or ``"fail"`` (ArduPilot ``RC_Channels``: an override lasts this many
    seconds after its last message; 0 disables overrides, a negative value never times out).
    0 fails: the runtime steers by overrides alone, so it could not steer at all."""
    if value_s is None:
        return "warn", (f"{OVERRIDE_TIMEOUT_PARAM} not reported: after a link cut the vehicle holds the last rudder "
                        "for its override timeout (ArduRover's default is 3 s)")
    if value_s == 0:
        return "fail", (f"{OVERRIDE_TIMEOUT_PARAM} is 0 on the vehicle: it ignores RC overrides, so the runtime "
                        f"cannot steer it; set {OVERRIDE_TIMEOUT_PARAM} to a positive number of seconds "
                        f"({OVERRIDE_TIMEOUT_ADVISED_S:g} s bounds how long a link cut carries the last command)")
    if value_s < 0:
        return "warn", (f"{OVERRIDE_TIMEOUT_PARAM} is {value_s:g} (never times out): after a link cut the vehicle "
                        f"holds the last rudder until the link returns; {OVERRIDE_TIMEOUT_ADVISED_S:g} s is safer")
    if value_s > OVERRIDE_TIMEOUT_ADVISED_S:
        return "warn", (f"{OVERRIDE_TIMEOUT_PARAM} is {value_s:g} s: after a link cut the vehicle holds the last "
                        f"rudder that long (a hard turn held through a cut can carry the boat onto a buoy); "
                        f"{OVERRIDE_TIMEOUT_ADVISED_S:g} s or less bounds it (--override-timeout "
                        f"{OVERRIDE_TIMEOUT_ADVISED_S:g})")
    return "pass", f"{OVERRIDE_TIMEOUT_PARAM} {value_s:g} s: a link cut releases the last rudder after that long"


def override_timeout_note(value_s: float | None) -> str:
    """:func:`override_timeout_verdict` as a line for the log ("warning: …" for a warning);
    raises :class:`LinkError` where it fails."""
    level, text = override_timeout_verdict(value_s)
    if level == "fail":
        raise LinkError(text)
    return f"warning: {text}" if level == "warn" else text


class VehicleLink:
    def __init__(self, connection: str, config: LinkConfig | None = None, clock=time.monotonic, conn=None):
        self.cfg = config or LinkConfig()
        self.clock = clock
        self.conn = conn or mavutil.mavlink_connection(connection, source_system=self.cfg.source_system,
                                                       source_component=self.cfg.source_component,
                                                       dialect="ardupilotmega", autoreconnect=True)
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        if self.cfg.signing_key is not None:  # MAVLink 2, sign all, refuse unsigned (runtime/signing.py)
            enable_signing(self.conn, self.cfg.signing_key)
        self.tlog = TelemetryLog.of(self.conn, self.cfg.tlog)
        self.target_system = self.cfg.target_system
        self.target_component = 1
        self.telemetry = Telemetry()
        self._last_heartbeat_sent = -math.inf
        self.on_wait = None
        """Called on every turn of a blocking wait (:meth:`wait_for`): the runner's watchdog ping."""

    # ------------------------------------------------------------------ receive
    def poll(self) -> int:
        """Read every pending message; returns how many were taken from the target vehicle."""
        taken = 0
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except Exception:  # a corrupt frame must never stop the runtime
                self.telemetry.bad_data += 1
                continue
            if msg is None:
                return taken
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            taken += self._handle(msg)

    def _handle(self, msg) -> int:
        t = self.telemetry
        kind = msg.get_type()
        if kind == "BAD_DATA":
            t.bad_data += 1
            return 0
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT" and self.target_system is None and msg.type != MAV.MAV_TYPE_GCS \
                and msg.autopilot != MAV.MAV_AUTOPILOT_INVALID:
            self.target_system, self.target_component = src, msg.get_srcComponent()
        if src != self.target_system:
            t.ignored_foreign += 1
            return 0
        now = self.clock()
        t.message_wall_s = now
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.target_component:
                return 0
            t.heartbeat_wall_s = now
            t.mode = msg.custom_mode
            t.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            t.system_status = msg.system_status
        elif kind in ("GLOBAL_POSITION_INT", "ATTITUDE") and not _finite_fields(msg):
            t.bad_data += 1   # a NaN heading or position must never reach the policies
            return 0
        elif kind in ("GLOBAL_POSITION_INT", "ATTITUDE") and _superseded(
                t.position_boot_s if kind == "GLOBAL_POSITION_INT" else t.attitude_boot_s, msg.time_boot_ms / 1000.0):
            t.out_of_order += 1   # a late or duplicated packet: the newer reading stays
            return 1
        elif kind == "GLOBAL_POSITION_INT":
            self._clock_tick(msg.time_boot_ms / 1000.0, now)
            t.position_boot_s = msg.time_boot_ms / 1000.0
            t.positions += 1
            t.lat_deg, t.lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
            vx, vy, _vz = cv.velocity_ned_to_enu(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
            t.vx_mps, t.vy_mps = vx, vy
        elif kind == "ATTITUDE":
            self._clock_tick(msg.time_boot_ms / 1000.0, now)
            t.attitude_boot_s = msg.time_boot_ms / 1000.0
            t.heading_rad = cv.heading_ned_to_enu(msg.yaw)
            t.yaw_rate_rps = cv.yaw_rate_ned_to_enu(msg.yawspeed)
        elif kind == "HOME_POSITION":
            t.home = (msg.latitude * 1e-7, msg.longitude * 1e-7)
        elif kind == "STATUSTEXT":
            t.statustext.append(msg.text)
            t.statustext_total += 1
        elif kind == "FENCE_STATUS":
            t.fence_breached, t.fence_breaches = bool(msg.breach_status), int(msg.breach_count)
        elif kind == "RC_CHANNELS":
            t.rc_channels_pwm = tuple(int(getattr(msg, f"chan{i}_raw")) for i in range(1, 19))
            t.rc_channels_wall_s = now
        elif kind == "PARAM_VALUE":
            t.params[msg.param_id] = float(msg.param_value)
        elif kind == "SYSTEM_TIME":
            t.time_unix_usec, t.system_time_boot_ms = int(msg.time_unix_usec), int(msg.time_boot_ms)
            note_vehicle_time(self.conn, t.time_unix_usec)   # signing timestamps never behind the vehicle's UTC
        return 1

    def _clock_tick(self, boot_s: float, wall: float) -> None:
        t = self.telemetry
        if t.boot_s is not None and boot_s < t.boot_s - 1.0:
            t.reboots += 1
            t.statustext.append(f"[runtime] vehicle clock went back from {t.boot_s:.1f} s to {boot_s:.1f} s: reboot?")
        if t.boot_s is None or boot_s > t.boot_s or boot_s < t.boot_s - 1.0:
            t.boot_s = boot_s
            t.boot_wall_s = wall

    def vehicle_time_s(self, rate: float | None = None, max_extrapolation_s: float = 0.5) -> float | None:
        """The vehicle clock (s since the autopilot booted), None before any reading. With
        ``rate`` (vehicle seconds per wall second) it is extrapolated from the newest reading
        to now, by at most ``max_extrapolation_s``."""
        t = self.telemetry
        if t.boot_s is None or rate is None:
            return t.boot_s
        return t.boot_s + min((self.clock() - t.boot_wall_s) * rate, max_extrapolation_s)

    def heartbeat_age_s(self) -> float:
        return self.clock() - self.telemetry.heartbeat_wall_s

    def link_age_s(self) -> float:
        """Wall seconds since any message from the vehicle (liveness of the link: a lossy radio
        may drop a few 1 Hz HEARTBEATs while 25 Hz telemetry still gets through)."""
        return self.clock() - self.telemetry.message_wall_s

    # ------------------------------------------------------------------ send
    def send_heartbeat(self, force: bool = False) -> None:
        now = self.clock()
        if force or now - self._last_heartbeat_sent >= self.cfg.heartbeat_period_s:
            self.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
            self._last_heartbeat_sent = now

    def command_long(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)

    def request_telemetry(self) -> None:
        """Ask for position and attitude at the telemetry rate, RC_CHANNELS at
        ``rc_channels_rate_hz`` (whether the overrides take effect), HEARTBEAT at
        ``heartbeat_rate_hz`` (its mode), FENCE_STATUS at 2 Hz (who took over: the fence), SYSTEM_TIME at
        1 Hz (its Unix time) and home once."""
        interval_us = 1e6 / self.cfg.telemetry_rate_hz
        for msg_id in (MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAV.MAVLINK_MSG_ID_ATTITUDE):
            self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_RC_CHANNELS,
                          1e6 / self.cfg.rc_channels_rate_hz)
        self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_FENCE_STATUS, 5e5)
        self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6)   # radar stamps, signing
        # the mode arrives in HEARTBEAT only (1 Hz by default): faster, so a takeover is seen sooner
        self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_HEARTBEAT,
                          1e6 / self.cfg.heartbeat_rate_hz)
        rate = max(1, int(round(self.cfg.telemetry_rate_hz)))
        for stream in (MAV.MAV_DATA_STREAM_POSITION, MAV.MAV_DATA_STREAM_EXTRA1):
            self.conn.mav.request_data_stream_send(self.target_system, self.target_component, stream, rate, 1)
        self.command_long(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION)

    def send_rc(self, steering: float, throttle: float, send: bool = True) -> tuple[int, int]:
        """Steering and throttle in [-1, 1] (ArduRover signs) as RC override PWM; returns the PWM
        (sent unless ``send`` is False: a dry run)."""
        steer_pwm = cv.normalised_to_pwm(steering, *self.cfg.steering_pwm_us)
        thr_pwm = cv.normalised_to_pwm(throttle, *self.cfg.throttle_pwm_us)
        if not send:
            return steer_pwm, thr_pwm
        channels = [UINT16_IGNORE] * 8
        channels[self.cfg.steering_channel - 1] = steer_pwm
        channels[self.cfg.throttle_channel - 1] = thr_pwm
        self.conn.mav.rc_channels_override_send(self.target_system, self.target_component, *channels)
        return steer_pwm, thr_pwm

    def release_rc(self) -> None:
        """Hand the channels back to the pilot's RC (0 releases channels 1–8); nothing to hand
        back before a vehicle was found."""
        if self.target_system is None:
            return
        channels = [UINT16_IGNORE] * 8
        channels[self.cfg.steering_channel - 1] = 0
        channels[self.cfg.throttle_channel - 1] = 0
        self.conn.mav.rc_channels_override_send(self.target_system, self.target_component, *channels)

    # ------------------------------------------------------------------ blocking steps
    def wait_for(self, condition, timeout_s: float, resend=None, resend_every_s: float = 1.0) -> bool:
        """Poll (and keep our heartbeat going) until ``condition()`` or the timeout; ``resend`` is
        called every ``resend_every_s`` meanwhile. Returns whether the condition came true."""
        deadline = self.clock() + timeout_s
        last = -math.inf
        while self.clock() < deadline:
            self.send_heartbeat()
            if self.on_wait is not None:
                self.on_wait()
            if resend is not None and self.clock() - last >= resend_every_s:
                resend()
                last = self.clock()
            self.poll()
            if condition():
                return True
            time.sleep(0.005)
        return False

    def wait_heartbeat(self, timeout_s: float = 30.0) -> None:
        if not self.wait_for(lambda: self.telemetry.heartbeat_wall_s > -math.inf, timeout_s):
            raise LinkError(f"no vehicle HEARTBEAT within {timeout_s:.0f} s")

    def wait_position(self, timeout_s: float = 120.0) -> None:
        """Wait until position and attitude arrive and the position is a real fix."""
        ok = self.wait_for(lambda: self.telemetry.has_fix and self.telemetry.heading_rad is not None, timeout_s,
                        resend=self.request_telemetry, resend_every_s=5.0)
        if not ok:
            raise LinkError(f"no usable position from the vehicle within {timeout_s:.0f} s "
                            f"(last GLOBAL_POSITION_INT lat/lon: {self.telemetry.lat_deg}, {self.telemetry.lon_deg})")

    def request_params(self, names) -> None:
        """PARAM_REQUEST_READ each name without waiting: the answers land in ``telemetry.params``."""
        for name in names:
            self.conn.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), -1)

    def new_statustexts(self, seen: int) -> tuple[list[str], int]:
        """The STATUSTEXTs received after the first ``seen`` ones, and the new count."""
        t = self.telemetry
        n = min(t.statustext_total - seen, len(t.statustext))
        return (list(t.statustext)[-n:] if n > 0 else []), t.statustext_total

    def read_params(self, names, timeout_s: float = 3.0) -> dict[str, float]:
        """PARAM_REQUEST_READ each name; returns those the vehicle answered within the timeout."""
        def send():
            for name in names:
                if name not in self.telemetry.params:
                    self.conn.mav.param_request_read_send(self.target_system, self.target_component,
                                                          name.encode(), -1)
        self.wait_for(lambda: all(n in self.telemetry.params for n in names), timeout_s, resend=send)
        return {n: self.telemetry.params[n] for n in names if n in self.telemetry.params}

    def read_rc_ranges(self, timeout_s: float = 3.0) -> list[str]:
        """Adopt the vehicle's RCn_MIN/TRIM/MAX for the steering and throttle channels; returns
        a line per channel saying which range is used."""
        notes = []
        for attr, ch in (("steering_pwm_us", self.cfg.steering_channel), ("throttle_pwm_us", self.cfg.throttle_channel)):
            names = [f"RC{ch}_MIN", f"RC{ch}_TRIM", f"RC{ch}_MAX"]
            got = self.read_params(names, timeout_s)
            if len(got) == 3 and got[names[0]] < got[names[1]] < got[names[2]]:
                setattr(self.cfg, attr, tuple(int(round(got[n])) for n in names))
                notes.append(f"RC{ch} range {getattr(self.cfg, attr)} µs from the vehicle")
            else:
                notes.append(f"RC{ch} range {getattr(self.cfg, attr)} µs (vehicle did not report {', '.join(names)})")
        return notes

    def steering_dead_zone(self, timeout_s: float = 3.0) -> float:
        """The steering channel's dead zone (RCn_DZ) as a fraction of its half range (trim to
        max): steering commands inside it do not move the rudder. 0 when not reported."""
        ch = self.cfg.steering_channel
        got = self.read_params([f"RC{ch}_DZ"], timeout_s)
        trim, top = self.cfg.steering_pwm_us[1], self.cfg.steering_pwm_us[2]
        dz = got.get(f"RC{ch}_DZ")
        return 0.0 if dz is None or top <= trim else min(max(float(dz) / (top - trim), 0.0), 0.5)

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> float | None:
        """PARAM_SET ``name`` (REAL32, as ArduPilot's float parameters) and wait until the
        vehicle's PARAM_VALUE reports ``value``; returns the value it had before (None if it
        was never read). Raises :class:`LinkError` if the vehicle does not confirm it."""
        before = self.telemetry.params.pop(name, None)

        def send():
            self.conn.mav.param_set_send(self.target_system, self.target_component, name.encode(), float(value),
                                         MAV.MAV_PARAM_TYPE_REAL32)
        confirmed = lambda: name in self.telemetry.params and abs(self.telemetry.params[name] - value) <= 1e-4 * max(1.0, abs(value))  # noqa: E731
        if not self.wait_for(confirmed, timeout_s, resend=send, resend_every_s=1.0):
            got = self.telemetry.params.get(name)
            raise LinkError(f"vehicle did not confirm {name} = {value:g} within {timeout_s:.0f} s "
                            f"({'no PARAM_VALUE' if got is None else f'it reports {got:g}'}){self._last_text()}")
        return before

    def set_override_timeout(self, value_s: float, timeout_s: float = 3.0) -> str:
        """Set RC_OVERRIDE_TIME (seconds > 0) on the vehicle; a line for the log. ArduPilot stores
        a PARAM_SET in its parameters, so the value outlives this run."""
        if not value_s > 0:
            raise ValueError(f"{OVERRIDE_TIMEOUT_PARAM} must be a positive number of seconds, got {value_s}")
        self.read_params([OVERRIDE_TIMEOUT_PARAM], timeout_s)        # so that set_param can say what it replaced
        before = self.set_param(OVERRIDE_TIMEOUT_PARAM, value_s, timeout_s)
        was = "not reported before" if before is None else f"was {before:g} s"
        return f"{OVERRIDE_TIMEOUT_PARAM} set to {value_s:g} s on the vehicle ({was}; stored in its parameters)"

    def check_override_timeout(self, timeout_s: float = 3.0) -> str:
        """Read RC_OVERRIDE_TIME; a line for the log, or :class:`LinkError` where overrides are off."""
        return override_timeout_note(self.read_params([OVERRIDE_TIMEOUT_PARAM], timeout_s).get(OVERRIDE_TIMEOUT_PARAM))

    def set_mode(self, mode: int, timeout_s: float = 10.0) -> None:
        """Request an ArduRover mode and wait until the HEARTBEAT reports it."""
        def send():
            self.command_long(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        if not self.wait_for(lambda: self.telemetry.mode == mode, timeout_s, resend=send):
            got = MODE_NAMES.get(self.telemetry.mode, self.telemetry.mode)
            raise LinkError(f"vehicle did not enter {MODE_NAMES.get(mode, mode)} within {timeout_s:.0f} s "
                            f"(still {got}){self._last_text()}")

    def arm(self, timeout_s: float = 90.0, retry_every_s: float = 2.0) -> None:
        """Arm, retrying while pre-arm checks fail (EKF/GPS settling); confirmed from HEARTBEAT."""
        def send():
            self.command_long(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if not self.wait_for(lambda: self.telemetry.armed, timeout_s, resend=send, resend_every_s=retry_every_s):
            raise LinkError(f"vehicle refused to arm for {timeout_s:.0f} s{self._last_text()}")

    def _last_text(self) -> str:
        texts = [s for s in self.telemetry.statustext if "PreArm" in s or "Arm" in s or "mode" in s.lower()]
        texts = texts or list(self.telemetry.statustext)
        return f"; autopilot says: {texts[-1]!r}" if texts else ""

    def close(self) -> None:
        if self.tlog is not None:
            self.tlog.close()
        try:
            self.conn.close()
        except Exception:
            pass
