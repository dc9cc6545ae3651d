"""Shared helpers of the ArduRover SITL tests (tests/test_sitl_*.py).

* :func:`require_sitl`: skip with the launcher's reason when no binary or parameter files;
* :func:`processes` / :func:`leftovers`: what a test left running (read from /proc);
* :func:`spawn` / :func:`stop_process`: child processes that die with the test process;
* :func:`fly_on_sitl`: ArduRover SITL + ``usv-sim-world`` + ``usv-runtime``, each on its own
  free ports, returning the runtime's log and the world simulator's truth (:class:`MissionRun`);
* :func:`start_router` / :func:`stop_router` (or ``with mavproxy_router(...)``): MAVProxy as a
  MAVLink router on free UDP outputs; :class:`SecondGcs`: a ground station on one of them
  (docs/companion-computer.md).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from runtime import constants as C
from runtime.children import die_with_parent
from runtime.embedded import free_port
from runtime.run_report import orbit_cross_track
from runtime.mission import load_mission
from sitl.ardurover import ArduRoverSitl, sitl_available

ROOT = Path(__file__).resolve().parents[1]
SITL_SPEEDUP = 5.0
"""SITL ``--speedup`` of every SITL test (CI budget: all SITL tests together ≤ 12 min)."""


REQUIRED_ENV = "ARDUROVER_SITL_REQUIRED"
"""Set (to anything but empty or 0) by .ci/run when the SITL is there: then a missing SITL fails."""


def require_sitl() -> None:
    """Skip with the launcher's reason when no SITL is found; fail instead under ``ARDUROVER_SITL_REQUIRED``."""
    reason = sitl_available()
    if reason:
        if os.environ.get(REQUIRED_ENV, "") not in ("", "0"):
            pytest.fail(f"{REQUIRED_ENV} is set but {reason}")
        pytest.skip(reason)


# --------------------------------------------------------------------------- processes
def processes() -> dict[int, dict]:
    """Every process: pid -> {ppid, pgrp, state, cmd} (Linux /proc)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        rest = stat[stat.rindex(")") + 2:].split()
        out[int(entry.name)] = {"state": rest[0], "ppid": int(rest[1]), "pgrp": int(rest[2]), "cmd": cmd}
    return out


def leftovers(before: set[int] = frozenset(), pgids=(), pids=()) -> list[str]:
    """Processes left behind: children of this process not in ``before``, members of the process
    groups ``pgids`` and any of ``pids`` still in /proc (a zombie counts only when it is our own
    child, i.e. we never reaped it)."""
    me, table = os.getpid(), processes()
    left = {p for p, info in table.items() if (info["ppid"] == me and p not in before) or info["pgrp"] in pgids}
    left |= {p for p in pids if p in table}
    # a dead grandchild waiting for init to reap it runs nothing; our own unreaped children count
    left = {p for p in left if table[p]["state"] != "Z" or table[p]["ppid"] == me}
    return [f"{p} [{table[p]['state']}] {table[p]['cmd'][:120]}" for p in sorted(left)]


def my_children() -> set[int]:
    me = os.getpid()
    return {p for p, info in processes().items() if info["ppid"] == me}


def spawn(cmd, log: Path, **kw) -> subprocess.Popen:
    """A child writing to ``log`` that the kernel SIGTERMs if this process dies."""
    return subprocess.Popen([str(c) for c in cmd], stdout=open(log, "w"), stderr=subprocess.STDOUT, cwd=ROOT,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=die_with_parent(), **kw)


def stop_process(proc: subprocess.Popen | None, timeout_s: float = 10.0) -> None:
    """SIGINT (the tools write their records and release the boat on it), then SIGKILL."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    if proc.stdout is not None:
        proc.stdout.close()


def tail(path: Path, lines: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(none)"


# --------------------------------------------------------------------------- a mission on SITL
@dataclass
class MissionRun:
    code: int
    log: list[dict]
    record: dict
    mission: Path
    wall_s: float
    instance: int
    work: Path
    extra: dict = field(default_factory=dict)

    @property
    def events(self) -> list[str]:
        return [e["event"] for e in self.log if "event" in e]

    @property
    def ticks(self) -> list[dict]:
        return [e for e in self.log if "module" in e]

    def track(self) -> list[tuple[float, float, float, str]]:
        """The runner's track, (x, y, t, module) per tick that had a decision (as ``runner.track``)."""
        return [(e["x"], e["y"], e["t"], e["module"]) for e in self.ticks if e.get("phase") is not None
                and e.get("x") is not None]

    def orbit_cross_track(self) -> dict:
        start = next(e["mission_start"] for e in self.log if "mission_start" in e)
        radii = [b.orbit_radius_m for b in load_mission(self.mission).buoys]
        return orbit_cross_track(self.track(), start["buoy_xy"], radii)

    def closest(self) -> tuple[dict, dict]:
        """(obstacle id -> closest surface m, buoy id -> closest surface m), the world's truth."""
        obstacles = {o["id"]: (o.get("closest_approach") or {}).get("surface_m") for o in self.record["obstacles"]}
        buoys = {b["id"]: (b.get("closest_approach") or {}).get("surface_m") for b in self.record["buoys"]}
        return obstacles, buoys

    def contacts(self) -> list[str]:
        obstacles, buoys = self.closest()
        return sorted(k for k, v in {**obstacles, **buoys}.items() if v is not None and v < C.SAFETY_RADIUS_M)

    def swept_rad(self, buoy_id: str, within_m: float, sense: float = 1.0) -> float:
        """:func:`largest_sweep_rad` of the true own-ship track round a buoy."""
        b = next(b for b in self.record["buoys"] if b["id"] == buoy_id)
        return largest_sweep_rad([(x, y) for _t, x, y, _h in self.record["own_track"]], (b["x"], b["y"]),
                                 within_m, sense)

    def diagnosis(self) -> str:
        return (f"exit {self.code} on SITL instance {self.instance}; work {self.work}\n--- runtime events:\n"
                + "\n".join(self.events[-25:]) + f"\n--- runtime output:\n{tail(self.work / 'runtime.log')}"
                + f"\n--- world:\n{tail(self.work / 'world.log', 10)}")


def largest_sweep_rad(points_xy, centre_xy, within_m: float, sense: float = 1.0) -> float:
    """The largest angle a track sweeps round a centre in one sense (``sense`` +1:
    counter-clockwise, ENU; −1: clockwise), in one stretch within ``within_m`` of it, counted
    from the stretch's turning-back point (a lap the other way first, before the runtime
    mirrored its circle policy, does not cancel a lap flown after it)."""
    best, total, low, prev = 0.0, 0.0, 0.0, None
    for x, y in points_xy:
        if math.hypot(x - centre_xy[0], y - centre_xy[1]) > within_m:
            total, low, prev = 0.0, 0.0, None
            continue
        a = math.atan2(y - centre_xy[1], x - centre_xy[0])
        if prev is not None:
            total += sense * ((a - prev + math.pi) % (2 * math.pi) - math.pi)
            low = min(low, total)
            best = max(best, total - low)
        prev = a
    return best


def _read_log(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:   # a line being written
            pass
    return out


def anchored_mission(mission: Path, work: Path, origin=ArduRoverSitl.DEFAULT_HOME[:2]) -> Path:
    """The mission with an ``origin`` (SITL's start position) when it has none, so that the world
    simulator and the runtime place it identically: a mission without one is placed at the
    vehicle's home as each reads it, and SITL's home moves by metres while its EKF settles."""
    data = yaml.safe_load(mission.read_text())
    if data.get("origin") is not None:
        return mission
    data["origin"] = {"lat": float(origin[0]), "lon": float(origin[1])}
    out = work / f"anchored-{mission.name}"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def anchored_scenario(scenario: Path | None, mission: Path, work: Path) -> Path:
    """``scenario`` (or an empty one) naming the anchored ``mission``."""
    data = yaml.safe_load(Path(scenario).read_text()) if scenario is not None else {}
    data["mission"] = str(mission)
    out = work / "scenario.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def fly_on_sitl(work: Path, mission: Path, scenario: Path | None = None, *, runtime_args=(),
                sitl_params: dict | None = None, link=None, wall_timeout_s: float = 240.0,
                during=None, zenoh_endpoint: str | None = None, on_start=None) -> MissionRun:
    """ArduRover SITL (own instance, ``SITL_SPEEDUP``), ``usv-sim-world`` on SERIAL1 and
    ``usv-runtime`` on SERIAL0 (or ``link`` = (its connection, SITL ``--serialN`` devices)),
    each Zenoh endpoint on its own free port (the world's listener: ``zenoh_endpoint`` when given,
    so that a test can join it); ``on_start(sitl)`` is called once SITL is up (its
    :class:`ArduRoverSitl`, for its instance and ports); ``during(log_path)`` is called every 0.2 s while
    the runtime runs. Bounded by ``wall_timeout_s``; SITL dying mid-run raises ``SitlExited``."""
    work.mkdir(parents=True, exist_ok=True)
    mission = anchored_mission(Path(mission).resolve(), work)
    scenario = anchored_scenario(scenario, mission, work)
    log_path, record_path = work / "runtime-log.jsonl", work / "world.json"
    zenoh = zenoh_endpoint or f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    connection, serial = link if link is not None else (None, {})
    world = runtime = None
    t0 = time.monotonic()
    with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=work / "sitl", params=sitl_params, serial=serial) as sitl:
        try:
            if on_start is not None:
                on_start(sitl)
            world = spawn([sys.executable, "-m", "sitl.world_sim", "--scenario", scenario, "--link", sitl.serial1,
                           "--zenoh-listen", zenoh, "--record", record_path, "--quiet"], work / "world.log")
            runtime = spawn([sys.executable, "-m", "runtime.app", "--mission", mission, "--link",
                             connection or sitl.serial0, "--arm", "--zenoh-connect", zenoh, "--position-timeout",
                             "120", "--log", log_path, *runtime_args], work / "runtime.log")
            deadline = time.monotonic() + wall_timeout_s
            while runtime.poll() is None:
                sitl.check_alive()
                if during is not None:
                    during(log_path)
                if time.monotonic() > deadline:
                    stop_process(runtime)
                    pytest.fail(f"usv-runtime did not finish within {wall_timeout_s:.0f} s wall on SITL instance "
                                f"{sitl.instance}\n{tail(work / 'runtime.log')}")
                time.sleep(0.2)
        finally:
            stop_process(runtime)
            stop_process(world)
    run = MissionRun(runtime.returncode, _read_log(log_path),
                     json.loads(record_path.read_text()) if record_path.exists() else {"obstacles": [], "buoys": []},
                     mission, time.monotonic() - t0, sitl.instance, work)
    run.extra["pgid"] = sitl.pgid
    return run


def report(capsys, name: str, run: MissionRun) -> dict:
    """Print the mission's figures past pytest's capture (so CI output shows them)."""
    xt = run.orbit_cross_track()
    obstacles, buoys = run.closest()
    fmt = lambda d: ", ".join(f"{k} {v:.2f} m" if v is not None else f"{k} never spawned" for k, v in d.items())  # noqa: E731
    rms = "n/a" if xt["rms_m"] is None else f"{xt['rms_m']:.3f} m (max {xt['max_m']:.3f} m)"
    with capsys.disabled():
        print(f"\n[sitl] {name}: exit {run.code}, {run.wall_s:.0f} s wall on instance {run.instance}; "
              f"orbit cross-track RMS {rms}; closest buoy surface {fmt(buoys)}"
              + (f"; closest vessel surface {fmt(obstacles)}" if obstacles else ""), flush=True)
    return xt


def assert_no_leftovers(before: set[int], run: MissionRun | None = None) -> None:
    left = leftovers(before, pgids=(run.extra["pgid"],) if run else ())
    assert not left, f"processes left behind: {left}"


def scan_publisher():
    """A radar on a Zenoh listener of its own: 10 LaserScans/s of 360 empty beams, stamped with
    Unix time as a ROS driver's; yields the endpoint (a generator for pytest fixtures)."""
    import threading

    import numpy as np

    from runtime.laserscan import encode_laserscan
    from runtime.radar_input import open_session
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    session = open_session(listen=[endpoint])
    pub, stop = session.declare_publisher("usv/radar/scan"), threading.Event()

    def publish():
        while not stop.wait(0.1):
            pub.put(encode_laserscan(np.full(360, 10.0), 0.0, 2 * math.pi / 360, 0.0, 10.0, time.time()))
    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    yield endpoint
    stop.set()
    thread.join()
    session.close()


# --------------------------------------------------------------------------- a MAVLink router and a second GCS
MAVPROXY_ENV = "MAVPROXY"
"""The ``mavproxy.py`` to run (else the one next to this Python, else on ``PATH``)."""


def find_mavproxy() -> str | None:
    """``mavproxy.py`` from ``MAVPROXY``, this interpreter's ``bin`` or ``PATH``; None if none."""
    import shutil

    env = os.environ.get(MAVPROXY_ENV)
    if env:
        return env if Path(env).is_file() else None
    beside = Path(sys.executable).parent / "mavproxy.py"
    return str(beside) if beside.is_file() else shutil.which("mavproxy.py")


def require_mavproxy() -> str:
    """The ``mavproxy.py`` path; skip (fail under ``ARDUROVER_SITL_REQUIRED``) without one."""
    found = find_mavproxy()
    if found is None:
        reason = "no mavproxy.py: pip install -e '.[test]' (MAVProxy), or set MAVPROXY=/path/mavproxy.py"
        if os.environ.get(REQUIRED_ENV, "") not in ("", "0"):
            pytest.fail(f"{REQUIRED_ENV} is set but {reason}")
        pytest.skip(reason)
    return found


@dataclass
class Router:
    """A running MAVProxy router: ``outputs`` are the UDP ports it sends to (each consumer
    listens there with ``udpin:127.0.0.1:PORT``, and what it sends back goes to the vehicle)."""
    proc: subprocess.Popen
    command: list[str]
    outputs: list[int]
    log: Path

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            raise RuntimeError(f"MAVProxy exited with code {self.proc.returncode}:\n{tail(self.log)}")


def mavproxy_command(master: str, outputs, state_dir: Path, *, heartbeat_hz: float | None = None,
                     streamrate: int | None = None, mavproxy: str | None = None) -> list[str]:
    """The router's command line: MAVProxy headless (``--daemon --non-interactive``) on
    ``master``, a ``--out udp:127.0.0.1:PORT`` per output; ``heartbeat_hz`` 0 silences its own
    HEARTBEAT (default 1 Hz), ``streamrate`` -1 stops its REQUEST_DATA_STREAM (default 4 Hz, all
    streams, re-sent every 15 s)."""
    cmd = [mavproxy or find_mavproxy() or "mavproxy.py", f"--master={master}",
           *(f"--out=udp:127.0.0.1:{p}" for p in outputs), "--daemon", "--non-interactive",
           f"--state-basedir={state_dir}"]
    if heartbeat_hz is not None:
        cmd.append(f"--heartbeat-rate={heartbeat_hz:g}")
    if streamrate is not None:
        cmd.append(f"--streamrate={streamrate}")
    return cmd


def start_router(master: str, n_outputs: int, work: Path, **kw) -> Router:
    """MAVProxy (:func:`mavproxy_command`) on ``master`` with ``n_outputs`` outputs on free UDP
    ports, in a process group of its own that dies with this process; its output in
    ``work/mavproxy.log``, its tlog under ``work/mavproxy``. Stop it with :func:`stop_router`."""
    work.mkdir(parents=True, exist_ok=True)
    outputs = [free_port() for _ in range(n_outputs)]
    (work / "mavproxy").mkdir(exist_ok=True)
    cmd = mavproxy_command(master, outputs, work / "mavproxy", **kw)
    log = work / "mavproxy.log"
    proc = subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            cwd=work / "mavproxy", env=dict(os.environ, PYTHONUNBUFFERED="1"),
                            preexec_fn=die_with_parent(new_group=True))
    return Router(proc, cmd, outputs, log)


def stop_router(router: Router | None, timeout_s: float = 5.0) -> None:
    """SIGTERM MAVProxy's process group (its clean shutdown), SIGKILL what is left after ``timeout_s``."""
    if router is None:
        return
    proc = router.proc
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            continue
        if sig == signal.SIGTERM:   # the leader is gone: anything it left in its group goes too
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        break
    if proc.stdout is not None:
        proc.stdout.close()


class mavproxy_router:   # noqa: N801 (a context manager used like a function)
    """``with mavproxy_router(master, 2, work) as router:`` :func:`start_router` … :func:`stop_router`."""

    def __init__(self, master: str, n_outputs: int, work: Path, **kw):
        self.args = (master, n_outputs, work)
        self.kw = kw
        self.router: Router | None = None

    def __enter__(self) -> Router:
        self.router = start_router(*self.args, **self.kw)
        return self.router

    def __exit__(self, *exc):
        stop_router(self.router)
        return False


class SecondGcs:
    """A ground station on a router output, as QGroundControl is (system 255, component 190,
    MAVLink 2), in a thread: HEARTBEAT at 1 Hz; once the vehicle is heard, PARAM_REQUEST_LIST,
    REQUEST_DATA_STREAM for ``streams`` and SET_MESSAGE_INTERVAL for ``intervals`` (msg id -> Hz),
    then MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION and MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    (every 2 s until AUTOPILOT_VERSION comes); counts what it receives. COMMAND_ACKs addressed to
    255/190 are in ``acks`` whoever sent the command: a runtime with the same ids gets them too. ``udpin:127.0.0.1:PORT`` on the router's output ``port``."""

    DEFAULT_STREAMS = {2: 2, 3: 2, 11: 4, 12: 2}
    """MAV_DATA_STREAM id -> Hz: EXTENDED_STATUS, RC_CHANNELS, EXTRA2, EXTRA3 (not POSITION, not
    EXTRA1: those carry the runtime's GLOBAL_POSITION_INT and ATTITUDE)."""
    DEFAULT_INTERVALS = {147: 1.0, 242: 0.5}
    """BATTERY_STATUS 1 Hz, HOME_POSITION 0.5 Hz."""

    def __init__(self, port: int, source_system: int = 255, source_component: int = 190,
                 streams: dict | None = None, intervals: dict | None = None, heartbeat_hz: float = 1.0):
        import threading

        from pymavlink import mavutil

        self.mavlink = mavutil.mavlink
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                               source_component=source_component, dialect="ardupilotmega")
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        self.streams = self.DEFAULT_STREAMS if streams is None else streams
        self.intervals = self.DEFAULT_INTERVALS if intervals is None else intervals
        self.heartbeat_hz = heartbeat_hz
        self.counts: dict[str, int] = {}
        self.sources: dict[tuple[int, int], int] = {}
        """(system, component) -> messages received from it."""
        self.params: dict[str, float] = {}
        self.param_count: int | None = None
        self.param_times: list[float | None] = []
        """The vehicle clock of every PARAM_VALUE received (the flood's span)."""
        self.acks: dict[int, int] = {}
        """COMMAND_ACK command -> result, for the commands addressed to us."""
        self.sent = {"HEARTBEAT": 0, "PARAM_REQUEST_LIST": 0, "REQUEST_DATA_STREAM": 0, "COMMAND_LONG": 0}
        self.vehicle: tuple[int, int] | None = None
        self.modes: list[tuple[float | None, int]] = []
        """(vehicle clock s, custom_mode) each time the vehicle's mode changed."""
        self.boot_s: float | None = None
        """The vehicle clock (time_boot_ms / 1000) of the newest timed message."""
        self.texts: list[str] = []
        self.stamps: list[tuple[str, float | None]] = []
        """(type, vehicle clock s) of every message received."""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="second-gcs", daemon=True)

    def start(self) -> "SecondGcs":
        self._thread.start()
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        self.conn.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False

    def wait_vehicle(self, timeout_s: float = 30.0) -> tuple[int, int]:
        """(system, component) of the first autopilot HEARTBEAT heard; RuntimeError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.vehicle is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the second GCS heard no vehicle HEARTBEAT within {timeout_s:.0f} s")
            time.sleep(0.05)
        return self.vehicle

    def rate_hz(self, kind: str, last_s: float = 10.0) -> float:
        """Messages of ``kind`` per vehicle second over the last ``last_s`` of the vehicle clock."""
        with self._lock:
            stamps = [b for k, b in self.stamps if k == kind and b is not None]
        if not stamps:
            return 0.0
        return sum(1 for b in stamps if b > stamps[-1] - last_s) / last_s

    def request_params(self) -> None:
        """PARAM_REQUEST_LIST (again): the vehicle sends every parameter, to every output of the router."""
        self.conn.mav.param_request_list_send(*self.vehicle)
        self.sent["PARAM_REQUEST_LIST"] += 1

    def _send_requests(self) -> None:
        mav, (sysid, compid) = self.conn.mav, self.vehicle
        self.request_params()
        for stream, hz in self.streams.items():
            mav.request_data_stream_send(sysid, compid, stream, int(hz), 1)
            self.sent["REQUEST_DATA_STREAM"] += 1
        for msg_id, hz in self.intervals.items():
            mav.command_long_send(sysid, compid, self.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz,
                                  0, 0, 0, 0, 0)
            self.sent["COMMAND_LONG"] += 1
        self._request_version()

    def _request_version(self) -> None:
        mav, (sysid, compid) = self.conn.mav, self.vehicle
        mav.command_long_send(sysid, compid, self.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                              self.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        mav.command_long_send(sysid, compid, self.mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0,
                              1, 0, 0, 0, 0, 0, 0)
        self.sent["COMMAND_LONG"] += 2

    def _run(self) -> None:
        last_hb, last_version, requested = -math.inf, -math.inf, False
        mav = self.mavlink
        while not self._stop.is_set():
            now = time.monotonic()
            # udpin learns where to send from the first packet it receives
            if self.heartbeat_hz > 0 and now - last_hb >= 1.0 / self.heartbeat_hz and self.conn.clients:
                self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
                self.sent["HEARTBEAT"] += 1
                last_hb = now
            if self.vehicle is not None and not requested:
                self._send_requests()
                requested, last_version = True, now
            elif requested and not self.counts.get("AUTOPILOT_VERSION") and now - last_version >= 2.0 \
                    and self.sent["COMMAND_LONG"] < 20:   # as a GCS retries a command (UDP loses some)
                self._request_version()
                last_version = now
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            while msg is not None:
                self._take(msg)
                msg = self.conn.recv_match(blocking=False)

    def _take(self, msg) -> None:
        kind = msg.get_type()
        if hasattr(msg, "time_boot_ms") and msg.get_srcSystem() == (self.vehicle or (None,))[0]:
            self.boot_s = msg.time_boot_ms / 1000.0
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            self.sources[src] = self.sources.get(src, 0) + 1
            self.stamps.append((kind, self.boot_s))
        if kind == "HEARTBEAT" and msg.type != self.mavlink.MAV_TYPE_GCS \
                and msg.autopilot != self.mavlink.MAV_AUTOPILOT_INVALID:
            if self.vehicle is None:
                self.vehicle = (msg.get_srcSystem(), msg.get_srcComponent())
            if not self.modes or self.modes[-1][1] != msg.custom_mode:
                self.modes.append((self.boot_s, msg.custom_mode))
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = float(msg.param_value)
            self.param_count = msg.param_count
            self.param_times.append(self.boot_s)
        elif kind == "COMMAND_ACK" and msg.target_system == self.conn.mav.srcSystem \
                and msg.target_component == self.conn.mav.srcComponent:
            self.acks[msg.command] = msg.result
        elif kind == "STATUSTEXT":
            self.texts.append(msg.text)
