"""Helpers of bench/bench_ardurover_orbit.py: one ArduRover SITL instance, the bench's own
MAVLink client on it (telemetry recorder, modes, parameters, mission upload), child
processes that die with the bench, and the orbit figures.

Nothing here is ArduPilot code: the SITL binary is the user's (``ARDUROVER_SITL``), talked
to over MAVLink as any ground station would.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from runtime.children import die_with_parent  # noqa: E402

MAV = mavutil.mavlink
MODES = {"MANUAL": 0, "HOLD": 4, "CIRCLE": 9, "AUTO": 10, "GUIDED": 15}
MODE_NAMES = {v: k for k, v in MODES.items()}
HOME = (22.25, 113.53)   # SITL --home latitude, longitude: the bench's ENU origin


# --------------------------------------------------------------------------- processes
def spawn(cmd, log_path: Path, cwd=None, env=None) -> subprocess.Popen:
    return subprocess.Popen([str(c) for c in cmd], cwd=cwd, env=env, stdout=open(log_path, "w"),
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, preexec_fn=die_with_parent(new_group=True))


def stop(proc: subprocess.Popen | None, sig=signal.SIGINT, timeout_s: float = 8.0) -> int | None:
    """Signal the child's process group, wait (bounded), then SIGKILL the group."""
    if proc is None:
        return None
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                proc.kill()
            proc.wait(5)
    return proc.returncode


def free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


# --------------------------------------------------------------------------- SITL
def sitl_binary() -> Path:
    env = os.environ.get("ARDUROVER_SITL")
    if env:
        return Path(env)
    found = shutil.which("ardurover")
    if found:
        return Path(found)
    raise SystemExit("no ArduRover SITL: set ARDUROVER_SITL (and ARDUROVER_DEFAULTS)")


def sitl_defaults(binary: Path) -> list[Path]:
    env = os.environ.get("ARDUROVER_DEFAULTS")
    if env:
        return [Path(p) for p in env.split(",") if p]
    return [binary.parent / "rover.parm", binary.parent / "motorboat.parm"]


class Sitl:
    """One ArduRover SITL (motorboat) on instance ``instance``: MAVLink TCP 5760/5762/5763 + 10·I."""

    def __init__(self, instance: int, speedup: float, waves: bool, work: Path):
        self.instance, self.speedup, self.waves = instance, speedup, waves
        self.work = Path(work)
        self.work.mkdir(parents=True, exist_ok=True)
        self.binary = sitl_binary()
        defaults = sitl_defaults(self.binary)
        extra = self.work / "bench.parm"
        extra.write_text(f"SIM_WAVE_ENABLE {1 if waves else 0}\n")
        self.defaults = [*defaults, extra]
        self.proc = None

    @property
    def ports(self) -> tuple[int, int, int]:
        base = 10 * self.instance
        return 5760 + base, 5762 + base, 5763 + base

    @property
    def command(self) -> list[str]:
        return [str(self.binary), "-w", "-S", "-I", str(self.instance), "--model", "motorboat",
                "--speedup", f"{self.speedup:g}", "--home", f"{HOME[0]},{HOME[1]},0,0",
                "--defaults", ",".join(str(p) for p in self.defaults)]

    def start(self, timeout_s: float = 30.0) -> None:
        for port in self.ports:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    raise SystemExit(f"TCP {port} is already taken: is another SITL on instance {self.instance}?")
        self.proc = spawn(self.command, self.work / "sitl.log", cwd=self.work)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"ArduRover SITL exited with {self.proc.returncode}; see {self.work / 'sitl.log'}")
            with socket.socket() as s:
                s.settimeout(0.5)
                if s.connect_ex(("127.0.0.1", self.ports[0])) == 0:
                    return   # the probe's connection closes; SITL accepts the next client
            time.sleep(0.2)
        raise TimeoutError(f"ArduRover SITL did not open TCP {self.ports[0]} in {timeout_s:.0f} s")

    def stop(self) -> None:
        stop(self.proc, signal.SIGTERM)


# --------------------------------------------------------------------------- MAVLink client
@dataclass
class Telemetry:
    pos: list = field(default_factory=list)      # (boot_s, lat, lon, vn, ve) from GLOBAL_POSITION_INT
    truth: list = field(default_factory=list)    # (boot_s of the last position, lat, lon) from SIMSTATE: truth
    modes: list = field(default_factory=list)    # (boot_s, mode) at each change
    mode: int | None = None
    armed: bool = False
    boot_s: float = 0.0
    boot_wall: float = 0.0
    params: dict = field(default_factory=dict)
    texts: list = field(default_factory=list)
    home: tuple | None = None
    yaw_enu: float | None = None                 # heading, ENU radians (from ATTITUDE)


class Vehicle:
    """The bench's ground-station link (system 250) on the SITL's SERIAL0: a reader thread keeps
    every position sample; commands are confirmed from the vehicle's own reports."""

    def __init__(self, connection: str, connect_timeout_s: float = 30.0):
        self.conn = mavutil.mavlink_connection(connection, source_system=250, source_component=190,
                                               dialect="ardupilotmega", autoreconnect=True)
        self.tel = Telemetry()
        self.lock = threading.Lock()
        self.send_lock = threading.Lock()
        self.mission_requests: list[int] = []
        self.mission_acks: list[int] = []
        self.running = True
        self.thread = threading.Thread(target=self._reader, daemon=True)
        self.thread.start()
        if not self.wait(lambda: self.tel.mode is not None, connect_timeout_s, resend=self.heartbeat):
            raise TimeoutError("no HEARTBEAT from the SITL")
        self.streams()

    # ---------------------------------------------------------------- receive
    def _reader(self) -> None:
        last_hb = 0.0
        while self.running:
            now = time.monotonic()
            if now - last_hb > 1.0:
                self.heartbeat()
                last_hb = now
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except Exception:  # noqa: BLE001 - a bad frame or a closing socket never kills the reader
                if not self.running:
                    return
                time.sleep(0.05)
                continue
            if msg is None or msg.get_srcSystem() != 1:
                continue
            self._handle(msg)

    def _handle(self, msg) -> None:
        kind, t = msg.get_type(), self.tel
        with self.lock:
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                if msg.custom_mode != t.mode:
                    t.modes.append((t.boot_s, msg.custom_mode))
                t.mode, t.armed = msg.custom_mode, bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "GLOBAL_POSITION_INT":
                b = msg.time_boot_ms / 1000.0
                if b > t.boot_s:
                    t.boot_s, t.boot_wall = b, time.monotonic()
                    t.pos.append((b, msg.lat * 1e-7, msg.lon * 1e-7, msg.vx / 100.0, msg.vy / 100.0))
            elif kind == "ATTITUDE":
                t.yaw_enu = math.pi / 2 - msg.yaw
            elif kind == "SIMSTATE":
                t.truth.append((self._now_locked(), msg.lat * 1e-7, msg.lng * 1e-7))
            elif kind == "PARAM_VALUE":
                t.params[msg.param_id] = float(msg.param_value)
            elif kind == "STATUSTEXT":
                t.texts.append((t.boot_s, msg.text))
            elif kind == "HOME_POSITION":
                t.home = (msg.latitude * 1e-7, msg.longitude * 1e-7)
            elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                self.mission_requests.append(msg.seq)
            elif kind == "MISSION_ACK":
                self.mission_acks.append(msg.type)

    def _now_locked(self) -> float:
        """Vehicle seconds now: the last position stamp (25 Hz) — SIMSTATE carries no stamp."""
        return self.tel.boot_s

    def now(self) -> float:
        with self.lock:
            return self.tel.boot_s

    # ---------------------------------------------------------------- send
    def _send(self, fn, *args) -> None:
        with self.send_lock:
            fn(*args)

    def heartbeat(self) -> None:
        self._send(self.conn.mav.heartbeat_send, MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self._send(self.conn.mav.command_long_send, 1, 1, cmd, 0, *p)

    def streams(self) -> None:
        for msg_id, hz in ((MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 25), (MAV.MAVLINK_MSG_ID_SIMSTATE, 25),
                           (MAV.MAVLINK_MSG_ID_ATTITUDE, 5),
                           (MAV.MAVLINK_MSG_ID_HOME_POSITION, 1)):
            self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def wait(self, cond, timeout_s: float, resend=None, every_s: float = 1.0, poll_s: float = 0.05) -> bool:
        """Wait (wall seconds, bounded) until ``cond()``; ``resend()`` every ``every_s``."""
        deadline, last = time.monotonic() + timeout_s, -math.inf
        while time.monotonic() < deadline:
            with self.lock:
                ok = cond()
            if ok:
                return True
            if resend is not None and time.monotonic() - last >= every_s:
                resend()
                last = time.monotonic()
            time.sleep(poll_s)
        with self.lock:
            return bool(cond())

    def set_param(self, name: str, value: float, timeout_s: float = 10.0) -> None:
        with self.lock:
            self.tel.params.pop(name, None)

        def send():
            self._send(self.conn.mav.param_set_send, 1, 1, name.encode(), float(value), MAV.MAV_PARAM_TYPE_REAL32)
        if not self.wait(lambda: name in self.tel.params and abs(self.tel.params[name] - value) < 1e-4,
                         timeout_s, resend=send):
            raise RuntimeError(f"SITL did not confirm {name} = {value}")

    def set_mode(self, mode: int, timeout_s: float = 15.0) -> None:
        def send():
            self.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        if not self.wait(lambda: self.tel.mode == mode, timeout_s, resend=send):
            raise RuntimeError(f"SITL did not enter {MODE_NAMES.get(mode, mode)} (in {self.tel.mode}); "
                               f"last texts: {[x for _t, x in self.tel.texts[-3:]]}")

    def arm(self, timeout_s: float = 90.0) -> None:
        if not self.wait(lambda: self.tel.armed, timeout_s, every_s=2.0,
                         resend=lambda: self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)):
            raise RuntimeError(f"SITL did not arm; last texts: {[x for _t, x in self.tel.texts[-3:]]}")

    def upload_mission(self, items, timeout_s: float = 15.0) -> None:
        """MISSION_COUNT → the vehicle asks for each MISSION_ITEM_INT by seq → MISSION_ACK.
        ``items``: (command, frame, params1-4, lat, lon, alt); item 0 is home (ArduPilot replaces it)."""
        with self.lock:
            self.mission_requests.clear()
            self.mission_acks.clear()
        self._send(self.conn.mav.mission_count_send, 1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
        deadline = time.monotonic() + timeout_s
        sent_count_at = time.monotonic()
        while time.monotonic() < deadline:
            with self.lock:
                reqs, self.mission_requests[:] = list(self.mission_requests), []
                acks = list(self.mission_acks)
            if acks:
                if acks[-1] != MAV.MAV_MISSION_ACCEPTED:
                    raise RuntimeError(f"mission refused (MISSION_ACK type {acks[-1]})")
                return
            for seq in reqs:
                cmd, frame, p1, p2, p3, p4, lat, lon, alt = items[seq]
                self._send(self.conn.mav.mission_item_int_send, 1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4,
                           int(round(lat * 1e7)), int(round(lon * 1e7)), alt, MAV.MAV_MISSION_TYPE_MISSION)
            if not reqs and time.monotonic() - sent_count_at > 2.0:   # lost MISSION_COUNT: ask again
                self._send(self.conn.mav.mission_count_send, 1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
                sent_count_at = time.monotonic()
            time.sleep(0.02)
        raise TimeoutError("mission upload not acknowledged")

    def close(self) -> None:
        self.running = False
        self.thread.join(2)
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass

    # ---------------------------------------------------------------- state
    def track(self, since_s: float = -math.inf, until_s: float = math.inf) -> np.ndarray:
        """(N, 5) rows t, x, y, v_east, v_north: local ENU about HOME, vehicle seconds."""
        with self.lock:
            rows = [r for r in self.tel.pos if since_s <= r[0] <= until_s]
        if not rows:
            return np.zeros((0, 5))
        a = np.asarray(rows, float)
        x, y = enu(a[:, 1], a[:, 2])
        return np.column_stack([a[:, 0], x, y, a[:, 4], a[:, 3]])

    def truth(self, since_s: float = -math.inf, until_s: float = math.inf) -> np.ndarray:
        with self.lock:
            rows = [r for r in self.tel.truth if since_s <= r[0] <= until_s]
        if not rows:
            return np.zeros((0, 3))
        a = np.asarray(rows, float)
        x, y = enu(a[:, 1], a[:, 2])
        return np.column_stack([a[:, 0], x, y])

    def pose(self) -> tuple[float, float, float, float]:
        """(x, y, speed, course_enu) from the last position sample."""
        tr = self.track(self.now() - 0.01)
        t, x, y, ve, vn = tr[-1]
        return x, y, math.hypot(ve, vn), math.atan2(vn, ve)

    def wait_vehicle_time(self, seconds: float, timeout_s: float) -> bool:
        target = self.now() + seconds
        return self.wait(lambda: self.tel.boot_s >= target, timeout_s)


def enu(lat, lon):
    import pymap3d

    e, n, _u = pymap3d.geodetic2enu(lat, lon, 0.0, HOME[0], HOME[1], 0.0)
    return np.asarray(e, float), np.asarray(n, float)


def geodetic(x, y):
    import pymap3d

    lat, lon, _a = pymap3d.enu2geodetic(x, y, 0.0, HOME[0], HOME[1], 0.0)
    return float(lat), float(lon)


# --------------------------------------------------------------------------- figures
BAND_M = 1.5


def lap_progress(track_xy: np.ndarray, centre, sense: int) -> np.ndarray:
    """Angle (rad) swept about ``centre`` in the requested sense (+1 ccw, −1 cw), unwrapped, from 0."""
    ang = np.unwrap(np.arctan2(track_xy[:, 1] - centre[1], track_xy[:, 0] - centre[0]))
    return sense * (ang - ang[0])


def orbit_figures(track: np.ndarray, centre, radius: float, sense: int, band_m: float = BAND_M,
                  lap_time_s: float | None = None) -> dict:
    """The two figures of a row from a (t, x, y, …) track: (a) cross-track RMS |d − R| over the first
    whole lap from the first sample within ``band_m`` of the orbit; (b) RMS from half a lap to two
    laps after that moment (steady). Laps are angle swept about the centre in the requested
    sense.

    A row that does not fly two laps in the requested sense after entering the band (ArduRover's
    counter-clockwise orbits) also gets the same windows by time: ``lap_time_s`` = 2πR / the
    nominal speed, whole lap [0, T] and steady [T/2, 2T] after band entry (``*_by_time_*``)."""
    out = {"whole_lap_rms_m": None, "steady_rms_m": None, "steady_max_m": None, "speed_mps": None,
           "band_entry_t": None, "laps_flown": 0.0}
    if len(track) < 2:
        return out
    d = np.hypot(track[:, 1] - centre[0], track[:, 2] - centre[1]) - radius
    inside = np.flatnonzero(np.abs(d) <= band_m)
    if inside.size == 0:
        return out
    i0 = int(inside[0])
    seg, e = track[i0:], d[i0:]
    prog = lap_progress(seg[:, 1:3], centre, sense)
    best = np.maximum.accumulate(prog)
    out["band_entry_t"] = float(seg[0, 0])
    out["laps_flown"] = float(best[-1] / (2 * math.pi))

    def upto(angle):   # first index at which the progress reaches ``angle``
        hit = np.flatnonzero(best >= angle)
        return int(hit[0]) if hit.size else None

    lap1 = upto(2 * math.pi)
    if lap1 is not None:
        out["whole_lap_rms_m"] = float(np.sqrt(np.mean(e[:lap1 + 1] ** 2)))
        out["whole_lap_max_m"] = float(np.max(np.abs(e[:lap1 + 1])))
        out["lap1_end_t"] = float(seg[lap1, 0])
        out["whole_lap_floor_m"] = whole_lap_floor_m(seg[:lap1 + 1], band_m)
    a, b = upto(math.pi), upto(4 * math.pi)
    if a is not None and b is not None:
        w = e[a:b + 1]
        out["steady_rms_m"] = float(np.sqrt(np.mean(w ** 2)))
        out["steady_max_m"] = float(np.max(np.abs(w)))
        out["steady_mean_m"] = float(np.mean(w))
        if seg.shape[1] >= 5:
            out["speed_mps"] = float(np.mean(np.hypot(seg[a:b + 1, 3], seg[a:b + 1, 4])))
        else:
            ds = np.hypot(np.diff(seg[a:b + 1, 1]), np.diff(seg[a:b + 1, 2]))
            out["speed_mps"] = float(ds.sum() / max(seg[b, 0] - seg[a, 0], 1e-9))
        out["steady_end_t"] = float(seg[b, 0])
    if lap_time_s:
        rel = seg[:, 0] - seg[0, 0]
        for key, lo, hi in (("whole_lap_by_time_rms_m", 0.0, lap_time_s), ("steady_by_time_rms_m", lap_time_s / 2,
                                                                              2 * lap_time_s)):
            w = e[(rel >= lo) & (rel <= hi)]
            out[key] = float(np.sqrt(np.mean(w ** 2))) if rel[-1] >= hi and w.size else None
        steady = (rel >= lap_time_s / 2) & (rel <= 2 * lap_time_s)
        if out["speed_mps"] is None and seg.shape[1] >= 5 and steady.any():
            out["speed_mps"] = float(np.mean(np.hypot(seg[steady, 3], seg[steady, 4])))
    return out


def whole_lap_floor_m(lap: np.ndarray, band_m: float = BAND_M) -> float | None:
    """The least first-lap RMS any path could score over this lap window (t, x, y[, vx, vy] rows
    from band entry to one lap): the boat closes on the orbit no faster than its own speed, so
    |d − R| ≥ band − v_max·t after band entry, and the RMS over the window's duration T is at
    least √(band³ / (3·v_max·T)). For R = 5 m at 2 m/s: about 0.18 m."""
    duration = float(lap[-1, 0] - lap[0, 0])
    if duration <= 0 or len(lap) < 3:
        return None
    if lap.shape[1] >= 5:
        v_max = float(np.max(np.hypot(lap[:, 3], lap[:, 4])))
    else:
        v_max = float(np.max(np.hypot(np.diff(lap[:, 1]), np.diff(lap[:, 2])) / np.maximum(np.diff(lap[:, 0]), 1e-9)))
    return float(math.sqrt(band_m ** 3 / (3.0 * max(v_max, 1e-9) * duration)))


def fit_circle(xy: np.ndarray) -> tuple[tuple[float, float], float]:
    """Least-squares (Kåsa) circle: centre, radius."""
    x, y = xy[:, 0], xy[:, 1]
    A = np.column_stack([2 * x, 2 * y, np.ones_like(x)])
    (cx, cy, c), *_ = np.linalg.lstsq(A, x ** 2 + y ** 2, rcond=None)
    return (float(cx), float(cy)), float(math.sqrt(c + cx ** 2 + cy ** 2))


def temp_dir(prefix: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=prefix))
