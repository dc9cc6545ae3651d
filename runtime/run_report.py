"""What an embedded run leaves in its folder: the mission chart (the paper's Figure 21), the
figures file and their summary lines, from the runner's track and the world simulator's truth;
and the run's outcome in words (complete, interrupted, incomplete). ``failure`` is the
:class:`runtime.embedded.ChildFailure` of a simulator that ended the run, or None."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
from pathlib import Path

import numpy as np

from runtime import constants as C
from runtime.plot import mission_chart
from runtime.settings import EXIT_OK


def run_outcome(code: int, failure=None) -> tuple[str, str]:
    """The run's outcome, ``complete``, ``interrupted`` (a signal) or ``incomplete``, and a phrase
    for the chart's title."""
    if failure is not None:
        return "incomplete", f"NOT COMPLETE: {failure.headline} (exit {code})"
    if code == EXIT_OK:
        return "complete", "complete"
    if code > 128:
        with contextlib.suppress(ValueError):
            return "interrupted", f"INTERRUPTED by {signal.Signals(code - 128).name} (exit {code})"
    return "incomplete", f"NOT COMPLETE (exit {code})"


def chart_title(mission_path: Path, code: int, failure=None) -> str:
    return f"{mission_path.name}, embedded simulator: {run_outcome(code, failure)[1]}"


def write_json(path: Path, data: dict) -> None:
    """``data`` to ``path`` as JSON, whole or not at all (a temporary file, renamed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)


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


def report_mission(runner, record: dict, code: int, out_dir: Path, log_path: Path, mission_path: Path,
                   speedup: float, wall: float, failure=None, record_path: Path | None = None,
                   kept: list[Path] = ()) -> None:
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
    summary = runner.summary or runner.figures()   # the runtime's own figures (runtime/mission_figures.py)
    switches, keep_out_turns = list(summary.get("switches", [])), summary.get("keep_out_turns", 0)
    mission_time_s, n_switches = summary.get("mission_time_s") or 0.0, summary.get("module_switches", 0)
    lines = [f"exit {code}; mission time {mission_time_s:.1f} s (vehicle clock, {speedup:g}x, "
             f"{wall:.0f} s wall); module switches {n_switches}; keep-out turns {keep_out_turns}",
             "closest approach (surface to own-ship centre): "
             + ", ".join(f"{k} {v:.2f} m" if v is not None else f"{k} never spawned" for k, v in closest.items())
             + "".join(f", buoy {k} {v:.2f} m" for k, v in closest_buoy.items() if v is not None)
             + (f"; orbit cross-track RMS {xt['rms_m']:.3f} m, max {xt['max_m']:.3f} m" if xt["rms_m"] is not None else "")]
    chart = mission_chart([(x, y, m) for x, y, _t, m in runner.track],
                          [(bid, *xy, r) for bid, xy, r in zip(plan.buoy_ids, plan.buoy_xy, plan.orbit_radius_m)],
                          plan.home_xy, obstacles=obstacles, title=chart_title(mission_path, code, failure), lines=lines,
                          obstacle_labels=[f"{k}: closest {v:.1f} m" if v is not None else str(k) for k, v in closest.items()],
                          time_marks=[(t, x, y) for x, y, t, _m in runner.track], origin=getattr(runner, "origin", None))
    png = out_dir / "mission.png"
    chart.save(png)
    outcome, detail = run_outcome(code, failure)
    figures = {"exit_code": code, "outcome": outcome, "outcome_detail": detail,
               "mission_time_s": mission_time_s, "wall_s": wall, "speedup": speedup,
               "module_switches": n_switches, "switches": switches,
               "keep_out_turns": keep_out_turns,
               "closest_approach_m": closest, "closest_buoy_m": closest_buoy, "contacts": contacts,
               "orbit_cross_track": xt, "png": str(png), "log": str(log_path),
               "recording": None if record_path is None else str(record_path),
               "simulator_logs": [str(p) for p in kept]}
    write_json(out_dir / "mission-figures.json", figures)
    for line in lines:
        print(f"usv-runtime: {line}")
    print(f"usv-runtime: wrote {png}, {log_path} and {out_dir / 'mission-figures.json'}")
