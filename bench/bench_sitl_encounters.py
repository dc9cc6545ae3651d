"""The scenario library's traffic on ArduRover SITL: each case flown by the bare ``usv-runtime``
command (avoidance on radar target tracks), judged by the world simulator's truth with the
same judge as the closed loop (:func:`sitl.encounter_evaluation.judge`).

Per case: ArduRover SITL (motorboat, its own free instance, speed-up 5), ``usv-sim-world``
playing the case's traffic on SERIAL1 (its world starting when the boat makes way, as in the
closed loop) and ``usv-runtime`` on SERIAL0. Both fly the case's
mission with an origin at SITL's start position, so that they place it alike. Prints exit code,
collision, closest vessel and buoy, avoidance starts, unnecessary manoeuvres and compliant
vessels per case, then the totals.

    python bench/bench_sitl_encounters.py [--cases NAME,...] [--waves] [--json out/sitl-encounters.json]
    python bench/bench_sitl_encounters.py --random N [--seed S] ...   (cases drawn as usv-eval encounters --random)

Needs ``ARDUROVER_SITL`` (and ``ARDUROVER_DEFAULTS``; see sitl/ardurover.py). About a minute of
wall time per case.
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

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime.children import die_with_parent  # noqa: E402
from runtime.embedded import free_port  # noqa: E402
from sitl.ardurover import ArduRoverSitl, sitl_available  # noqa: E402
from sitl.closed_loop import Flight  # noqa: E402
from sitl.encounter_evaluation import judge  # noqa: E402
from sitl.encounter_evaluation import GIVE_WAY_ENCOUNTERS, STAND_ON_ENCOUNTERS  # noqa: E402
from sitl.scenario_library import Case, case_names, get_case, random_cases, write_case  # noqa: E402

START_ON_WAY_MPS = 1.0
"""The world starts when the boat first makes this speed (``usv-sim-world --start-on-way``): the
closed loop's boat starts under way, while on SITL the runtime takes half a minute to check,
arm and set off, and a constant vessel would otherwise have passed, or run into the boat at rest."""
WALL_TIMEOUT_S = 420.0
"""A case that has not ended by then is stopped (the runtime gets SIGINT and holds the boat)."""


def fly_case(case: Case, work: Path, waves: bool) -> tuple[int, list[dict], dict]:
    """(runtime exit code, its log records, the world's record) of one case on SITL."""
    scenario = Path(write_case(case, work))
    data = yaml.safe_load(scenario.read_text())
    mission = work / data["mission"]
    m = yaml.safe_load(mission.read_text())
    m["origin"] = {"lat": ArduRoverSitl.DEFAULT_HOME[0], "lon": ArduRoverSitl.DEFAULT_HOME[1]}
    mission.write_text(yaml.safe_dump(m, sort_keys=False))
    log, record = work / "runtime-log.jsonl", work / "world.json"
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with ArduRoverSitl(speedup=5, workdir=work / "sitl", params={"SIM_WAVE_ENABLE": int(waves)}) as sitl:
        with open(work / "world.log", "w") as world_log, open(work / "runtime.log", "w") as runtime_log:
            world = subprocess.Popen([sys.executable, "-m", "sitl.world_sim", "--scenario", str(scenario), "--link",
                                      sitl.serial1, "--zenoh-listen", zenoh, "--record", str(record),
                                      "--start-on-way", str(START_ON_WAY_MPS), "--quiet"],
                                     stdout=world_log, stderr=subprocess.STDOUT, preexec_fn=die_with_parent())
            try:
                runtime = subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link",
                                            sitl.serial0, "--arm", "--zenoh-connect", zenoh, "--log", str(log),
                                            "--quiet"], stdout=runtime_log, stderr=subprocess.STDOUT,
                                           preexec_fn=die_with_parent())
                try:
                    code = runtime.wait(WALL_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    runtime.send_signal(2)
                    code = runtime.wait(30)
            finally:
                world.terminate()
                world.wait(15)
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.exists() else []
    return code, records, json.loads(record.read_text()) if record.exists() else {"obstacles": [], "buoys": []}


def as_flight(code: int, records: list[dict], world: dict) -> Flight:
    """The runtime's log and the world's record as a closed-loop :class:`Flight` for the judge."""
    ticks = [r for r in records if r.get("module") and r.get("x") is not None]
    events = [(r.get("t") or 0.0, r["event"]) for r in records if "event" in r]
    vessels = {o["id"]: [tuple(p) for p in o.get("track", [])] for o in world.get("obstacles", [])}
    closest = {o["id"]: (o.get("closest_approach") or {}).get("surface_m") for o in world.get("obstacles", [])}
    buoys = {b["id"]: (b.get("closest_approach") or {}).get("surface_m") for b in world.get("buoys", [])}
    done = [c for c in closest.values() if c is not None]
    return Flight(code == 0 and any(e == "home reached" for _t, e in events),
                  ticks[-1]["t"] - ticks[0]["t"] if ticks else 0.0,
                  {k: v for k, v in buoys.items() if v is not None}, min(done) if done else None,
                  sum(e.startswith("keep-out: the") for _t, e in events), 0, events=events,
                  track=[(r["t"], r["x"], r["y"], r["module"]) for r in ticks], vessel_tracks=vessels,
                  closest_by_vessel_m=closest)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated library cases (default: all)")
    ap.add_argument("--waves", action="store_true", help="SITL waves on (SIM_WAVE_ENABLE 1)")
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="fly N cases drawn at random (sitl.scenario_library.random_cases) instead of the library")
    ap.add_argument("--seed", type=int, default=0, help="seed of --random (default 0)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.random < 0:
        ap.error("--random: the number of cases cannot be negative")
    missing = sitl_available()
    if missing:
        print(f"bench_sitl_encounters: no ArduRover SITL: {missing}", file=sys.stderr)
        return 2
    names = [c for c in args.cases.split(",") if c] or case_names()
    try:
        cases = ({c.name: c for c in random_cases(args.random, args.seed)} if args.random
                 else {n: get_case(n) for n in names})
    except (KeyError, ValueError) as e:
        ap.error(str(e))
    rows, t0 = [], time.monotonic()
    print("| case | exit | completed | collision | closest vessel (m) | closest buoy (m) | avoidance starts | "
          "unnecessary | stand-offs | compliant vessels |\n|---|---|---|---|---|---|---|---|---|---|", flush=True)
    for n, case in cases.items():
        work = Path(tempfile.mkdtemp(prefix=f"usv-sitl-enc-{n}-"))
        code, records, world = fly_case(case, work, args.waves)
        row = judge(as_flight(code, records, world), case)
        row.update(case=n, exit=code, work=str(work))
        rows.append(row)
        v = row["vessels"].values()
        cv = "—" if row["closest_vessel_m"] is None else f"{row['closest_vessel_m']:.2f}"
        print(f"| {n} | {code} | {'yes' if row['completed'] else 'NO'} | {'**yes**' if row['collision'] else 'no'} | "
              f"{cv} | {row['closest_buoy_m']:.2f} | {row['avoidance_starts']} | {row['unnecessary']} | {row['stand_offs']} | "
              f"{sum(x['compliant'] for x in v)}/{len(v)} |", flush=True)
        print(f"  ({time.monotonic() - t0:.0f} s; files in {work})", file=sys.stderr, flush=True)
    n_col = sum(r["collision"] for r in rows)
    print(f"\n{len(rows)} cases on ArduRover SITL (waves {'on' if args.waves else 'off'}): {n_col} with a collision, "
          f"{sum(r['completed'] for r in rows)} completed, {sum(r['unnecessary'] for r in rows)} unnecessary of "
          f"{sum(r['avoidance_starts'] for r in rows)} avoidance starts")
    for enc in GIVE_WAY_ENCOUNTERS + STAND_ON_ENCOUNTERS:
        vs = [x for r in rows for x in r["vessels"].values() if x["encounter"] == enc]
        if vs:
            print(f"  {enc}: {sum(x['compliant'] for x in vs)}/{len(vs)} vessels compliant")
    odd = [r for r in rows if r["through_buoy"]]
    print(f"  a vessel through a buoy: {len(odd)} missions, {sum(r['collision'] for r in odd)} with a collision")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
