"""The embedded simulator: ``usv-runtime --mission FILE`` with no ``--link``.

Starts the built-in mock autopilot (``usv-mock-autopilot``) and the world simulator
(``usv-sim-world``) as separate processes on loopback — real UDP MAVLink sockets and a
real Zenoh session, the same code paths as on a boat — flies the mission with the
runtime in this process, then stops them and writes the mission chart (the paper's
Figure 21: track coloured by active module) and the figures of the run.

The simulators are other processes, not imports: the deployable runtime never imports
the simulator package (docs/interfaces.md, direction of imports).
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from runtime import constants as C
from runtime.children import die_with_parent, stop_process
from runtime.plot import mission_chart
from runtime.recording.recorder import RecordingError, TruthFeed, close_recording, open_recording
from runtime.fly import fly
from runtime.settings import EXIT_BAD_INPUT, RunSettings

DEFAULT_SPEEDUP = 5.0


def check_fault_spec(module: str, spec: str) -> str | None:
    """Parse a fault spec with the simulator's own parser (``python -m MODULE --check SPEC``,
    a process: the runtime never imports the simulator), so a typo fails before anything
    starts; returns the parser's complaint, or None."""
    proc = subprocess.run([sys.executable, "-m", module, "--check", spec], capture_output=True, text=True)
    return None if proc.returncode == 0 else (proc.stderr.strip() or f"{module} refused {spec!r}")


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


def orbit_cross_track(track, plan_xy, radii) -> dict:
    """Cross-track error |d − R| while the circle module steers and the boat is on the orbit
    band after its first quarter lap around each buoy (the steady orbit)."""
    errs = []
    for bx, r in zip(plan_xy, radii):
        d = np.array([math.hypot(x - bx[0], y - bx[1]) - r for x, y, _t, m in track if m == "circle"])
        if d.size == 0:
            continue
        band = np.flatnonzero(np.abs(d) <= C.ORBIT_TOLERANCE_M)
        if band.size:
            steady = d[band[0] + max(1, band.size // 4):]
            errs.extend(steady[np.abs(steady) <= 2.0].tolist())
    if not errs:
        return {"rms_m": None, "max_m": None}
    e = np.asarray(errs)
    return {"rms_m": float(np.sqrt(np.mean(e**2))), "max_m": float(np.max(np.abs(e)))}


def near_own_track(obstacle_track, runtime_track, within_m: float = 20.0) -> np.ndarray:
    """The part of an obstacle's (t, x, y) track within ``within_m`` of the own ship at the same time
    (an obstacle keeps sailing after the encounter; the chart shows the encounter)."""
    if not obstacle_track or not runtime_track:
        return np.zeros((0, 2))
    own = np.array([(t, x, y) for x, y, t, _m in runtime_track])
    obs = np.asarray(obstacle_track, dtype=float)[:, :3]
    ox = np.interp(obs[:, 0], own[:, 0], own[:, 1])
    oy = np.interp(obs[:, 0], own[:, 0], own[:, 2])
    keep = np.hypot(obs[:, 1] - ox, obs[:, 2] - oy) <= within_m
    return obs[keep, 1:3]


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
        if kill:
            self.mock.kill()
            self.mock.wait()
        else:
            stop_process(self.mock)
        self.start_mock()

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
    """Fly ``mission`` in the embedded simulator; ``args``: the simulator's flags of ``usv-runtime``."""
    out_dir = Path(args.out_dir or "out")
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="usv-embedded-"))
    scenario = Path(args.scenario) if args.scenario else default_scenario(Path(args.mission), work)
    speedup = float(args.speedup or DEFAULT_SPEEDUP)
    link_faults, radar_faults = args.link_faults or "", args.radar_faults or ""
    for spec, module in ((link_faults, "sitl.fault_proxy"), (radar_faults, "sitl.radar_faults")):
        problem = check_fault_spec(module, spec) if spec else None
        if problem:
            print(f"usv-runtime: {problem}", file=sys.stderr)
            return EXIT_BAD_INPUT
    log_path = settings.log or out_dir / "mission-log.jsonl"
    if settings.log is None and log_path.exists():
        log_path.unlink()
    try:   # always recorded, to --record or the output folder
        recorder = open_recording(args.record or out_dir / "mission.mcap", args.foxglove)
    except RecordingError as e:
        print(f"usv-runtime: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    sim = EmbeddedWorld(scenario, work, speedup, args.hull or "ours", link_faults, radar_faults,
                        mock_args=tuple(a for kv in args.hull_param for a in ("--hull-param", kv)))
    faults = "; ".join(f for f in (link_faults and f"link faults {link_faults}",
                                   radar_faults and f"radar faults {radar_faults}") if f)
    print(f"usv-runtime: embedded simulator at {speedup:g}x: mock autopilot -> udp 127.0.0.1:{sim.p_runtime}"
          f"{' via the fault proxy' if link_faults else ''}, world {scenario} -> zenoh {sim.zenoh_endpoint}"
          + (f" ({faults})" if faults else ""))
    sim.start()
    t0 = time.monotonic()
    runner_box = {}
    truth = None
    try:
        try:   # the world's truth, live; without it the recording takes it from the world's record
            truth = TruthFeed(recorder, sim.zenoh_endpoint)
        except Exception as e:   # zenoh's own errors: a recording never stops the mission
            print(f"usv-runtime: warning: the world's truth is not recorded live ({e})", file=sys.stderr)
        code = fly(embedded_settings(settings, sim, log_path), mission, policies, runner_box=runner_box,
                   recorder=recorder)
    finally:
        if truth is not None:
            truth.close()
        sim.stop()
        recorder.put_world(sim.record())   # the closest approaches, from the world's record at the end
        close_recording(recorder)
    wall = time.monotonic() - t0
    if link_faults:
        proxy_lines = [ln for ln in sim.log_text("proxy").splitlines() if "to runtime" in ln]
        if proxy_lines:
            print(f"usv-runtime: fault proxy: {proxy_lines[-1].partition(': ')[2]}")
    runner = runner_box.get("runner")
    if runner is None or not runner.track:
        print(f"usv-runtime: the embedded run produced no track (exit {code}); simulator logs in {work}")
        return code
    report_mission(runner, sim.record(), code, out_dir, log_path, Path(args.mission), speedup, wall)
    return code


def report_mission(runner, record: dict, code: int, out_dir: Path, log_path: Path, mission_path: Path,
                   speedup: float, wall: float) -> None:
    """The mission chart (the paper's Figure 21: track coloured by module), the figures file and
    their summary lines, from the runner's track and the world simulator's truth."""
    plan = runner.plan
    obstacles = [near_own_track(o.get("track", []), runtime_track=runner.track) for o in record.get("obstacles", [])]
    closest = {o.get("id"): (o.get("closest_approach") or {}).get("surface_m") for o in record.get("obstacles", [])}
    closest_buoy = {b.get("id"): (b.get("closest_approach") or {}).get("surface_m") for b in record.get("buoys", [])}
    # contact: an obstacle's or buoy's surface inside the own ship's safety radius R_usv (the
    # training's collision rule)
    contacts = sorted(k for k, v in {**closest, **closest_buoy}.items() if v is not None and v < C.SAFETY_RADIUS_M)
    xt = orbit_cross_track(runner.track, plan.buoy_xy, plan.orbit_radius_m)
    switches = list(runner.summary.get("switches", [])) if runner.summary else []
    keep_out_turns = runner.summary.get("keep_out_turns", 0) if runner.summary else 0
    mission_time_s = runner.track[-1][2] - runner.track[0][2]
    lines = [f"exit {code}; mission time {mission_time_s:.1f} s (vehicle clock, {speedup:g}x, "
             f"{wall:.0f} s wall); module switches {max(len(switches) - 1, 0)}; keep-out turns {keep_out_turns}",
             "closest approach (surface to own-ship centre): "
             + ", ".join(f"{k} {v:.2f} m" if v is not None else f"{k} never spawned" for k, v in closest.items())
             + "".join(f", buoy {k} {v:.2f} m" for k, v in closest_buoy.items() if v is not None)
             + (f"; orbit cross-track RMS {xt['rms_m']:.3f} m, max {xt['max_m']:.3f} m" if xt["rms_m"] is not None else "")]
    chart = mission_chart([(x, y, m) for x, y, _t, m in runner.track],
                          [(bid, *xy, r) for bid, xy, r in zip(plan.buoy_ids, plan.buoy_xy, plan.orbit_radius_m)],
                          plan.home_xy, obstacles=obstacles,
                          title=f"usv-runtime, embedded simulator: {mission_path.name}", lines=lines)
    png = out_dir / "mission.png"
    chart.save(png)
    figures = {"exit_code": code, "mission_time_s": mission_time_s, "wall_s": wall,
               "speedup": speedup, "module_switches": max(len(switches) - 1, 0), "switches": switches,
               "keep_out_turns": keep_out_turns,
               "closest_approach_m": closest, "closest_buoy_m": closest_buoy, "contacts": contacts,
               "orbit_cross_track": xt, "png": str(png), "log": str(log_path)}
    (out_dir / "mission-figures.json").write_text(json.dumps(figures, indent=2, default=str))
    for line in lines:
        print(f"usv-runtime: {line}")
    print(f"usv-runtime: wrote {png}, {log_path} and {out_dir / 'mission-figures.json'}")
