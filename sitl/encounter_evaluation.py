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
* **compliance**, per vessel: no collision, and every avoidance manoeuvre judged by the duty
  the true geometry gave the own ship when it started. Each start is for the dangerous
  vessels then (true CPA under 4 m, TCPA ahead). If the own ship had to give way to one of
  them (head-on, crossing from starboard, overtaking it, a vessel at rest; rules 13–16), the
  manoeuvre is for the soonest such vessel and must start to starboard (course decreasing
  over its first 2 s). If it stood on for all of them (crossing from port, being overtaken;
  rules 13, 15, 17), it is for the soonest, and it may start only when that vessel's true
  TCPA is under 3.5 s or it lies within 6 m (rule 17(b): so close that the give-way vessel
  alone can no longer avoid a collision), and never to port. The duty comes from the
  world's own classifier (:func:`sitl.traffic.encounter_role`), not the runtime's; where a
  vessel's course 15° either way (a radar track's error) would change it, the own ship is in
  doubt and may give way (rules 13(c), 14(c): in doubt, assume the give-way duty); the tables
  group vessels by the encounter they were spawned in, and each failure says why;
* **time / distance lost**: mission time and path length beyond the same mission without traffic;
* **a vessel through a buoy**: a vessel's hull overlapping a buoy's at some time. The world's
  vessels do not see buoys, so a random case can send one through a buoy (and through the
  radar's buoy mask, which hides it); such missions are counted apart in the summary.

    usv-eval encounters [--cases NAME,...] [--triggers range,tracks] [--avoid-mirror] [--json FILE]
    usv-eval encounters --random N [--seed S] ...      (N cases drawn at random, for collision rates)
    usv-eval encounters --radar-faults SPEC ...        (the traffic through the radar fault model)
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
from sitl.radar_faults import RadarFaults
from sitl.traffic import CROSSING_GIVE_WAY, OVERTAKING, OWN_STOPPED, encounter_role
from sitl.scenario_library import case_names, case_plan, case_traffic, get_case, random_cases

GIVE_WAY_ENCOUNTERS = ("head_on", "right_crossing", "overtaking")
STAND_ON_ENCOUNTERS = ("left_crossing",)
TURN_WINDOW_S = 2.0
DOUBT_RAD = math.radians(15.0)
"""A course this far either way of a vessel's true one could be its radar track's (the tracker's
p95 course error: 11–16°, ``bench/bench_tracking.py``): a duty that changes within it is in doubt."""
STOPPED_MPS = 0.1
"""A vessel slower than this is at rest: an obstacle to keep clear of, whatever its heading."""
SAFE_CPA_M = 4.0
"""A vessel whose true CPA is under this, with TCPA ahead within ``HORIZON_S``, is a danger."""
HORIZON_S = 15.0
STAND_ON_ACT_TCPA_S = 3.5
"""Rule 17(b) by the judge: a stand-on vessel may act once the danger's true TCPA is under this …"""
STAND_ON_ACT_RANGE_M = 6.0
"""… or the vessel lies within this. The judge's standard is its own, not read from the
runtime's :class:`DecideConfig`: a change of the runtime's settings is judged by the same rules."""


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


def stands_on(vessel, own) -> bool:
    """Is the own ship the stand-on vessel towards ``vessel``, by the true geometry (x, y, vx, vy
    of both)? Yes when the vessel must keep out of the way: it has the own ship on its
    starboard side in a crossing (rule 15) or overtakes it (rule 13), by the world's own
    classifier (:func:`sitl.traffic.encounter_role`), and stays so with its course
    :data:`DOUBT_RAD` either way; in doubt the own ship gives way (rules 13(c), 14(c)). A
    vessel at rest is kept clear of."""
    if math.hypot(vessel[2], vessel[3]) < STOPPED_MPS:
        return False
    course = math.atan2(vessel[3], vessel[2])
    roles = encounter_role(np.asarray(vessel[:2], float), course + np.array([-DOUBT_RAD, 0.0, DOUBT_RAD]),
                           np.asarray(own[:2], float), np.asarray(own[2:4], float))
    return bool(np.all(np.isin(roles, (CROSSING_GIVE_WAY, OVERTAKING, OWN_STOPPED))))


def avoidance_starts(flight) -> list[float]:
    return [t for t, e in flight.events if e.endswith("-> avoid") or "-> avoid:" in e]


def judge(flight, case) -> dict:
    own = np.array([(t, x, y) for t, x, y, _m in flight.track])
    vessels = {k: np.array(v) for k, v in flight.vessel_tracks.items() if len(v) >= 2}
    kinds = {o["id"]: o.get("encounter") for o in case.obstacles}
    behaviours = {o["id"]: o.get("behaviour", "hold") for o in case.obstacles}
    starts = avoidance_starts(flight)
    unnecessary, per_vessel = 0, {k: {"compliant": True} for k in vessels}
    for t in starts:
        o = _state_at(own, t)
        truth, state = {}, {}
        for k, tr in vessels.items():
            v = _state_at(tr, t)
            if v is not None and o is not None:
                truth[k], state[k] = closest_point_of_approach((v[0] - o[0], v[1] - o[1]), (v[2] - o[2], v[3] - o[3])), v
        if not any(cpa < SAFE_CPA_M and 0 < tcpa <= HORIZON_S for cpa, tcpa in truth.values()):
            unnecessary += 1
        turn = float(wrap_angle(_course_at(own, t + TURN_WINDOW_S) - _course_at(own, t)))
        dangerous = sorted((tcpa, k) for k, (cpa, tcpa) in truth.items() if cpa < SAFE_CPA_M and tcpa > 0)
        give_way = [k for _, k in dangerous if not stands_on(state[k], o)]
        if give_way:        # a manoeuvre for the nearest-in-time vessel it keeps out of the way of
            if turn > 0:
                per_vessel[give_way[0]].setdefault("why", []).append(f"turned to port at {t:.1f} s, giving way")
        elif dangerous:     # standing on for every dangerous vessel: rule 17 for the soonest
            tcpa, k = dangerous[0]
            gap = float(math.hypot(state[k][0] - o[0], state[k][1] - o[1]))
            if turn > 0:
                per_vessel[k].setdefault("why", []).append(f"turned to port at {t:.1f} s, standing on")
            if tcpa > STAND_ON_ACT_TCPA_S and gap > STAND_ON_ACT_RANGE_M:
                per_vessel[k].setdefault("why", []).append(
                    f"acted as the stand-on vessel at {t:.1f} s, TCPA {tcpa:.1f} s, {gap:.1f} m off")
    for k in per_vessel:
        closest = flight.closest_by_vessel_m.get(k)
        per_vessel[k]["closest_m"] = closest
        if closest is not None and closest < C.SAFETY_RADIUS_M:
            per_vessel[k].setdefault("why", []).append(f"collision ({closest:.2f} m)")
        per_vessel[k]["compliant"] = not per_vessel[k].get("why")
        per_vessel[k]["encounter"], per_vessel[k]["behaviour"] = kinds.get(k), behaviours.get(k)
    buoys = np.asarray(case_plan(case).buoy_xy, float).reshape(-1, 2)
    through = sorted(k for k, tr in vessels.items()
                     if np.min(np.hypot(tr[:, None, 1] - buoys[None, :, 0], tr[:, None, 2] - buoys[None, :, 1]))
                     < C.BUOY_RADIUS_M + C.OBSTACLE_RADIUS_M)
    length = float(np.sum(np.hypot(*np.diff(own[:, 1:3], axis=0).T)))
    closest = [c for c in flight.closest_by_vessel_m.values() if c is not None]
    return {"completed": flight.completed, "mission_time_s": flight.mission_time_s, "path_m": length,
            "collision": bool(closest and min(closest) < C.SAFETY_RADIUS_M),
            "closest_vessel_m": min(closest) if closest else None,
            "closest_buoy_m": min(flight.closest_buoy_m.values()),
            "avoidance_starts": len(starts), "unnecessary": unnecessary, "vessels": per_vessel,
            "stand_offs": sum(e.startswith("standing off buoy") for _t, e in flight.events),
            "through_buoy": through}


def main(argv=None, prog: str = "usv-eval encounters") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated library cases (default: all)")
    ap.add_argument("--triggers", default="range,tracks")
    ap.add_argument("--avoid-mirror", action="store_true",
                    help="fly avoidance mirrored beside a buoy to starboard (DecideConfig.avoid_mirror)")
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="fly N cases drawn at random (sitl.scenario_library.random_cases) instead of the library")
    ap.add_argument("--seed", type=int, default=0, help="seed of --random (default 0)")
    ap.add_argument("--radar-faults", default="", metavar="SPEC",
                    help="fly the traffic through the world simulator's radar fault model, e.g. clutter=1 "
                         "({seed}: the case's index; the missions without traffic stay clean)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    names = [c for c in args.cases.split(",") if c] or case_names()
    try:
        RadarFaults.parse(args.radar_faults.replace("{seed}", "0"))
    except ValueError as e:
        ap.error(f"--radar-faults: {e}")
    triggers = [t for t in args.triggers.split(",") if t]
    for t in triggers:
        if t not in ("range", "tracks"):
            ap.error(f"--triggers: {t!r} is not range or tracks")
    if args.random < 0:
        ap.error("--random: the number of cases cannot be negative")
    try:
        cases = ({c.name: c for c in random_cases(args.random, args.seed)} if args.random
                 else {n: get_case(n) for n in names})
    except (KeyError, ValueError) as e:
        ap.error(str(e))
    policies = load_policies()
    size = policies["avoid"].image_size_px
    results, bases, t0 = [], {}, time.perf_counter()
    for i, (n, case) in enumerate(cases.items()):
        plan = case_plan(case)
        for trig in triggers:
            cfg = DecideConfig(image_size_px=size, avoid_trigger=trig, avoid_mirror=args.avoid_mirror)
            if (case.layout, case.max_time_s) not in bases:    # the same mission without traffic
                base = fly(plan, policies, cfg, max_time_s=case.max_time_s)
                bases[case.layout, case.max_time_s] = (base.mission_time_s, judge(base, case)["path_m"])
            base_time_s, base_path_m = bases[case.layout, case.max_time_s]
            faults = RadarFaults.parse(args.radar_faults.replace("{seed}", str(i))) if args.radar_faults else None
            row = judge(fly(plan, policies, cfg, traffic=case_traffic(case), max_time_s=case.max_time_s,
                            radar_faults=faults), case)
            row.update(case=n, trigger=trig, behaviours=sorted({o.get("behaviour", "hold") for o in case.obstacles}),
                       time_lost_s=row["mission_time_s"] - base_time_s, distance_lost_m=row["path_m"] - base_path_m)
            results.append(row)
        print(f"  [{i + 1}/{len(cases)}] {n:40s} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    print()
    print(table(results, triggers, per_case=not args.random))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")
    return 0


def _collisions(vessels) -> int:
    return sum(x["closest_m"] is not None and x["closest_m"] < C.SAFETY_RADIUS_M for x in vessels)


def table(results: list[dict], triggers: list[str], per_case: bool = True) -> str:
    """The markdown tables: per case (``per_case``), per trigger and encounter type, per
    encounter type and traffic behaviour, per trigger."""
    out = ["| case | trigger | completed | collision | closest vessel (m) | avoidance starts | unnecessary "
           "| stand-offs | compliant vessels | time lost (s) | distance lost (m) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"] if per_case else []
    for r in results if per_case else ():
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
    out += ["", "| trigger | missions | completed | collisions | avoidance starts | unnecessary "
            "| time lost (median s) | a vessel through a buoy: missions, collisions |", "|---|---|---|---|---|---|---|---|"]
    for trig in triggers:
        rows = [r for r in results if r["trigger"] == trig]
        odd = [r for r in rows if r.get("through_buoy")]
        out.append(f"| {trig} | {len(rows)} | {sum(r['completed'] for r in rows)} | {sum(r['collision'] for r in rows)} "
                   f"({100 * sum(r['collision'] for r in rows) / max(len(rows), 1):.1f} %) | "
                   f"{sum(r['avoidance_starts'] for r in rows)} | {sum(r['unnecessary'] for r in rows)} | "
                   f"{float(np.median([r['time_lost_s'] for r in rows])):+.1f} | "
                   f"{len(odd)}, {sum(r['collision'] for r in odd)} |")
    return "\n".join(out if per_case else out[1:])


if __name__ == "__main__":
    sys.exit(main())
