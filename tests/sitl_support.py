"""Shared helpers of the ArduRover SITL tests (tests/test_sitl_*.py).

* :func:`require_sitl`: skip with the launcher's reason when no binary or parameter files;
* :func:`processes` / :func:`leftovers`: what a test left running (read from /proc);
* :func:`spawn` / :func:`stop_process`: child processes that die with the test process;
* :func:`fly_on_sitl`: ArduRover SITL + ``usv-sim-world`` + ``usv-runtime``, each on its own
  free ports, returning the runtime's log and the world simulator's truth (:class:`MissionRun`).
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
from runtime.embedded import free_port, orbit_cross_track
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
                during=None) -> MissionRun:
    """ArduRover SITL (own instance, ``SITL_SPEEDUP``), ``usv-sim-world`` on SERIAL1 and
    ``usv-runtime`` on SERIAL0 (or ``link`` = (its connection, SITL ``--serialN`` devices)),
    each Zenoh endpoint on its own free port; ``during(log_path)`` is called every 0.2 s while
    the runtime runs. Bounded by ``wall_timeout_s``; SITL dying mid-run raises ``SitlExited``."""
    work.mkdir(parents=True, exist_ok=True)
    mission = anchored_mission(Path(mission).resolve(), work)
    scenario = anchored_scenario(scenario, mission, work)
    log_path, record_path = work / "runtime-log.jsonl", work / "world.json"
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    connection, serial = link if link is not None else (None, {})
    world = runtime = None
    t0 = time.monotonic()
    with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=work / "sitl", params=sitl_params, serial=serial) as sitl:
        try:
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
