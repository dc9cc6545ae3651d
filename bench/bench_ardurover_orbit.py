"""Orbit accuracy on ArduRover SITL: ours beside ArduRover's own CIRCLE mode and NAV_LOITER_TURNS.

On one ArduRover SITL run per wave setting (motorboat frame, instance 7 by default), an orbit
of R = 5 m at about 2 m/s is flown clockwise and counter-clockwise three ways:

* **ours**: ``usv-runtime`` flying a one-buoy mission (``direction: cw|ccw``, ``laps: 2``) over
  MAVLink (SERIAL2) with ``usv-sim-world`` playing the radar (SERIAL1). The buoy is placed
  18 m ahead of the boat; the mission ends back where the boat started.
* **CIRCLE**: ArduRover's CIRCLE mode (CIRC_RADIUS 5, CIRC_SPEED 2, CIRC_DIR 0 cw / 1 ccw)
  engaged from HOLD with the boat at rest. Rover/mode_circle.cpp (``ModeCircle::_enter``)
  takes the vehicle's position at that moment as the centre and drives out to the edge along
  its heading; the bench takes the centre from the position sample at the vehicle time the
  HEARTBEAT first reports CIRCLE, and reports a least-squares circle fit beside it.
* **LOITER_TURNS**: AUTO flying an uploaded two-item mission (home, MAV_CMD_NAV_LOITER_TURNS at
  ours' buoy: param1 4 turns, param3 ±5 m, negative for ccw), which Rover/mode_auto.cpp runs
  through the same circle controller (``ModeCircle::set_center``). Same centre as ours.

Figures, from the bench's own telemetry link (GLOBAL_POSITION_INT at 25 Hz of vehicle time,
the EKF position every controller steers on; SERIAL0): (a) the cross-track RMS |d − R| over the
whole first lap from the first sample within 1.5 m of the orbit; (b) the RMS from half a lap to
two laps after that moment (steady). Laps are the angle swept about the centre in the requested
sense. The simulator's true position (SIMSTATE) gives the same figures in the JSON.

    python bench/bench_ardurover_orbit.py [--waves off,on] [--repeats 1] [--runtime-args "..."]
        [--json out/ardurover-orbit.json] [--png out/ardurover-orbit.png]

Needs ``ARDUROVER_SITL`` (and ``ARDUROVER_DEFAULTS``); see sitl/ardurover.py. Every SITL and
child process is stopped at the end, on error and on Ctrl-C. About 4 minutes of wall time at
the default speed-up 5 (``--repeats 2``: 7.5 minutes). ``--speedup 10`` gave the same clockwise
figures within 0.02 m but radar-stale ticks on a loaded two-core machine, so 5 stays the default.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import signal
import statistics
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _ardurover_bench as B  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RUNTIME_ARGS = ""
"""Ours flies the bare command: the runtime identifies the boat's steering in flight."""
ROWS = ("ours", "circle", "loiter")
ROW_LABEL = {"ours": "ours (usv-runtime)", "circle": "ArduRover CIRCLE", "loiter": "ArduRover NAV_LOITER_TURNS"}
SENSE = {"cw": -1, "ccw": +1}          # ENU: counter-clockwise is the positive sense
TARGETS = {"whole_lap_rms_m": 0.12, "steady_rms_m": 0.05}
FIGURES = ("whole_lap_rms_m", "whole_lap_floor_m", "steady_rms_m", "steady_max_m", "whole_lap_by_time_rms_m", "steady_by_time_rms_m")
BUOY_AHEAD_M = 18.0


class Interrupted(Exception):
    pass


def _on_signal(signum, _frame):
    raise Interrupted(signal.Signals(signum).name)


# --------------------------------------------------------------------------- one SITL run
class Session:
    """One SITL with the bench's link; flies the rows and keeps every track."""

    def __init__(self, args, waves: bool, work: Path):
        self.args, self.waves, self.work = args, waves, work
        self.sitl = B.Sitl(args.instance, args.speedup, waves, work / "sitl")
        self.vehicle = None
        self.children = []
        self.log = print

    # timeouts: vehicle seconds → wall seconds at this speedup, with slack for a loaded machine
    def wall(self, vehicle_s: float) -> float:
        return 3.0 * vehicle_s / self.args.speedup + 20.0

    def start(self) -> None:
        self.sitl.start()
        self.vehicle = B.Vehicle(f"tcp:127.0.0.1:{self.sitl.ports[0]}")
        v = self.vehicle
        # EKF3 uses GPS from ~42 s of simulated time
        if not v.wait(lambda: v.tel.boot_s > 45.0 and any("using GPS" in x for _t, x in v.tel.texts), self.wall(60)):
            raise RuntimeError("SITL EKF never used GPS")
        for name, value in (("CIRC_RADIUS", self.args.radius), ("CIRC_SPEED", self.args.speed),
                            ("WP_SPEED", self.args.speed)):
            v.set_param(name, value)
        v.set_mode(B.MODES["HOLD"])
        v.arm(self.wall(60))

    def stop(self) -> None:
        for proc in self.children:
            B.stop(proc)
        if self.vehicle is not None:
            self.vehicle.close()
        self.sitl.stop()

    # ---------------------------------------------------------------- helpers
    def settle(self, max_vehicle_s: float = 25.0) -> None:
        """HOLD and wait (bounded) until the boat has all but stopped."""
        v = self.vehicle
        v.set_mode(B.MODES["HOLD"])
        deadline = v.now() + max_vehicle_s
        t_wall = time.monotonic() + self.wall(max_vehicle_s)
        while v.now() < deadline and time.monotonic() < t_wall:
            if v.pose()[2] < 0.15:
                return
            time.sleep(0.2)

    @property
    def lap_time_s(self) -> float:
        return 2 * math.pi * self.args.radius / self.args.speed

    def watch_orbit(self, since_s: float, centre, sense: int, max_vehicle_s: float) -> None:
        """Wait until two laps after band entry (plus a margin) are flown, or three nominal lap times
        have passed since band entry (an orbit that does not progress), bounded."""
        v = self.vehicle
        deadline = since_s + max_vehicle_s
        t_wall = time.monotonic() + self.wall(max_vehicle_s)
        while v.now() < deadline and time.monotonic() < t_wall:
            fig = B.orbit_figures(v.track(since_s), centre, self.args.radius, sense)
            if fig["steady_rms_m"] is not None and fig["laps_flown"] >= 2.1:
                return
            if fig["band_entry_t"] is not None and v.now() - fig["band_entry_t"] >= 3 * self.lap_time_s:
                return
            time.sleep(0.5)

    def row_result(self, kind: str, direction: str, t0: float, t1: float, centre, extra=None) -> dict:
        v, sense = self.vehicle, SENSE[direction]
        track = v.track(t0, t1)
        fig = B.orbit_figures(track, centre, self.args.radius, sense, lap_time_s=self.lap_time_s)
        truth = B.orbit_figures(v.truth(t0, t1), centre, self.args.radius, sense, lap_time_s=self.lap_time_s)
        with v.lock:
            texts = [(round(t, 2), x) for t, x in v.tel.texts if t0 <= t <= t1]
        res = {"row": kind, "direction": direction, "waves": "on" if self.waves else "off", "centre": list(centre),
               **fig, "truth": {k: truth.get(k) for k in FIGURES}, "vehicle_texts": texts,
               "track": track[:, :3].round(3).tolist(), **(extra or {})}
        if fig.get("band_entry_t") is not None and fig.get("steady_end_t") is not None:
            part = track[(track[:, 0] >= fig["band_entry_t"]) & (track[:, 0] <= fig["steady_end_t"]), 1:3]
            res["fit_centre"], res["fit_radius_m"] = B.fit_circle(part) if len(part) > 10 else (None, None)
        self.log(f"    {ROW_LABEL[kind]:28s} {direction:3s}: whole lap {_fig(fig, 'whole_lap')}, "
                 f"steady {_fig(fig, 'steady')} (max {_m(fig['steady_max_m'])}), "
                 f"{_f(fig['speed_mps'], 'm/s')}, {fig['laps_flown']:.2f} laps from band entry", flush=True)
        return res

    # ---------------------------------------------------------------- rows
    def fly_ours(self, direction: str) -> dict:
        v, a = self.vehicle, self.args
        x, y, _sp, _c = v.pose()
        yaw = v.tel.yaw_enu if v.tel.yaw_enu is not None else math.pi / 2
        buoy = (float(x) + BUOY_AHEAD_M * math.cos(yaw), float(y) + BUOY_AHEAD_M * math.sin(yaw))
        run = self.work / f"ours-{direction}-{len(self.children)}"
        run.mkdir(parents=True, exist_ok=True)
        mission = run / "mission.yaml"
        mission.write_text(yaml.safe_dump({
            "origin": {"lat": B.HOME[0], "lon": B.HOME[1]},
            "buoys": [{"id": "B1", "position": {"x": round(float(buoy[0]), 3), "y": round(float(buoy[1]), 3)},
                       "orbit_radius": a.radius, "direction": direction, "laps": 2}]}, sort_keys=False))
        (run / "scenario.yaml").write_text(yaml.safe_dump({"mission": str(mission)}))
        zport = B.free_tcp_port()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        world = B.spawn([sys.executable, "-m", "sitl.world_sim", "--scenario", run / "scenario.yaml", "--link",
                         f"tcp:127.0.0.1:{self.sitl.ports[1]}", "--zenoh-listen", f"tcp/127.0.0.1:{zport}",
                         "--record", run / "world.json", "--quiet"], run / "world.log", cwd=ROOT, env=env)
        self.children.append(world)
        cmd = [sys.executable, "-m", "runtime.app", "--mission", mission, "--link",
               f"tcp:127.0.0.1:{self.sitl.ports[2]}", "--arm", "--zenoh-connect", f"tcp/127.0.0.1:{zport}",
               "--log", run / "log.jsonl", "--max-mission-time", str(a.max_mission_s), *shlex.split(a.runtime_args)]
        t0 = v.now()
        runtime = B.spawn(cmd, run / "runtime.log", cwd=ROOT, env=env)
        self.children.append(runtime)
        try:
            code = runtime.wait(self.wall(a.max_mission_s + 60))
        except Exception:  # noqa: BLE001 - TimeoutExpired: stop it below and record no exit code
            code = None
        B.stop(runtime)
        B.stop(world)
        t1 = v.now()
        log_fig = None
        try:
            rows = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines() if ln.strip()]
            tr = np.array([(r["t"], r["x"], r["y"]) for r in rows if r.get("x") is not None], float)
            log_fig = (B.orbit_figures(tr, buoy, a.radius, SENSE[direction], lap_time_s=self.lap_time_s)
                       if len(tr) else None)
            events = [(round(r["t"], 2), r["event"]) for r in rows if "event" in r and isinstance(r.get("t"), float)]
            blind = sum(1 for r in rows if r.get("module") == "blind")
        except (OSError, ValueError, KeyError):
            events, blind = [], None
        res = self.row_result("ours", direction, t0, t1, buoy, {
            "exit_code": code, "command": [str(c) for c in cmd], "runtime_log": str(run / "log.jsonl"),
            "runtime_events": events, "blind_ticks": blind,
            "re_approaches": sum("re-approaching" in e for _t, e in events),
            "keep_out_turns": sum(e.startswith("keep-out: the") for _t, e in events),
            "from_runtime_log": None if log_fig is None else {k: log_fig.get(k) for k in FIGURES}})
        self.log(f"      usv-runtime exit {code}; blind ticks {blind}, re-approaches {res['re_approaches']}, "
                 f"keep-out turns {res['keep_out_turns']}")
        if code != 0:
            tail = (run / "runtime.log").read_text(errors="replace")[-600:]
            self.log(f"      usv-runtime exit {code}; {run / 'runtime.log'}:\n{tail}")
        self.settle()
        return res

    def fly_loiter(self, direction: str, centre) -> dict:
        v, a, M = self.vehicle, self.args, B.MAV
        lat, lon = B.geodetic(*centre)
        radius = a.radius if direction == "cw" else -a.radius
        v.upload_mission([
            (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, 0, 0, 0, 0, B.HOME[0], B.HOME[1], 0),
            (M.MAV_CMD_NAV_LOITER_TURNS, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 4, 0, radius, 0, lat, lon, 0)])
        v.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
        t0 = v.now()
        v.set_mode(B.MODES["AUTO"])
        self.watch_orbit(t0, centre, SENSE[direction], a.max_row_s)
        t1 = v.now()
        self.settle()
        return self.row_result("loiter", direction, t0, t1, centre,
                               {"mission": f"NAV_LOITER_TURNS turns 4, radius {radius:g} m at {lat:.7f}, {lon:.7f}"})

    def fly_circle(self, direction: str) -> dict:
        v, a = self.vehicle, self.args
        v.set_param("CIRC_DIR", 0 if direction == "cw" else 1)
        n_modes = len(v.tel.modes)
        v.set_mode(B.MODES["CIRCLE"])
        with v.lock:
            t_eng = next((t for t, m in v.tel.modes[n_modes:] if m == B.MODES["CIRCLE"]), v.tel.boot_s)
        tr = v.track(t_eng - 1.0, t_eng + 0.2)
        # ModeCircle::_enter: the centre is where the boat is when the mode engages (it is at rest)
        k = int(np.argmin(np.abs(tr[:, 0] - t_eng)))
        centre = (float(tr[k, 1]), float(tr[k, 2]))
        self.watch_orbit(t_eng, centre, SENSE[direction], a.max_row_s)
        t1 = v.now()
        self.settle()
        return self.row_result("circle", direction, t_eng, t1, centre, {"centre_from": "position when CIRCLE engaged"})


# --------------------------------------------------------------------------- output
def _m(v):
    return "—" if v is None else f"{v:.3f} m"


def _fig(fig: dict, name: str) -> str:
    """A lap-based figure, else the same window by time, marked †; — if neither."""
    if fig.get(f"{name}_rms_m") is not None:
        return _m(fig[f"{name}_rms_m"])
    if fig.get(f"{name}_by_time_rms_m") is not None:
        return _m(fig[f"{name}_by_time_rms_m"]) + " †"
    return "—"


def _f(v, unit):
    return "—" if v is None else f"{v:.2f} {unit}"


def _median(vals):
    vals = [v for v in vals if v is not None]
    return statistics.median(vals) if vals else None


def _medians(runs: list[dict]) -> dict:
    """Medians of each figure over the repeats: the lap-based figure only when every repeat has it
    (else None, and the by-time figure stands for the row), so one row never mixes the two."""
    out = {}
    for k in FIGURES:
        vals = [r.get(k) for r in runs]
        out[k] = None if any(v is None for v in vals) else statistics.median(vals)
    return out


def summarise(results: list[dict]) -> list[dict]:
    groups = {}
    for r in results:
        groups.setdefault((r["waves"], r["direction"], r["row"]), []).append(r)
    rows = []
    for (waves, direction, kind), rs in groups.items():
        rows.append({"waves": waves, "direction": direction, "row": kind, "runs": len(rs),
                     **_medians(rs), **{k: _median([r.get(k) for r in rs]) for k in ("speed_mps", "laps_flown")},
                     "truth": _medians([r["truth"] for r in rs]),
                     "all_whole_lap_rms_m": [r.get("whole_lap_rms_m") for r in rs],
                     "all_steady_rms_m": [r.get("steady_rms_m") for r in rs],
                     "exit_codes": [r.get("exit_code") for r in rs if r["row"] == "ours"],
                     "blind_ticks": [r.get("blind_ticks") for r in rs if r["row"] == "ours"],
                     "re_approaches": [r.get("re_approaches") for r in rs if r["row"] == "ours"]})
    order = {k: i for i, k in enumerate(ROWS)}
    rows.sort(key=lambda r: (r["waves"] != "off", r["direction"] != "cw", order[r["row"]]))
    return rows


def markdown(rows: list[dict], command: str, repeats: int) -> str:
    med = " (median of %d)" % repeats if repeats > 1 else ""
    out = [f"`{command}`", "",
           f"| waves | sense | row | whole first lap RMS{med} | its floor | steady RMS, ½ → 2 laps{med} | "
           "steady max | steady RMS, true position | laps flown | speed |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mark = ""
        if r["row"] == "ours":
            ok = all(r[k] is not None and r[k] <= TARGETS[k] for k in TARGETS)
            mark = " ✓" if ok else " ✗"
        out.append(f"| {r['waves']} | {r['direction']} | {ROW_LABEL[r['row']]}{mark} | {_fig(r, 'whole_lap')} | "
                   f"{_m(r['whole_lap_floor_m'])} | {_fig(r, 'steady')} | {_m(r['steady_max_m'])} | {_fig(r['truth'], 'steady')} | "
                   f"{_f(r['laps_flown'], '')}| {_f(r['speed_mps'], 'm/s')} |")
    out += ["", f"Targets for ours: whole lap ≤ {TARGETS['whole_lap_rms_m']} m, steady ≤ {TARGETS['steady_rms_m']} m "
            "(✓ both met, ✗ not). Laps: angle swept about the centre in the requested sense from the first "
            "sample within 1.5 m of the orbit to the end of the row. † the row did not fly the laps in that "
            "sense: the same window by time (one lap = 2πR / 2 m/s after band entry). Its floor: the least "
            "whole-lap RMS any path could score in that window, since the boat closes on the orbit no faster "
            "than its own speed (|d − R| ≥ 1.5 m − v_max·t after band entry): √(1.5³ / (3·v_max·T_lap))."]
    for r in rows:
        if r["row"] == "ours":
            out.append(f"Ours, waves {r['waves']}, {r['direction']}: usv-runtime exit {r['exit_codes']}, "
                       f"re-approaches {r['re_approaches']}, radar-stale (blind) ticks {r['blind_ticks']}.")
    return "\n".join(out)


def draw_png(results: list[dict], radius: float, lap_time_s: float, path: Path) -> None:
    import cv2
    from runtime.plot import BUOY_COLOUR, Chart

    colours = {"approach": (170, 170, 170), "lap": (0, 140, 255), "steady": (200, 110, 20)}
    panels = []
    for r in results:
        c = np.array(r["centre"])
        ch = Chart(np.array([c - radius - 2.5, c + radius + 2.5]), size_px=360, margin_px=20, pad_m=0.0, header_px=40)
        ch.grid(1.0)
        tr = np.array(r["track"]).reshape(-1, 3)
        t = tr[:, 0]
        t_in = r.get("band_entry_t") or math.inf
        if r.get("steady_end_t") is not None:   # the lap-based windows, else the same windows by time
            t_lap, t_end = r.get("lap1_end_t"), r["steady_end_t"]
        else:
            t_lap, t_end = t_in + lap_time_s, t_in + 2 * lap_time_s
        near = np.hypot(tr[:, 1] - c[0], tr[:, 2] - c[1]) <= radius + 2.5
        ch.polyline(tr[near & (t <= t_in), 1:3], colours["approach"], 1)
        ch.polyline(tr[(t >= t_in) & (t <= t_lap), 1:3], colours["lap"], 1)
        ch.polyline(tr[(t >= t_lap) & (t <= t_end), 1:3], colours["steady"], 1)
        ch.circle(c, radius, BUOY_COLOUR, 1)
        ch.circle(c, 0.15, BUOY_COLOUR, -1)
        ch.text(f"{ROW_LABEL[r['row']]}, {r['direction']}, waves {r['waves']}", (8, 16), (0, 0, 0), 0.45)
        ch.text(f"lap {_fig(r, 'whole_lap')}  steady {_fig(r, 'steady')}", (8, 34), (60, 60, 60), 0.42)
        ch.legend([("approach", colours["approach"]), ("first lap", colours["lap"]), ("to 2 laps", colours["steady"])],
                  top_left=(ch.size - 110, 56))
        panels.append(ch.image)
    if not panels:
        return
    cols = 3
    blank = np.full_like(panels[0], 255)
    while len(panels) % cols:
        panels.append(blank)
    grid = np.vstack([np.hstack(panels[i:i + cols]) for i in range(0, len(panels), cols)])
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), grid):
        raise OSError(f"could not write {path}")


# --------------------------------------------------------------------------- main
def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--waves", default="off,on", help="comma-separated: off, on (one SITL run each; default off,on)")
    ap.add_argument("--directions", default="cw,ccw")
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, of {', '.join(ROWS)} "
                    "(loiter flies round ours' buoy, or 18 m ahead without ours)")
    ap.add_argument("--repeats", type=int, default=1, help="each row this many times per SITL run (median)")
    ap.add_argument("--runtime-args", default=DEFAULT_RUNTIME_ARGS,
                    help='extra usv-runtime flags for ours, e.g. "--vehicle vehicle.yaml" (default: none, the bare command)')
    ap.add_argument("--speedup", type=float, default=5.0, help="SITL speed-up (default 5)")
    ap.add_argument("--instance", type=int, default=7, help="SITL instance -I (ports 5760 + 10·I …; default 7)")
    ap.add_argument("--radius", type=float, default=5.0)
    ap.add_argument("--speed", type=float, default=2.0, help="CIRC_SPEED and WP_SPEED, m/s (ours: its cruise throttle)")
    ap.add_argument("--max-mission-s", type=float, default=240.0, help="vehicle seconds for ours' mission")
    ap.add_argument("--max-row-s", type=float, default=120.0, help="vehicle seconds for a CIRCLE or loiter row")
    ap.add_argument("--json", type=Path, help="write the rows and tracks here")
    ap.add_argument("--png", type=Path, help="draw each row's track around its centre here")
    args = ap.parse_args(argv)
    args.waves_list = [w.strip() for w in args.waves.split(",") if w.strip()]
    args.dir_list = [d.strip() for d in args.directions.split(",") if d.strip()]
    args.row_list = [r.strip() for r in args.rows.split(",") if r.strip()]
    bad = ([w for w in args.waves_list if w not in ("off", "on")] + [d for d in args.dir_list if d not in SENSE]
           + [r for r in args.row_list if r not in ROWS])
    if bad:
        ap.error(f"unknown value(s) {bad}")
    return args


def fly_session(args, waves: bool, results: list) -> None:
    work = B.temp_dir(f"usv-orbit-bench-{'waves' if waves else 'calm'}-")
    s = Session(args, waves, work)
    print(f"  waves {'on' if waves else 'off'}: SITL instance {args.instance} at {args.speedup:g}x in {work}", flush=True)
    try:
        s.start()
        for rep in range(args.repeats):
            for direction in args.dir_list:
                centre = None
                if "ours" in args.row_list:
                    r = s.fly_ours(direction)
                    results.append({**r, "repeat": rep})
                    centre = tuple(r["centre"])
                if "loiter" in args.row_list:
                    if centre is None:
                        x, y, _sp, _c = s.vehicle.pose()
                        yaw = s.vehicle.tel.yaw_enu or 0.0
                        centre = (x + BUOY_AHEAD_M * math.cos(yaw), y + BUOY_AHEAD_M * math.sin(yaw))
                    results.append({**s.fly_loiter(direction, centre), "repeat": rep})
                if "circle" in args.row_list:
                    results.append({**s.fly_circle(direction), "repeat": rep})
    finally:
        s.stop()


def main(argv=None) -> int:
    args = parse_args(argv)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_signal)
    signal.signal(signal.SIGINT, signal.default_int_handler)   # Ctrl-C, even when started in the background
    command = "python bench/bench_ardurover_orbit.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    t0 = time.monotonic()
    results = []
    code = 0
    try:
        for w in args.waves_list:
            fly_session(args, w == "on", results)
    except (KeyboardInterrupt, Interrupted) as e:
        print(f"interrupted ({str(e) or 'SIGINT'}): every SITL and child process stopped", file=sys.stderr)
        code = 130
    except Exception:  # noqa: BLE001 - report what was measured before the failure
        traceback.print_exc()
        code = 1
    wall = time.monotonic() - t0
    rows = summarise(results)
    print()
    print(markdown(rows, command.strip(), args.repeats))
    print(f"\nwall time {wall:.0f} s at speedup {args.speedup:g} (runtime args: {args.runtime_args!r})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": command.strip(), "wall_s": wall, "speedup": args.speedup,
                                         "runtime_args": args.runtime_args, "radius_m": args.radius,
                                         "targets": TARGETS, "rows": rows, "runs": results}, indent=1))
        print(f"wrote {args.json}")
    if args.png and results:
        draw_png([r for r in results if r.get("repeat") == 0], args.radius, 2 * math.pi * args.radius / args.speed,
                 args.png)   # the first repeat
        print(f"wrote {args.png}")
    return code


if __name__ == "__main__":
    sys.exit(main())
