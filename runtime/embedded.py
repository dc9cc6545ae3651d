"""The embedded simulator: ``usv-runtime --mission FILE`` with no ``--link``.

Starts the built-in mock autopilot (``usv-mock-autopilot``) and the world simulator
(``usv-sim-world``) as separate processes on loopback — real UDP MAVLink sockets and a
real Zenoh session, the same code paths as on a boat — flies the mission with the
runtime in this process, then stops them and writes the mission chart (the paper's
Figure 21: track coloured by active module) and the figures of the run.

The simulators are other processes, not imports: the deployable runtime never imports
the simulator package (docs/interfaces.md, direction of imports).

Each run writes into a folder of its own, ``<--out-dir>/<UTC time>/`` (``-2``… when that second
is taken; ``<--out-dir>/latest`` links to the newest): nothing is overwritten. A run that did
not complete says so in its figures (``outcome``) and chart title and keeps the simulators'
logs; the temporary folder (``usv-embedded-*``) goes on every exit. The scenario is checked
with ``usv-sim-world --check`` before anything starts; a simulator process that ends during
the run stops it within :data:`WATCH_PERIOD_S`, its last lines printed: exit 2 when it refused
its input (its own exit 2), else 3.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import gc
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from runtime.children import die_with_parent, stop_process
from runtime.run_report import report_mission, run_outcome, write_json
from runtime.recording.recorder import RecordingError, TruthFeed, close_recording, open_recording
from runtime.fly import fly
from runtime.interrupt import Interrupted
from runtime.settings import EXIT_BAD_INPUT, EXIT_OK, EXIT_VEHICLE, RunSettings

DEFAULT_SPEEDUP = 5.0
WATCH_PERIOD_S = 0.2
"""How often the simulator processes are polled during a run."""
CHILD_NAMES = {"world": "the world simulator (usv-sim-world)", "mock": "the mock autopilot (usv-mock-autopilot)",
               "proxy": "the fault proxy (usv-fault-proxy)"}


def simulator_check(module: str, *args: str) -> str | None:
    """Check input with the simulator's own checker (``python -m MODULE --check ARGS``, a process:
    the runtime never imports the simulator), so a typo fails before anything starts; returns
    the checker's complaint, or None."""
    proc = subprocess.run([sys.executable, "-m", module, "--check", *args], capture_output=True, text=True)
    return None if proc.returncode == 0 else (proc.stderr.strip() or f"{module} refused {' '.join(args)!r}")


def checked_inputs(scenario: Path, link_faults: str, radar_faults: str) -> str | None:
    """The fault specs' and the scenario's first complaint, or None."""
    for module, args in (("sitl.fault_proxy", (link_faults,)), ("sitl.radar_faults", (radar_faults,)),
                         ("sitl.world_sim", ("--scenario", str(scenario)))):
        if args[-1] and (problem := simulator_check(module, *args)):
            return problem if module != "sitl.world_sim" else f"invalid scenario, nothing started:\n{problem}"
    return None


def new_run_dir(parent: Path, now: float | None = None) -> Path:
    """Create and return ``parent/<UTC time>`` (e.g. ``20261224T043012Z``), ``-2``, ``-3``… after
    the time when that folder exists: never one that exists."""
    parent.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(now))
    n = 1
    while True:
        path = parent / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            n += 1


def point_latest(run_dir: Path) -> None:
    """Point ``<parent>/latest`` at ``run_dir`` (a relative link, replaced atomically); a
    warning where it cannot be."""
    link = run_dir.parent / "latest"
    tmp = run_dir.parent / f".latest-{os.getpid()}"
    try:
        tmp.unlink(missing_ok=True)
        os.symlink(run_dir.name, tmp, target_is_directory=True)
        os.replace(tmp, link)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        print(f"usv-runtime: warning: {link} not updated ({e.strerror or e})", file=sys.stderr)


@dataclass(frozen=True)
class ChildFailure:
    """A simulator process that ended during the run: its name (``world``, ``mock``, ``proxy``),
    its exit status (negative: the signal that killed it) and the last lines of its output."""
    name: str
    status: int
    last_lines: tuple[str, ...]

    @property
    def headline(self) -> str:
        how = (f"was killed by {signal.Signals(-self.status).name}" if self.status < 0
               else f"exited with code {self.status}")
        return f"{CHILD_NAMES.get(self.name, self.name)} {how}"

    @property
    def exit_code(self) -> int:
        """usv-runtime's exit code: 2 when the child refused its input (its exit 2), else 3."""
        return EXIT_BAD_INPUT if self.status == EXIT_BAD_INPUT else EXIT_VEHICLE


class ChildExited(Interrupted):
    """A simulator process ended: raised in the main thread by :func:`watching` (SIGUSR1), so
    every stage stops as it does on Ctrl-C."""

    def __init__(self, failure: ChildFailure):
        BaseException.__init__(self, failure.headline)
        self.signum, self.failure = int(signal.SIGUSR1), failure


@contextlib.contextmanager
def watching(sim: "EmbeddedWorld", period_s: float = WATCH_PERIOD_S):
    """Within the block, a simulator process that ends raises :class:`ChildExited` in this (the
    main) thread within ``period_s``; the dict yielded holds it as ``failure`` afterwards. Off
    the main thread (no signal handlers there) it only watches."""
    box: dict = {}
    stop = threading.Event()
    main = threading.main_thread() is threading.current_thread()
    ident = threading.get_ident()

    def on_signal(_signum, _frame):
        if not stop.is_set() and "failure" in box and not box.get("raised"):
            box["raised"] = True
            raise ChildExited(box["failure"])

    def watch():
        while not stop.wait(period_s):
            failure = sim.exited()
            if failure is not None:
                box["failure"] = failure
                if main:
                    signal.pthread_kill(ident, signal.SIGUSR1)
                return

    previous = signal.signal(signal.SIGUSR1, on_signal) if main else None
    thread = threading.Thread(target=watch, name="embedded-watch", daemon=True)
    thread.start()
    try:
        yield box
    finally:
        stop.set()
        thread.join()
        if main:
            signal.signal(signal.SIGUSR1, previous)


class FirstSample:
    """The recorder as :class:`TruthFeed` sees it; ``seen`` set by the world's first tick."""

    def __init__(self, recorder):
        self.recorder, self.seen = recorder, threading.Event()

    def put_truth(self, payload: bytes) -> None:
        self.seen.set()
        self.recorder.put_truth(payload)


def free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def default_scenario(mission_path: Path, work_dir: Path) -> Path:
    """The scenario next to the mission that flies it (``scenario_*.yaml`` whose ``mission:``
    is this file), else a world with the mission's buoys and no traffic."""
    for candidate in sorted(mission_path.parent.glob("scenario*.yaml")):
        try:
            data = yaml.safe_load(candidate.read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        ref = data.get("mission") if isinstance(data, dict) else None
        if ref and (candidate.parent / ref).resolve() == mission_path.resolve():
            return candidate
    path = work_dir / "scenario.yaml"
    path.write_text(yaml.safe_dump({"mission": str(mission_path.resolve())}))
    return path


def scenario_wind(path: Path) -> tuple[float, float]:
    """(speed m/s, towards compass degrees) of a scenario file's wind, (0, 0) if none."""
    data = yaml.safe_load(path.read_text()) or {}
    wind = data.get("wind") or {}
    if "towards_deg" in wind:
        return float(wind.get("speed_mps", 0.0)), float(wind["towards_deg"])
    if "from_deg" in wind:
        return float(wind.get("speed_mps", 0.0)), (float(wind["from_deg"]) + 180.0) % 360.0
    return 0.0, 0.0


class EmbeddedWorld:
    """The simulated boat and world as processes on loopback: the mock autopilot, the world
    simulator and — with link faults — the fault-injecting proxy between the mock and the
    runtime (the world simulator's own MAVLink link stays clean: it plays the radar, not the
    radio). The runtime connects to :attr:`link` and :attr:`zenoh_endpoint`."""

    def __init__(self, scenario: Path, work_dir: Path, speedup: float = DEFAULT_SPEEDUP, hull: str = "ours",
                 link_faults: str = "", radar_faults: str = "", mock_args: tuple[str, ...] = ()):
        self.scenario, self.work, self.speedup, self.hull = Path(scenario), Path(work_dir), float(speedup), hull
        self.link_faults, self.radar_faults, self.mock_args = link_faults, radar_faults, tuple(mock_args)
        self.p_runtime, self.p_world, self.z_port = free_port(), free_port(), free_port(socket.SOCK_STREAM)
        self.p_proxy = free_port() if link_faults else None
        self.link = f"udpin:127.0.0.1:{self.p_runtime}"
        self.zenoh_endpoint = f"tcp/127.0.0.1:{self.z_port}"
        self.record_path = self.work / "world.json"
        self.env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.mock = self.world = self.proxy = None
        self.mock_starts = 0
        self._lock = threading.Lock()   # a restarted autopilot is not an ended one (:meth:`exited`)

    def _spawn(self, cmd, name):
        return subprocess.Popen(cmd, stdout=open(self.work / f"{name}.log", "a"), stderr=subprocess.STDOUT, env=self.env,
                                preexec_fn=die_with_parent())

    def start_mock(self) -> None:
        wind_speed, wind_towards = scenario_wind(self.scenario)
        to_runtime = self.p_proxy if self.p_proxy is not None else self.p_runtime
        cmd = [sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{to_runtime}",
               "--out", f"udpout:127.0.0.1:{self.p_world}", "--speedup", f"{self.speedup:g}",
               "--wind", f"{wind_speed:g},{(wind_towards + 180.0) % 360.0:g}", "--hull", self.hull, *self.mock_args]
        self.mock = self._spawn(cmd, "mock")
        self.mock_starts += 1

    def start(self) -> "EmbeddedWorld":
        if self.p_proxy is not None:
            self.proxy = self._spawn([sys.executable, "-m", "sitl.fault_proxy", "--listen", f"127.0.0.1:{self.p_proxy}",
                                      "--forward", f"127.0.0.1:{self.p_runtime}", "--faults", self.link_faults,
                                      "--time-scale", f"{self.speedup:g}"], "proxy")
        self.start_mock()
        world_cmd = [sys.executable, "-m", "sitl.world_sim", "--scenario", str(self.scenario), "--link",
                     f"udpin:127.0.0.1:{self.p_world}", "--zenoh-listen", self.zenoh_endpoint, "--record",
                     str(self.record_path), "--quiet"]
        if self.radar_faults:
            world_cmd += ["--radar-faults", self.radar_faults]
        self.world = self._spawn(world_cmd, "world")
        return self

    def restart_mock(self, kill: bool = True) -> None:
        """Stop the autopilot (SIGKILL: a crash; else SIGINT) and boot a new one on the same ports."""
        with self._lock:
            if kill:
                self.mock.kill()
                self.mock.wait()
            else:
                stop_process(self.mock)
            self.start_mock()

    def exited(self) -> ChildFailure | None:
        """The first simulator process that has ended, or None while all run."""
        with self._lock:
            for proc, name in ((self.world, "world"), (self.mock, "mock"), (self.proxy, "proxy")):
                if proc is not None and (status := proc.poll()) is not None:
                    return ChildFailure(name, status, self.last_lines(name))
        return None

    def last_lines(self, name: str, n: int = 8) -> tuple[str, ...]:
        return tuple([ln for ln in self.log_text(name).splitlines() if ln.strip()][-n:])

    def keep_logs(self, folder: Path) -> list[Path]:
        """Copy the simulators' logs into ``folder``; the copies."""
        logs = [self.work / f"{name}.log" for name in ("world", "mock", "proxy")]
        return [Path(shutil.copy(log, folder / log.name)) for log in logs if log.exists()]

    def stop(self) -> None:
        for proc, name in ((self.world, "world"), (self.mock, "mock"), (self.proxy, "proxy")):
            if proc is not None:
                stop_process(proc)

    def log_text(self, name: str) -> str:
        path = self.work / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def record(self) -> dict:
        return json.loads(self.record_path.read_text()) if self.record_path.exists() else {}


def embedded_settings(settings: RunSettings, sim: EmbeddedWorld, log_path: Path) -> RunSettings:
    """The run's settings for the embedded world: its link and radar endpoint, armed, the log
    in the output folder. The runtime is told nothing of the simulated hull: it finds out how
    the boat steers as on a real one (a ``--vehicle`` profile, or identified in flight)."""
    return replace(settings, link=sim.link, zenoh_connect=(*settings.zenoh_connect, sim.zenoh_endpoint), arm=True,
                   log=log_path)


def run_embedded(settings: RunSettings, args, mission, policies) -> int:
    """Fly ``mission`` in the embedded simulator; ``args``: the simulator's flags of ``usv-runtime``.
    The temporary folder goes whatever ends the run (a second Ctrl-C in the clean-up: at exit)."""
    work = Path(tempfile.mkdtemp(prefix="usv-embedded-"))
    remove = functools.partial(shutil.rmtree, work, ignore_errors=True)
    atexit.register(remove)
    try:
        return _run_embedded(settings, args, mission, policies, work)
    finally:
        remove()
        atexit.unregister(remove)


def _run_embedded(settings: RunSettings, args, mission, policies, work: Path) -> int:
    scenario = Path(args.scenario) if args.scenario else default_scenario(Path(args.mission), work)
    speedup = float(args.speedup or DEFAULT_SPEEDUP)
    link_faults, radar_faults = args.link_faults or "", args.radar_faults or ""
    if problem := checked_inputs(scenario, link_faults, radar_faults):
        print(f"usv-runtime: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    run_dir = new_run_dir(Path(args.out_dir or "out"))
    log_path = settings.log or run_dir / "mission-log.jsonl"
    record_path = args.record or run_dir / "mission.mcap"
    try:   # always recorded, to --record or the run folder
        recorder = open_recording(record_path, args.foxglove)
    except RecordingError as e:
        print(f"usv-runtime: {e}", file=sys.stderr)
        with contextlib.suppress(OSError):
            run_dir.rmdir()   # nothing ran: no folder
        return EXIT_BAD_INPUT
    point_latest(run_dir)
    sim = EmbeddedWorld(scenario, work, speedup, args.hull or "ours", link_faults, radar_faults,
                        mock_args=tuple(a for kv in args.hull_param for a in ("--hull-param", kv)))
    faults = "; ".join(f for f in (link_faults and f"link faults {link_faults}",
                                   radar_faults and f"radar faults {radar_faults}") if f)
    print(f"usv-runtime: embedded simulator at {speedup:g}x: mock autopilot -> udp 127.0.0.1:{sim.p_runtime}"
          f"{' via the fault proxy' if link_faults else ''}, world {scenario} -> zenoh {sim.zenoh_endpoint}"
          + (f" ({faults})" if faults else ""))
    t0 = time.monotonic()
    runner_box: dict = {}
    truth = None
    code = EXIT_VEHICLE
    watch: dict = {}
    try:
        try:
            with watching(sim) as watch:
                sim.start()
                first = FirstSample(recorder)
                try:   # the world's truth, live; without it the recording takes it from the world's record
                    truth = TruthFeed(first, sim.zenoh_endpoint)
                except Exception as e:   # zenoh's own errors: a recording never stops the mission
                    print(f"usv-runtime: warning: the world's truth is not recorded live ({e})", file=sys.stderr)
                else:   # the world up before the preflight waits on its radar (a child's end interrupts this)
                    first.seen.wait(settings.radar_timeout_s)
                code = fly(embedded_settings(settings, sim, log_path), mission, policies, runner_box=runner_box,
                           recorder=recorder)
        except ChildExited:
            pass   # watch["failure"] says which
        except Interrupted as e:   # before the mission's loop (which returns 128 + signal itself)
            print(f"usv-runtime: {e}: stopped", file=sys.stderr)
            code = 128 + e.signum
    finally:
        if truth is not None:
            truth.close()
        sim.stop()
        recorder.put_world(sim.record())   # the closest approaches, from the world's record at the end
        close_recording(recorder)
    gc.collect()   # what an interrupted stage held (a Zenoh session) released: its threads end
    wall = time.monotonic() - t0
    if (failure := watch.get("failure")) is not None:
        code = failure.exit_code
        print("\n  ".join((f"usv-runtime: {failure.headline}, ending the run (exit {code}):", *failure.last_lines)),
              file=sys.stderr)
    if link_faults:
        proxy_lines = [ln for ln in sim.log_text("proxy").splitlines() if "to runtime" in ln]
        if proxy_lines:
            print(f"usv-runtime: fault proxy: {proxy_lines[-1].partition(': ')[2]}")
    kept = sim.keep_logs(run_dir) if code != EXIT_OK else []
    runner = runner_box.get("runner")
    if runner is None or not runner.track:
        outcome, detail = run_outcome(code, failure)
        write_json(run_dir / "mission-figures.json",
                   {"exit_code": code, "outcome": outcome, "outcome_detail": detail, "wall_s": wall,
                    "speedup": speedup, "log": str(log_path), "recording": str(record_path),
                    "simulator_logs": [str(p) for p in kept]})
        print(f"usv-runtime: the embedded run produced no track (exit {code})"
              + (f"; simulator logs in {run_dir}" if kept else ""))
    else:
        report_mission(runner, sim.record(), code, run_dir, log_path, Path(args.mission), speedup, wall,
                       failure=failure, record_path=record_path, kept=kept)
    print(f"usv-runtime: run folder {run_dir} ({run_dir.parent / 'latest'})")
    return code

