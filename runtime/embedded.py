"""The embedded simulator: ``usv-runtime --mission FILE`` with no ``--link``.

Starts the built-in mock autopilot (``usv-mock-autopilot``) and the world simulator
(``usv-sim-world``) as separate processes on loopback — real UDP MAVLink sockets and a
real Zenoh session, the same code paths as on a boat — flies the mission with the
runtime in this process, then stops them and writes the mission chart (the paper's
Figure 21: track coloured by active module) and the figures of the run.

The simulators are other processes, not imports: the deployable runtime never imports
the simulator package (DESIGN.md, direction of imports).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from runtime import constants as C

DEFAULT_SPEEDUP = 5.0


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


def _stop(proc: subprocess.Popen, name: str, timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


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


def run_embedded(args, mission, policies) -> int:
    from runtime.app import fly
    from runtime.plot import mission_chart

    out_dir = Path(getattr(args, "out_dir", None) or "out")
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="usv-embedded-"))
    scenario = Path(args.scenario) if getattr(args, "scenario", None) else default_scenario(args.mission, work)
    speedup = float(getattr(args, "speedup", None) or DEFAULT_SPEEDUP)
    wind_speed, wind_towards = scenario_wind(scenario)
    p_runtime, p_world, z_port = free_port(), free_port(), free_port(socket.SOCK_STREAM)
    record_path = work / "world.json"
    log_path = args.log or out_dir / "mission-log.jsonl"
    if args.log is None and log_path.exists():
        log_path.unlink()
    args.log = log_path
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    mock_cmd = [sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{p_runtime}",
                "--out", f"udpout:127.0.0.1:{p_world}", "--speedup", f"{speedup:g}",
                "--wind", f"{wind_speed:g},{(wind_towards + 180.0) % 360.0:g}", "--hull", getattr(args, "hull", None) or "ours"]
    world_cmd = [sys.executable, "-m", "sitl.world_sim", "--scenario", str(scenario), "--link",
                 f"udpin:127.0.0.1:{p_world}", "--zenoh-listen", f"tcp/127.0.0.1:{z_port}", "--record",
                 str(record_path), "--quiet"]
    print(f"usv-runtime: embedded simulator at {speedup:g}x: mock autopilot -> udp 127.0.0.1:{p_runtime}, "
          f"world {scenario} -> zenoh tcp/127.0.0.1:{z_port}")
    mock = subprocess.Popen(mock_cmd, stdout=open(work / "mock.log", "w"), stderr=subprocess.STDOUT, env=env)
    world = subprocess.Popen(world_cmd, stdout=open(work / "world.log", "w"), stderr=subprocess.STDOUT, env=env)
    args.link = f"udpin:127.0.0.1:{p_runtime}"
    args.zenoh_connect = list(args.zenoh_connect) + [f"tcp/127.0.0.1:{z_port}"]
    args.arm = True
    if getattr(args, "hull", None) == "ardurover" and args.rudder_filter is None:
        args.rudder_filter = 0.6  # the lag-free SITL motorboat needs the steering actuator lag (runtime/actuation.py)
    t0 = time.monotonic()
    runner_box = {}
    try:
        code = fly(args, mission, policies, None, runner_box=runner_box)
    finally:
        _stop(world, "world")
        _stop(mock, "mock")
    wall = time.monotonic() - t0
    runner = runner_box.get("runner")
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    if runner is None or not runner.track:
        print(f"usv-runtime: the embedded run produced no track (exit {code}); simulator logs in {work}")
        return code
    plan = runner.plan
    obstacles = [near_own_track(o.get("track", []), runtime_track=runner.track) for o in record.get("obstacles", [])]
    closest = {o.get("id"): (o.get("closest_approach") or {}).get("surface_m") for o in record.get("obstacles", [])}
    xt = orbit_cross_track(runner.track, plan.buoy_xy, plan.orbit_radius_m)
    switches = [s for s in runner.summary.get("switches", [])] if runner.summary else []
    lines = [f"exit {code}; mission time {runner.track[-1][2] - runner.track[0][2]:.1f} s (vehicle clock, {speedup:g}x, "
             f"{wall:.0f} s wall); module switches {max(len(switches) - 1, 0)}",
             "closest approach (surface to own-ship centre): "
             + ", ".join(f"{k} {v:.2f} m" if v is not None else f"{k} never spawned" for k, v in closest.items())
             + (f"; orbit cross-track RMS {xt['rms_m']:.3f} m, max {xt['max_m']:.3f} m" if xt["rms_m"] is not None else "")]
    chart = mission_chart([(x, y, m) for x, y, _t, m in runner.track],
                          [(bid, *xy, r) for bid, xy, r in zip(plan.buoy_ids, plan.buoy_xy, plan.orbit_radius_m)],
                          plan.home_xy, obstacles=obstacles,
                          title=f"usv-runtime, embedded simulator: {Path(args.mission).name}", lines=lines)
    png = out_dir / "mission.png"
    chart.save(png)
    figures = {"exit_code": code, "mission_time_s": runner.track[-1][2] - runner.track[0][2], "wall_s": wall,
               "speedup": speedup, "module_switches": max(len(switches) - 1, 0), "switches": switches,
               "closest_approach_m": closest, "orbit_cross_track": xt, "png": str(png), "log": str(log_path)}
    (out_dir / "mission-figures.json").write_text(json.dumps(figures, indent=2, default=str))
    for line in lines:
        print(f"usv-runtime: {line}")
    print(f"usv-runtime: wrote {png}, {log_path} and {out_dir / 'mission-figures.json'}")
    return code
