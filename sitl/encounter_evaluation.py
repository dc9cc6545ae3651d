"""Encounters with traffic, side by side: avoidance on radar target tracks against the range trigger
(``usv-eval encounters``, ``python bench/bench_encounters.py``).

Flies every case of the scenario library (:mod:`sitl.scenario_library`: the four encounter
types × four traffic behaviours, vessels met near buoys, crossing an orbit, lingering at the
radar's edge, several at once) in one process (:mod:`sitl.closed_loop`: the control step, the
shipped ONNX policies, our hull, the ray-cast radar, the world simulator's traffic), once per
trigger (``DecideConfig.avoid_trigger``): ``range`` (avoid on the nearest closing return,
end when the scan is clear) and ``tracks`` (per target, CPA/TCPA and COLREGs roles), and
once with no traffic for the time and distance lost. Model figures.

Judged from the world's truth, not from what the runtime believed:

* **collision**: a vessel's surface inside R_usv = 1 m of the own ship's centre;
* **unnecessary manoeuvre**: an avoidance start while every vessel's true CPA with the own
  ship (both straight on at their velocities then, centres) was at least the safe 4 m, or
  its TCPA more than 15 s away or past;
* **compliance**, per vessel of a give-way encounter (head-on, crossing from starboard,
  overtaking; rules 13–16): no collision, and every avoidance manoeuvre flown for it starts
  to starboard (course decreasing over its first 2 s); per vessel of a stand-on encounter
  (crossing from port; rule 17): no collision, no avoidance start while its true TCPA was
  above the stand-on threshold (3.5 s), and no manoeuvre to port;
* **time / distance lost**: mission time and path length beyond the same mission without traffic.

    usv-eval encounters [--cases NAME,...] [--triggers range,tracks] [--avoid-mirror] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from runtime import constants as C
from runtime.conventions import wrap_angle
from runtime.decide import DecideConfig
from runtime.policy import load_policies
from runtime.tracking import closest_point_of_approach
from sitl.closed_loop import fly
from sitl.scenario_library import case_names, case_plan, case_traffic, get_case

GIVE_WAY_ENCOUNTERS = ("head_on", "right_crossing", "overtaking")
STAND_ON_ENCOUNTERS = ("left_crossing",)
TURN_WINDOW_S = 2.0


def _course_at(track: np.ndarray, t_s: float) -> float:
    i = int(np.clip(np.searchsorted(track[:, 0], t_s), 1, len(track) - 1))
    return math.atan2(track[i, 2] - track[i - 1, 2], track[i, 1] - track[i - 1, 1])


def _state_at(track: np.ndarray, t_s: float):
    """(x, y, vx, vy) at ``t_s`` from a (t, x, y) track, or None outside it."""
    if len(track) < 2 or not track[0, 0] <= t_s <= track[-1, 0]:
        return None
    i = int(np.clip(np.searchsorted(track[:, 0], t_s), 1, len(track) - 1))
    dt = track[i, 0] - track[i - 1, 0]
    v = (track[i, 1:3] - track[i - 1, 1:3]) / dt if dt > 0 else np.zeros(2)
    return (*track[i, 1:3], *v)


def avoidance_starts(flight) -> list[float]:
    return [t for t, e in flight.events if e.endswith("-> avoid") or "-> avoid:" in e]


def judge(flight, case, cfg: DecideConfig) -> dict:
    own = np.array([(t, x, y) for t, x, y, _m in flight.track])
    vessels = {k: np.array(v) for k, v in flight.vessel_tracks.items() if len(v) >= 2}
    kinds = {o["id"]: o.get("encounter") for o in case.obstacles}
    behaviours = {o["id"]: o.get("behaviour", "hold") for o in case.obstacles}
    starts = avoidance_starts(flight)
    unnecessary, per_vessel = 0, {k: {"compliant": True} for k in vessels}
    for t in starts:
        o = _state_at(own, t)
        truth = {}
        for k, tr in vessels.items():
            v = _state_at(tr, t)
            if v is not None and o is not None:
                truth[k] = closest_point_of_approach((v[0] - o[0], v[1] - o[1]), (v[2] - o[2], v[3] - o[3]))
        if not any(cpa < cfg.safe_cpa_m and 0 < tcpa <= cfg.action_horizon_s for cpa, tcpa in truth.values()):
            unnecessary += 1
        turn = float(wrap_angle(_course_at(own, t + TURN_WINDOW_S) - _course_at(own, t)))
        # the manoeuvre is for the vessel with the least TCPA among the dangerous ones
        dangerous = sorted((tcpa, k) for k, (cpa, tcpa) in truth.items() if cpa < cfg.safe_cpa_m and tcpa > 0)
        if not dangerous:
            continue
        tcpa, k = dangerous[0]
        if kinds.get(k) in GIVE_WAY_ENCOUNTERS and turn > 0:
            per_vessel[k]["compliant"] = False          # a first turn to port
        if kinds.get(k) in STAND_ON_ENCOUNTERS and (tcpa > cfg.stand_on_act_tcpa_s or turn > 0):
            per_vessel[k]["compliant"] = False          # acted early, or to port
    for k in per_vessel:
        closest = flight.closest_by_vessel_m.get(k)
        per_vessel[k]["closest_m"] = closest
        if closest is not None and closest < C.SAFETY_RADIUS_M:
            per_vessel[k]["compliant"] = False
        per_vessel[k]["encounter"], per_vessel[k]["behaviour"] = kinds.get(k), behaviours.get(k)
    length = float(np.sum(np.hypot(*np.diff(own[:, 1:3], axis=0).T)))
    closest = [c for c in flight.closest_by_vessel_m.values() if c is not None]
    return {"completed": flight.completed, "mission_time_s": flight.mission_time_s, "path_m": length,
            "collision": bool(closest and min(closest) < C.SAFETY_RADIUS_M),
            "closest_vessel_m": min(closest) if closest else None,
            "closest_buoy_m": min(flight.closest_buoy_m.values()),
            "avoidance_starts": len(starts), "unnecessary": unnecessary, "vessels": per_vessel,
            "stand_offs": sum(e.startswith("standing off buoy") for _t, e in flight.events)}


def main(argv=None, prog: str = "usv-eval encounters") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated library cases (default: all)")
    ap.add_argument("--triggers", default="range,tracks")
    ap.add_argument("--avoid-mirror", action="store_true",
                    help="fly avoidance mirrored beside a buoy to starboard (DecideConfig.avoid_mirror)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    names = [c for c in args.cases.split(",") if c] or case_names()
    triggers = [t for t in args.triggers.split(",") if t]
    for t in triggers:
        if t not in ("range", "tracks"):
            ap.error(f"--triggers: {t!r} is not range or tracks")
    try:
        cases = {n: get_case(n) for n in names}
    except (KeyError, ValueError) as e:
        ap.error(str(e))
    policies = load_policies()
    size = policies["avoid"].image_size_px
    results, t0 = [], time.perf_counter()
    for n, case in cases.items():
        plan = case_plan(n)
        for trig in triggers:
            cfg = DecideConfig(image_size_px=size, avoid_trigger=trig, avoid_mirror=args.avoid_mirror)
            base = fly(plan, policies, cfg, max_time_s=case.max_time_s)
            row = judge(fly(plan, policies, cfg, traffic=case_traffic(n), max_time_s=case.max_time_s), case, cfg)
            row.update(case=n, trigger=trig, behaviours=sorted({o.get("behaviour", "hold") for o in case.obstacles}),
                       time_lost_s=row["mission_time_s"] - base.mission_time_s,
                       distance_lost_m=row["path_m"] - judge(base, case, cfg)["path_m"])
            results.append(row)
        print(f"  {n:40s} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    print()
    print(table(results, triggers))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")
    return 0


def _collisions(vessels) -> int:
    return sum(x["closest_m"] is not None and x["closest_m"] < C.SAFETY_RADIUS_M for x in vessels)


def table(results: list[dict], triggers: list[str]) -> str:
    out = ["| case | trigger | completed | collision | closest vessel (m) | avoidance starts | unnecessary "
           "| stand-offs | compliant vessels | time lost (s) | distance lost (m) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        v = r["vessels"].values()
        cv = "—" if r["closest_vessel_m"] is None else f"{r['closest_vessel_m']:.2f}"
        out.append(f"| {r['case']} | {r['trigger']} | {'yes' if r['completed'] else 'NO'} | "
                   f"{'**yes**' if r['collision'] else 'no'} | {cv} | {r['avoidance_starts']} | {r['unnecessary']} | "
                   f"{r.get('stand_offs', 0)} | "
                   f"{sum(x['compliant'] for x in v)}/{len(v)} | {r['time_lost_s']:+.1f} | {r['distance_lost_m']:+.1f} |")
    out += ["", "| trigger | encounter | vessels | compliant | collisions |", "|---|---|---|---|---|"]
    for trig in triggers:
        rows = [r for r in results if r["trigger"] == trig]
        for enc in GIVE_WAY_ENCOUNTERS + STAND_ON_ENCOUNTERS:
            vs = [x for r in rows for x in r["vessels"].values() if x["encounter"] == enc]
            if vs:
                out.append(f"| {trig} | {enc} | {len(vs)} | {100 * sum(x['compliant'] for x in vs) / len(vs):.0f} % | "
                           f"{_collisions(vs)} |")
    out += ["", "| encounter | traffic behaviour | vessels | " + " | ".join(f"{t}: compliant, collisions" for t in triggers)
            + " |", "|---|---|---|" + "---|" * len(triggers)]
    for enc in GIVE_WAY_ENCOUNTERS + STAND_ON_ENCOUNTERS:
        for behaviour in sorted({x.get("behaviour") for r in results for x in r["vessels"].values()
                                 if x["encounter"] == enc}, key=str):
            cells, n = [], 0
            for trig in triggers:
                vs = [x for r in results if r["trigger"] == trig for x in r["vessels"].values()
                      if x["encounter"] == enc and x.get("behaviour") == behaviour]
                n = len(vs)
                cells.append(f"{sum(x['compliant'] for x in vs)}/{len(vs)}, {_collisions(vs)}")
            out.append(f"| {enc} | {behaviour} | {n} | " + " | ".join(cells) + " |")
    out += ["", "| trigger | missions | collisions | avoidance starts | unnecessary | time lost (median s) |",
            "|---|---|---|---|---|---|"]
    for trig in triggers:
        rows = [r for r in results if r["trigger"] == trig]
        out.append(f"| {trig} | {len(rows)} | {sum(r['collision'] for r in rows)} "
                   f"({100 * sum(r['collision'] for r in rows) / max(len(rows), 1):.0f} %) | "
                   f"{sum(r['avoidance_starts'] for r in rows)} | {sum(r['unnecessary'] for r in rows)} | "
                   f"{float(np.median([r['time_lost_s'] for r in rows])):+.1f} |")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
