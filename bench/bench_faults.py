"""Missions under faults: the table of docs/faults.md.

Flies the embedded mission (``usv-runtime --mission examples/buoys.yaml``, the README's
main job) N times per fault setting, each a separate process tree on loopback (mock
autopilot, world simulator, fault proxy), and prints, per setting: missions run,
completed (exit 0: every buoy inspected and home reached), contacts (an obstacle's or
buoy's surface inside R_usv = 1 m of the own ship's centre, from the world simulator's
true tracks) and the worst closest approach.

    python bench/bench_faults.py [--runs 3] [--settings loss10,loss30,...] [--json out/faults.json]

Settings differ in their fault seed per run, so the runs are not copies of one another.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "examples" / "buoys.yaml"

SETTINGS = {
    "none": ("no fault", []),
    "loss10": ("10 % loss, 100 ± 50 ms", ["--link-faults", "drop=0.1,delay_ms=100,jitter_ms=50,seed={seed}"]),
    "loss30": ("30 % loss, 100 ± 50 ms", ["--link-faults", "drop=0.3,delay_ms=100,jitter_ms=50,seed={seed}"]),
    "dup": ("5 % duplicated, 2 % reordered, 50 ± 50 ms", ["--link-faults", "duplicate=0.05,reorder=0.02,delay_ms=50,"
                                                        "jitter_ms=50,seed={seed}"]),
    "cut5": ("link cut 5 s at t = 60 s", ["--link-faults", "cut=60+5,seed={seed}"]),
    "cut5_1s": ("link cut 5 s at t = 60 s, RC_OVERRIDE_TIME set to 1 s", ["--link-faults", "cut=60+5,seed={seed}",
                                                                         "--override-timeout", "1"]),
    "radar": ("radar: 20 % dropout, freezes, NaN and clutter bursts, 720 beams from t = 100 s",
              ["--radar-faults", "dropout=0.2,freeze=0.01+2,nan=0.01+1.5,spurious=0.005+0.3,beams=100+720,seed={seed}"]),
}


def fly(flags: list[str], seed: int, timeout_s: float) -> dict:
    out = Path(tempfile.mkdtemp(prefix="usv-fault-bench-"))
    cmd = [sys.executable, "-m", "runtime.app", "--mission", str(MISSION), "--out-dir", str(out), "--quiet",
           *[f.format(seed=seed) for f in flags]]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        code = None
    fig_path = out / "latest" / "mission-figures.json"   # the run's own folder
    figures = json.loads(fig_path.read_text()) if fig_path.exists() else {}
    closest = {**figures.get("closest_approach_m", {}), **figures.get("closest_buoy_m", {})}
    values = [v for v in closest.values() if v is not None]
    return {"exit_code": code, "wall_s": time.monotonic() - t0, "mission_time_s": figures.get("mission_time_s"),
            "contacts": figures.get("contacts"), "closest_m": min(values) if values else None, "out": str(out)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="missions per setting (default 3)")
    ap.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, of {', '.join(SETTINGS)}")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall seconds per mission")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.settings.split(",") if s.strip()]
    unknown = [n for n in names if n not in SETTINGS]
    if unknown:
        ap.error(f"unknown setting(s) {unknown}; known: {', '.join(SETTINGS)}")
    rows = []
    for name in names:
        label, flags = SETTINGS[name]
        runs = []
        for k in range(args.runs):
            r = fly(flags, seed=k + 1, timeout_s=args.timeout)
            runs.append(r)
            print(f"  {name} run {k + 1}/{args.runs}: exit {r['exit_code']}, mission {r['mission_time_s']} s, "
                  f"closest {r['closest_m']} m, contacts {r['contacts']}, {r['wall_s']:.0f} s wall", flush=True)
        done = sum(r["exit_code"] == 0 for r in runs)
        contacts = sum(len(r["contacts"] or []) for r in runs)
        closest = [r["closest_m"] for r in runs if r["closest_m"] is not None]
        times = sorted(r["mission_time_s"] for r in runs if r["exit_code"] == 0 and r["mission_time_s"])
        rows.append({"setting": name, "fault": label, "runs": len(runs), "completed": done, "contacts": contacts,
                     "worst_closest_m": min(closest) if closest else None,
                     "median_mission_time_s": times[len(times) // 2] if times else None, "details": runs})
    print()
    print("| fault | setting | missions run | completed | contacts | worst closest approach (m) | median mission time (s) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        worst = f"{r['worst_closest_m']:.2f}" if r["worst_closest_m"] is not None else "–"
        med = f"{r['median_mission_time_s']:.1f}" if r["median_mission_time_s"] else "–"
        print(f"| {r['fault']} | `{r['setting']}` | {r['runs']} | {r['completed']} | {r['contacts']} | {worst} | {med} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
