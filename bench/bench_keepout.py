"""Vessels met while orbiting a buoy: the decide unit's keep-out and mirrored avoidance.

Flies the README's mission (``examples/buoys.yaml``) in one process (:mod:`sitl.closed_loop`:
decide unit, shipped ONNX policies, our hull with 1 m/s wind, ray-cast radar) once per
encounter: an obstacle vessel spawned 11 m away on a collision course at a time swept
across the boat's first orbit (of B1), for each encounter type asked for. Each sweep runs
three ways side by side:

* ``as trained``: the avoidance policy's rudder unchecked (the keep-out off);
* ``keep-out`` (the runtime's default): the unit's full-rudder turn away when the course
  runs into a known buoy, on blind ticks too;
* ``keep-out + mirror``: also avoidance flown mirrored, a turn to port, when it starts
  with a buoy on the starboard hand (``DecideConfig.avoid_mirror``).

``--radar-faults SPEC`` (the world simulator's spec, e.g. the ``radar`` setting of
``bench/bench_faults.py``; ``{seed}`` is replaced by the encounter's index) flies every
mission through :class:`sitl.radar_faults.RadarFaultModel` and the runtime's blind rule.

Prints, per way and encounter type: encounters, buoy contacts and vessel contacts (a
surface inside R_usv = 1 m of the own ship's centre), the worst closest approach to each,
missions completed, keep-out turns and mirrored manoeuvres. Writes a chart of one
encounter flown the three ways (``--png``).

    python bench/bench_keepout.py [--from 20 --to 45 --step 1] [--encounters head_on,right_crossing]
                                  [--radar-faults SPEC] [--png docs/img/keepout.png] [--json out/keepout.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime import constants as C  # noqa: E402
from runtime.control import ControlConfig  # noqa: E402
from runtime.decide import DecideConfig, MissionPlan  # noqa: E402
from runtime.mission import load_mission  # noqa: E402
from runtime.plot import mission_chart  # noqa: E402
from runtime.policy import load_policies  # noqa: E402
from sitl.closed_loop import Encounter, fly  # noqa: E402
from sitl import vessel as V  # noqa: E402
from sitl.radar_faults import RadarFaults  # noqa: E402
from training.evaluate import parse_overrides  # noqa: E402

WAYS = {"as trained": dict(keep_out=False, avoid_mirror=False),
        "keep-out (default)": dict(keep_out=True, avoid_mirror=False),
        "keep-out + mirror": dict(keep_out=True, avoid_mirror=True)}


def mission_plan(path: Path) -> MissionPlan:
    """The mission in its local frame, the boat starting at home (or the origin)."""
    return MissionPlan.from_resolved(load_mission(path).resolve(0.0, 0.0, boat_xy=(0.0, 0.0)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", type=Path, default=ROOT / "examples" / "buoys.yaml")
    ap.add_argument("--from", dest="t_from", type=float, default=20.0, help="first spawn time, s (default 20)")
    ap.add_argument("--to", dest="t_to", type=float, default=45.0, help="spawn times up to (excluded), s")
    ap.add_argument("--step", type=float, default=1.0, help="spawn time step, s")
    ap.add_argument("--encounters", default="head_on,right_crossing")
    ap.add_argument("--radar-faults", default="", metavar="SPEC",
                    help="radar faults per mission, {seed} = the encounter's index (default: none)")
    ap.add_argument("--vessel-override", nargs="+", default=[], metavar="KEY=VALUE",
                    help="hull fields (sitl.vessel.VesselParams), e.g. yaw_time_constant_s=1.5")
    ap.add_argument("--rudder-filter", type=float, default=None, metavar="TAU_S", help="as usv-runtime's")
    ap.add_argument("--steering-lag", type=float, default=None, metavar="S",
                    help="as usv-runtime's (default 0.8; the rudder filter is added)")
    ap.add_argument("--trigger", choices=("tracks", "range"), default="tracks",
                    help="when avoidance starts and ends (DecideConfig.avoid_trigger; default tracks)")
    ap.add_argument("--ways", default=",".join(WAYS), help=f"comma-separated, of: {', '.join(WAYS)}")
    ap.add_argument("--example", type=float, default=28.0,
                    help="spawn time of the charted head-on encounter (default 28 s, mid-orbit)")
    ap.add_argument("--png", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if not args.t_to > args.t_from or not args.step > 0:
        ap.error("need --to > --from and --step > 0")
    try:
        RadarFaults.parse(args.radar_faults.replace("{seed}", "0"))
    except ValueError as e:
        ap.error(f"--radar-faults: {e}")
    try:
        overrides = parse_overrides(args.vessel_override)
    except ValueError as e:
        ap.error(str(e))
    params = V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0).replace(**overrides)
    hull_lag_s = C.STEERING_LAG_S if args.steering_lag is None else args.steering_lag
    lag_s = ControlConfig(rudder_filter_s=args.rudder_filter or 0.0, steering_lag_s=hull_lag_s).keep_out_lag_s
    plan = mission_plan(args.mission)
    policies = load_policies()
    size = policies["avoid"].image_size_px
    times = np.arange(args.t_from, args.t_to, args.step)
    kinds = [k for k in args.encounters.split(",") if k]
    ways = {w: WAYS[w] for w in args.ways.split(",") if w}
    results, t0 = {}, time.perf_counter()
    print(f"{len(times)} spawn times x {len(kinds)} encounter types x {len(ways)} ways, trigger {args.trigger}"
          + (f", radar faults {args.radar_faults}" if args.radar_faults else "")
          + (f", hull {' '.join(args.vessel_override)}" if args.vessel_override else "")
          + f", rudder filter {args.rudder_filter or 0:g} s, keep-out lag {lag_s:g} s", flush=True)
    for kind in kinds:
        for way, flags in ways.items():
            cfg = DecideConfig(image_size_px=size, avoid_trigger=args.trigger, **flags)
            rows = []
            for i, t_s in enumerate(times):
                faults = (RadarFaults.parse(args.radar_faults.replace("{seed}", str(i + 1)))
                          if args.radar_faults else None)
                f = fly(plan, policies, cfg, encounter=Encounter(float(t_s), kind), radar_faults=faults,
                        params=params, rudder_filter_s=args.rudder_filter or 0.0,
                        steering_lag_s=hull_lag_s)
                rows.append({"t_spawn_s": float(t_s), "completed": f.completed, "mission_time_s": f.mission_time_s,
                             "closest_buoy_m": min(f.closest_buoy_m.values()), "closest_vessel_m": f.closest_vessel_m,
                             "keep_out_turns": f.keep_out_turns, "mirrored": f.mirrored_avoidances})
            results[(kind, way)] = rows
            print(f"  {kind:15s} {way:18s} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print()
    print(f"| encounter | way | encounters | buoy contacts | vessel contacts | worst buoy (m) | worst vessel (m) "
          f"| completed | median time (s) | keep-out turns | mirrored |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for (kind, way), rows in results.items():
        buoy = [r["closest_buoy_m"] for r in rows]
        vessel = [r["closest_vessel_m"] for r in rows if r["closest_vessel_m"] is not None] or [float("nan")]
        print(f"| {kind} | {way} | {len(rows)} | {sum(b < C.SAFETY_RADIUS_M for b in buoy)} "
              f"| {sum(v < C.SAFETY_RADIUS_M for v in vessel)} | {min(buoy):.2f} | {min(vessel):.2f} "
              f"| {sum(r['completed'] for r in rows)} | {statistics.median(r['mission_time_s'] for r in rows):.1f} "
              f"| {sum(r['keep_out_turns'] for r in rows)} | {sum(r['mirrored'] for r in rows)} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({f"{k}|{w}": r for (k, w), r in results.items()}, indent=1))
        print(f"wrote {args.json}")
    if args.png:
        write_chart(plan, policies, size, args.example, args.png, params, args.rudder_filter or 0.0, hull_lag_s)
        print(f"wrote {args.png}")
    return 0


def write_chart(plan, policies, size, t_spawn, png: Path, params, rudder_filter_s: float, steering_lag_s: float) -> None:
    """The charted encounter flown the three ways, zoomed on the first buoy, side by side."""
    import cv2
    panels = []
    centre = np.asarray(plan.buoy_xy[0], float)
    for way, flags in WAYS.items():
        f = fly(plan, policies, DecideConfig(image_size_px=size, **flags), encounter=Encounter(t_spawn, "head_on"),
                params=params, rudder_filter_s=rudder_filter_s, steering_lag_s=steering_lag_s)
        near = [(x, y, m) for t, x, y, m in f.track if t_spawn - 5 <= t <= t_spawn + 30]
        vessel = np.array([p for p in f.vessel_track if np.hypot(*(np.asarray(p) - centre)) < 25.0]).reshape(-1, 2)
        vessel_m = "never spawned" if f.closest_vessel_m is None else f"{f.closest_vessel_m:.2f} m"
        lines = [f"{way}: closest B1 {f.closest_buoy_m[plan.buoy_ids[0]]:.2f} m, vessel {vessel_m}",
                 f"keep-out turns {f.keep_out_turns}, mirrored manoeuvres {f.mirrored_avoidances}"]
        chart = mission_chart(near, [(plan.buoy_ids[0], *centre, float(plan.orbit_radius_m[0]))], None,
                              obstacles=[vessel], title=f"head-on vessel spawned at t = {t_spawn:g} s", lines=lines)
        panels.append(chart.image)
    height = max(p.shape[0] for p in panels)
    panels = [np.pad(p, ((0, height - p.shape[0]), (0, 0), (0, 0)), constant_values=255) for p in panels]
    png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png), np.hstack(panels))


if __name__ == "__main__":
    sys.exit(main())
