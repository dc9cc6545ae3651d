"""Radar target tracking against the world's truth: course, speed, CPA error, false tracks, time to confirm.

Flies cases of the scenario library (:mod:`sitl.scenario_library`) in one process
(:mod:`sitl.closed_loop`, the shipped policies, avoidance on tracks), clean and through the
world simulator's radar fault model, and compares every confirmed vessel track of every tick
(``Decision.tracks``) with the vessels' true motion (the world's tracks), and once more in
sea clutter (``clutter=1``: a spot the size of a small object on every scan on average, at a
random place). Model figures.

* a track is matched to the true vessel whose centre is nearest, within 2 m; else it is false;
* course and speed error: against the vessel's true velocity (course only above 0.3 m/s);
* CPA error: the track's CPA against the true CPA (both ships straight on at their true
  velocities then), by the track's TCPA;
* false tracks per hour: distinct confirmed tracks never matched, per hour of flight;
* time to a confirmed track: from the moment a vessel's surface first comes within the
  radar's 10 m to its first matched confirmed track.

    python bench/bench_tracking.py [--cases NAME,...] [--radar-faults SPEC] [--sea-clutter SPEC]
                                   [--json out/tracking.json]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime import constants as C  # noqa: E402
from runtime.conventions import wrap_angle  # noqa: E402
from runtime.policy import load_policies  # noqa: E402
from runtime.tracking import closest_point_of_approach  # noqa: E402
from sitl.closed_loop import fly  # noqa: E402
from sitl.radar_faults import RadarFaults  # noqa: E402
from sitl.scenario_library import case_names, case_plan, case_traffic, get_case  # noqa: E402

FAULTS = "dropout=0.2,freeze=0.01+2,nan=0.01+1.5,spurious=0.005+0.3,beams=100+720,seed={seed}"
"""The world simulator's radar fault setting of ``bench/bench_faults.py``."""
SEA_CLUTTER = "clutter=1,seed={seed}"
"""One spot of sea clutter per scan on average (a small object's worth of returns, never repeated)."""
MATCH_M = 2.0
TCPA_BINS_S = ((0.0, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, 15.0))


def _truth_at(track: np.ndarray, t_s: float):
    """(x, y, vx, vy) of a (t, x, y) track at ``t_s`` (its sample at that tick), or None."""
    i = int(np.searchsorted(track[:, 0], t_s - 1e-6))
    if i >= len(track) or abs(track[i, 0] - t_s) > 0.11 or i == 0:
        return None
    dt = track[i, 0] - track[i - 1, 0]
    return (*track[i, 1:3], *((track[i, 1:3] - track[i - 1, 1:3]) / dt))


def fly_case(name: str, policies, faults: str | None, seed: int) -> dict:
    case = get_case(name)
    ticks = []
    spec = RadarFaults.parse(faults.replace("{seed}", str(seed))) if faults else None
    f = fly(case_plan(name), policies, traffic=case_traffic(name), radar_faults=spec, max_time_s=case.max_time_s,
            observe=lambda t, boat, act: ticks.append((t, boat, act.decision.tracks if act.decision else ())))
    truth = {k: np.array(v) for k, v in f.vessel_tracks.items() if len(v) >= 2}
    out = {"case": name, "seconds": ticks[-1][0] if ticks else 0.0, "errors": [], "false": set(), "matched": set(),
           "confirm_s": []}
    first_in_range, first_confirmed = {}, {}
    for t, boat, tracks in ticks:
        states = {k: s for k, tr in truth.items() if (s := _truth_at(tr, t)) is not None}
        for k, s in states.items():
            if math.hypot(s[0] - boat.x_m, s[1] - boat.y_m) - C.OBSTACLE_RADIUS_M < C.RADAR_RANGE_M:
                first_in_range.setdefault(k, t)
        for tr in tracks:
            if not (tr.is_vessel and tr.confirmed):
                continue
            near = min(states.items(), key=lambda kv: math.hypot(kv[1][0] - tr.x_m, kv[1][1] - tr.y_m), default=None)
            if near is None or math.hypot(near[1][0] - tr.x_m, near[1][1] - tr.y_m) > MATCH_M:
                out["false"].add(tr.track_id)
                continue
            k, s = near
            out["matched"].add(tr.track_id)
            first_confirmed.setdefault(k, t)
            speed = math.hypot(s[2], s[3])
            true_cpa, true_tcpa = closest_point_of_approach((s[0] - boat.x_m, s[1] - boat.y_m),
                                                            (s[2] - boat.vx_mps, s[3] - boat.vy_mps))
            out["errors"].append({
                "position_m": math.hypot(s[0] - tr.x_m, s[1] - tr.y_m), "speed_mps": tr.speed_mps - speed,
                "course_rad": float(wrap_angle(tr.course_rad - math.atan2(s[3], s[2]))) if speed > 0.3 else None,
                "cpa_m": tr.cpa_m - true_cpa, "tcpa_s": tr.tcpa_s, "true_tcpa_s": true_tcpa})
    out["false"] -= out["matched"]
    out["confirm_s"] = [first_confirmed[k] - first_in_range[k] for k in first_confirmed if k in first_in_range]
    out["unconfirmed"] = sorted(set(first_in_range) - set(first_confirmed))
    return out


def summarise(runs: list[dict]) -> dict:
    errs = [e for r in runs for e in r["errors"]]
    hours = sum(r["seconds"] for r in runs) / 3600.0
    med = lambda xs: statistics.median(xs) if xs else math.nan   # noqa: E731
    p95 = lambda xs: float(np.percentile(xs, 95)) if xs else math.nan   # noqa: E731
    course = [abs(e["course_rad"]) for e in errs if e["course_rad"] is not None]
    out = {"track_ticks": len(errs), "hours": hours,
           "position_m": (med([e["position_m"] for e in errs]), p95([e["position_m"] for e in errs])),
           "speed_mps": (med([abs(e["speed_mps"]) for e in errs]), p95([abs(e["speed_mps"]) for e in errs])),
           "course_deg": (math.degrees(med(course)), math.degrees(p95(course))),
           "false_tracks": sum(len(r["false"]) for r in runs),
           "false_per_hour": sum(len(r["false"]) for r in runs) / hours if hours else math.nan,
           "confirm_s": (med([c for r in runs for c in r["confirm_s"]]), p95([c for r in runs for c in r["confirm_s"]])),
           "never_confirmed": sum(len(r["unconfirmed"]) for r in runs), "cpa_by_tcpa": {}}
    for lo, hi in TCPA_BINS_S:
        cpa = [abs(e["cpa_m"]) for e in errs if lo <= e["tcpa_s"] < hi]
        out["cpa_by_tcpa"][f"{lo:g}-{hi:g} s"] = (len(cpa), med(cpa), p95(cpa))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated library cases (default: all)")
    ap.add_argument("--radar-faults", default=FAULTS, metavar="SPEC",
                    help="the faulty radar's spec ({seed}: the case's index); '' for clean only")
    ap.add_argument("--sea-clutter", default=SEA_CLUTTER, metavar="SPEC",
                    help="the cluttered radar's spec (default %(default)s); '' to leave it out")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    names = [c for c in args.cases.split(",") if c] or case_names()
    policies = load_policies()
    settings = ({"clean radar": None} | ({"radar faults": args.radar_faults} if args.radar_faults else {})
                | ({"sea clutter": args.sea_clutter} if args.sea_clutter else {}))
    results = {}
    for label, faults in settings.items():
        runs = [fly_case(n, policies, faults, i + 1) for i, n in enumerate(names)]
        results[label] = summarise(runs)
        print(f"  {label}: {len(runs)} cases flown", flush=True)
    print()
    print("| radar | track-ticks | position error (median / p95) | speed error | course error | false tracks "
          "(per hour) | time to confirm (median / p95) | vessels never confirmed |")
    print("|---|---|---|---|---|---|---|---|")
    for label, s in results.items():
        print(f"| {label} | {s['track_ticks']} | {s['position_m'][0]:.2f} / {s['position_m'][1]:.2f} m | "
              f"{s['speed_mps'][0]:.2f} / {s['speed_mps'][1]:.2f} m/s | {s['course_deg'][0]:.1f} / "
              f"{s['course_deg'][1]:.1f}° | {s['false_tracks']} ({s['false_per_hour']:.1f}) | "
              f"{s['confirm_s'][0]:.1f} / {s['confirm_s'][1]:.1f} s | {s['never_confirmed']} |")
    print()
    print("| radar | TCPA | track-ticks | CPA error (median / p95) |")
    print("|---|---|---|---|")
    for label, s in results.items():
        for b, (n, m, p) in s["cpa_by_tcpa"].items():
            print(f"| {label} | {b} | {n} | {m:.2f} / {p:.2f} m |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=list))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
