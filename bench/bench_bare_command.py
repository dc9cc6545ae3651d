"""The bare ``usv-runtime`` command — no vehicle profile, no steering flags — on every boat at hand.

One row per vehicle, the README's example mission (``examples/buoys.yaml``, two buoys, a
head-on and a right-crossing vessel from ``examples/scenario_multi_buoy.yaml``) flown by the
same command; the runtime identifies each boat's steering in flight:

* ArduRover SITL motorboat, waves off and on (ArduPilot's own simulator; needs
  ``ARDUROVER_SITL``/``ARDUROVER_DEFAULTS``, rows skipped without them);
* the mock autopilot's default hull (our Nomoto model, T = 0.8 s), a slow hull (T = 1.5 s) and
  its ArduRover preset, in the embedded simulator (model figures).

Prints exit code, buoys inspected and home, closest approaches by the world simulator's truth
(surface to own-ship centre), the orbit cross-track RMS (:func:`runtime.run_report.orbit_cross_track`),
keep-out engagements and the identified steering.

    python bench/bench_bare_command.py [--rows sitl-off,sitl-on,ours,slow,ardurover] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime.children import die_with_parent  # noqa: E402
from runtime.embedded import free_port  # noqa: E402
from runtime.run_report import orbit_cross_track  # noqa: E402
from sitl.ardurover import ArduRoverSitl, sitl_available  # noqa: E402

MISSION = ROOT / "examples" / "buoys.yaml"
SCENARIO = ROOT / "examples" / "scenario_multi_buoy.yaml"
EMBEDDED = {"ours": [], "slow": ["--hull-param", "yaw_time_constant_s=1.5"], "ardurover": ["--hull", "ardurover"]}
LABELS = {"sitl-off": "ArduRover SITL, waves off", "sitl-on": "ArduRover SITL, waves on",
          "ours": "mock, default hull (T 0.8 s)", "slow": "mock, slow hull (T 1.5 s)",
          "ardurover": "mock, ArduRover preset"}


GEODETIC_MISSION = ROOT / "examples" / "buoys_geodetic.yaml"
"""The same mission with its origin at SITL's start position: the world simulator and the runtime
place it alike (a mission without an origin is placed at the vehicle's home as each reads it,
and SITL's home moves by metres while its EKF settles)."""


def on_sitl(work: Path, waves: bool) -> tuple[int, Path, Path]:
    z = free_port(socket.SOCK_STREAM)
    scenario = work / "scenario.yaml"
    scenario.write_text(SCENARIO.read_text().replace("mission: buoys.yaml", f"mission: {GEODETIC_MISSION}"))
    with ArduRoverSitl(speedup=5, workdir=work / "sitl", params={"SIM_WAVE_ENABLE": int(waves)}) as sitl:
        world = subprocess.Popen([sys.executable, "-m", "sitl.world_sim", "--scenario", str(scenario), "--link",
                                  sitl.serial1, "--zenoh-listen", f"tcp/127.0.0.1:{z}", "--record",
                                  str(work / "world.json"), "--quiet"], stdout=subprocess.DEVNULL,
                                 preexec_fn=die_with_parent())
        try:
            rt = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", str(GEODETIC_MISSION), "--link",
                                 sitl.serial0, "--arm", "--zenoh-connect", f"tcp/127.0.0.1:{z}", "--log",
                                 str(work / "log.jsonl"), "--quiet"], capture_output=True, text=True, timeout=900,
                                preexec_fn=die_with_parent())
        finally:
            world.terminate()
            world.wait(10)
    return rt.returncode, work / "log.jsonl", work / "world.json"


def embedded(work: Path, flags: list[str]) -> tuple[int, Path, Path]:
    rt = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", str(MISSION), "--out-dir", str(work),
                         "--quiet", *flags], capture_output=True, text=True, timeout=900, preexec_fn=die_with_parent())
    run = work / "latest"   # the run's own folder
    figures = json.loads((run / "mission-figures.json").read_text()) if (run / "mission-figures.json").exists() else {}
    world = work / "world.json"
    world.write_text(json.dumps({"buoys": [{"id": k, "closest_approach": {"surface_m": v}}
                                           for k, v in figures.get("closest_buoy_m", {}).items()],
                                 "obstacles": [{"id": k, "closest_approach": {"surface_m": v}}
                                               for k, v in figures.get("closest_approach_m", {}).items()]}))
    return rt.returncode, run / "mission-log.jsonl", world


def figures(code: int, log: Path, world: Path) -> dict:
    recs = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.exists() else []
    events = [r["event"] for r in recs if "event" in r]
    start = next((r["mission_start"] for r in recs if "mission_start" in r), None)
    track = [(r["x"], r["y"], r["t"], r["module"]) for r in recs if r.get("module") and r.get("x") is not None]
    xt = orbit_cross_track(track, np.array(start["buoy_xy"]), np.full(len(start["buoy_xy"]), 5.0)) if start else {}
    truth = json.loads(world.read_text()) if world.exists() else {}
    closest = {x["id"]: (x.get("closest_approach") or {}).get("surface_m")
               for x in truth.get("buoys", []) + truth.get("obstacles", [])}
    return {"exit": code, "inspected": sum(e.startswith("buoy ") and " inspected" in e for e in events),
            "home": any(e == "home reached" for e in events), "closest_m": closest,
            "orbit_rms_m": xt.get("rms_m"), "keep_out": sum(e.startswith("keep-out: the") for e in events),
            "identified": next((e for e in events if e.startswith("steering identified")), None)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(LABELS))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rows, results = [r for r in args.rows.split(",") if r], {}
    for row in rows:
        if row not in LABELS:
            ap.error(f"unknown row {row!r}: choose from {', '.join(LABELS)}")
    for row in rows:
        work = Path(tempfile.mkdtemp(prefix=f"usv-bare-{row}-"))
        t0 = time.monotonic()
        if row.startswith("sitl"):
            missing = sitl_available()
            if missing:
                print(f"{LABELS[row]}: skipped ({missing})", flush=True)
                continue
            result = figures(*on_sitl(work, waves=row == "sitl-on"))
        else:
            result = figures(*embedded(work, EMBEDDED[row]))
        results[row] = {**result, "wall_s": time.monotonic() - t0}
        print(f"{LABELS[row]}: {json.dumps(results[row])}", flush=True)
    print("\n| vehicle | exit | buoys, home | closest buoy / vessel (m) | orbit RMS (m) | keep-out engagements |")
    print("|---|---|---|---|---|---|")
    for row, r in results.items():
        buoys = [v for k, v in r["closest_m"].items() if k.startswith("B") and v is not None]
        vessels = [v for k, v in r["closest_m"].items() if not k.startswith("B") and v is not None]
        print(f"| {LABELS[row]} | {r['exit']} | {r['inspected']}, {'home' if r['home'] else 'not home'} "
              f"| {min(buoys, default=float('nan')):.2f} / {min(vessels, default=float('nan')):.2f} "
              f"| {r['orbit_rms_m'] if r['orbit_rms_m'] is None else round(r['orbit_rms_m'], 3)} | {r['keep_out']} |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
