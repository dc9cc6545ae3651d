"""Named traffic cases: buoys, home and vessels with behaviours, for the closed loop and the socket chain.

Each :class:`Case` is a buoy layout (:data:`LAYOUTS`, MissionPlan-compatible: ids, centres,
home) and a traffic list written as the scenario file writes its ``obstacles`` (compass
degrees, ``behaviour`` per vessel; ``docs/scenario-file.md``), validated by
:func:`sitl.scenario.parse_scenario` like any file. Every case starts at home heading north
with 1 m/s of wind towards east (:func:`sitl.closed_loop.fly`'s defaults).

================================  ===========================================================
function                          gives
================================  ===========================================================
:func:`case_names`                every case's name, in library order
:func:`random_cases`              cases drawn at random (seeded), beyond the library
:func:`get_case`                  the :class:`Case` (``tests`` says what it tests)
:func:`case_plan`                 its :class:`runtime.decide.MissionPlan`
:func:`case_traffic`              its vessels for ``fly(plan, policies, traffic=...)``: the
                                  resolved obstacles ``usv-sim-world`` runs for the same file
:func:`case_scenario_data`        its scenario file as YAML-ready data (``mission:`` a file
                                  of :func:`layout_mission_data`, or the buoys inline)
:func:`write_case`                the scenario file and its mission file, for ``usv-sim-world``
================================  ===========================================================

A few cases are shipped in ``examples/scenarios/`` (written by :func:`write_case`).
"""

from __future__ import annotations

import difflib
import math
import os
import textwrap
from dataclasses import dataclass

import numpy as np
import yaml

from runtime.decide import MissionPlan
from sitl.scenario import ResolvedConstant, ResolvedEncounter, parse_scenario
from sitl.traffic import BEHAVIOURS
from sitl.world import ENCOUNTERS

WIND = {"speed_mps": 1.0, "towards_deg": 90.0}
"""The closed loop's default wind (1 m/s towards east, §4.2), written into every case's file."""


@dataclass(frozen=True)
class Layout:
    """Buoys in visiting order (id, (x, y) m) and home, local ENU metres; 5 m orbits, either sense."""

    buoys: tuple[tuple[str, tuple[float, float]], ...]
    home_xy: tuple[float, float] = (0.0, 0.0)


LAYOUTS = {
    "one_buoy": Layout((("B1", (0.0, 50.0)),)),
    "two_buoys": Layout((("B1", (0.0, 30.0)), ("B2", (0.0, 75.0)))),
}


@dataclass(frozen=True)
class Case:
    name: str
    tests: str
    """What the case tests, for people."""
    layout: str
    """A key of :data:`LAYOUTS`."""
    obstacles: tuple[dict, ...]
    """The scenario file's ``obstacles`` entries."""
    max_time_s: float = 300.0


def _encounter(oid, kind, trigger_xy, behaviour, *, radius_m=3.0, distance_m=11.0, speed_mps=1.0, **extra) -> dict:
    return {"id": oid, "encounter": kind, "trigger": {"x": trigger_xy[0], "y": trigger_xy[1], "radius_m": radius_m},
            "distance_m": distance_m, "speed_mps": speed_mps, "assumed_own_speed_mps": 2.0, **extra,
            "behaviour": behaviour}


def _vessel(oid, start_xy, course_deg, speed_mps, behaviour) -> dict:
    return {"id": oid, "start": {"x": start_xy[0], "y": start_xy[1]}, "course_deg": course_deg,
            "speed_mps": speed_mps, "behaviour": behaviour}


_DUTY = {  # the vessel's COLREGs duty in each encounter of sitl.world (the own ship's view)
    "head_on": "gives way too (rule 14: both turn to starboard)",
    "overtaking": "stands on: the own ship overtakes it and keeps clear (rule 13)",
    "right_crossing": "stands on: it has the own ship on its port side, the own ship gives way (rule 15)",
    "left_crossing": "gives way: it has the own ship on its starboard side (rule 15), the own ship stands on",
}
_DOES = {
    "hold": "holds course and speed (the scripted obstacle)",
    "give_way": "acts as COLREGs require of it, early and by a large starboard turn",
    "late": "gives way only at the last moment (TCPA 2 s)",
    "ignore": "never gives way, whatever its duty",
}


def _matrix() -> list[Case]:
    """Each encounter of :data:`sitl.world.ENCOUNTERS` with each behaviour, on the leg to one buoy."""
    out = []
    for kind in ENCOUNTERS:
        for b in BEHAVIOURS:
            speed = 0.6 if kind == "overtaking" else 1.0
            out.append(Case(f"{kind}_{b}", f"{kind.replace('_', '-')} encounter on the first leg, spawned just "
                                           f"outside radar range on a collision course. Its duty: it {_DUTY[kind]}; "
                                           f"here it {_DOES[b]}", "one_buoy",
                            (_encounter("V1", kind, (0.0, 12.0), b, speed_mps=speed),)))
    return out


def _situations() -> list[Case]:
    head_on_exit = lambda b: _encounter("V1", "head_on", (0.0, 44.0), b, radius_m=6.0)  # noqa: E731
    overtaken = lambda b: _vessel("V1", (3.0, 45.0), 0.0, 0.5, b)                       # noqa: E731
    crossers = lambda b, c: (_vessel("V1", (-30.0, 52.5), 90.0, 1.0, b),                # noqa: E731
                             _vessel("V2", (35.0, 47.0), 270.0, 1.0, c))
    faster = lambda b: _vessel("V1", (0.0, -14.0), 0.0, 3.0, b)                         # noqa: E731
    return [
        Case("head_on_leaving_buoy", "a head-on vessel met just after leaving an inspected buoy (B1) for the "
             "next: avoidance starts beside an orbit; the vessel gives way too", "two_buoys", (head_on_exit("give_way"),)),
        Case("head_on_leaving_buoy_ignore", "as head_on_leaving_buoy, the vessel ignoring its duty", "two_buoys",
             (head_on_exit("ignore"),)),
        Case("overtaking_across_next_orbit", "a slower vessel (0.5 m/s) the own ship overtakes on the leg B1 -> B2, "
             "its track running 3 m from B2 through B2's orbit while the own ship arrives there", "two_buoys",
             (overtaken("hold"),)),
        Case("overtaking_across_next_orbit_give_way", "as overtaking_across_next_orbit; the vessel stands on while "
             "overtaken and gives way once the orbiting own ship is on its starboard side", "two_buoys",
             (overtaken("give_way"),)),
        Case("vessels_crossing_orbit", "two vessels crossing B1's orbit from either side, 2.5 m north and 3 m "
             "south of the buoy, while the own ship circles it, both giving way as their role towards the orbiting own ship requires", "one_buoy",
             crossers("give_way", "give_way")),
        Case("vessels_crossing_orbit_hold", "as vessels_crossing_orbit, both holding course and speed",
             "one_buoy", crossers("hold", "hold")),
        Case("lingering_at_radar_edge", "vessels on the edge of the 10 m radar range: two drifting 15.5 m beside "
             "B1 (9.75 m from the orbit's nearest point to their surface) and one pacing the first leg 10.5 m "
             "abeam at the own ship's speed: returns that come and go without closing", "one_buoy",
             (_vessel("V1", (15.5, 50.0), 0.0, 0.05, "hold"), _vessel("V2", (-15.5, 52.0), 180.0, 0.05, "hold"),
              _vessel("V3", (10.5, 0.0), 0.0, 2.0, "hold"))),
        Case("several_vessels_converging", "three vessels at once on collision courses on the first leg: head-on "
             "(gives way), from starboard (stands on, holds) and from port (gives way late)", "one_buoy",
             (_encounter("V1", "head_on", (0.0, 12.0), "give_way"),
              _encounter("V2", "right_crossing", (0.0, 12.0), "hold", distance_m=12.0),
              _encounter("V3", "left_crossing", (0.0, 12.0), "late", distance_m=12.0))),
        Case("busy_orbit", "while the own ship circles B1: a vessel crossing the orbit eastwards that gives way, "
             "one crossing westwards that ignores its duty, and one lingering at the radar's edge", "one_buoy",
             crossers("give_way", "ignore") + (_vessel("V3", (15.5, 50.0), 0.0, 0.05, "hold"),)),
        Case("overtaken_by_faster_vessel", "a faster vessel (3 m/s) coming up from astern on the own ship's "
             "track and overtaking it (rule 13: the overtaker keeps out of the way), here holding on", "one_buoy",
             (faster("hold"),)),
        Case("overtaken_by_faster_vessel_give_way", "as overtaken_by_faster_vessel; the overtaker gives way, "
             "turning to starboard, and resumes its course once clear abeam", "one_buoy", (faster("give_way"),)),
    ]


CASES = {c.name: c for c in _matrix() + _situations()}


def case_names() -> list[str]:
    return list(CASES)


def get_case(name: str) -> Case:
    if name not in CASES:
        close = difflib.get_close_matches(name, CASES, n=1)
        raise KeyError(f"unknown case {name!r}" + (f"; did you mean {close[0]!r}?" if close else ""))
    return CASES[name]


def random_cases(count: int, seed: int = 0) -> list[Case]:
    """``count`` cases drawn at random (reproducible by ``seed``), for collision rates the
    library's few cases cannot show: a layout, 1–3 vessels (1 in half the cases, 3 in a fifth),
    each of a random encounter type and behaviour, spawned 10.5–12 m away (just outside radar
    range) when the own ship enters a trigger disc of 3–6 m: on the first leg (a third of
    them), on a buoy's orbit (a third) or on the way home. Spawned on a collision course
    missed by up to ±1 m, its course off the encounter's by up to ±15°, at 0.6–1.5 m/s
    (overtaken vessels 0.4–0.8 m/s)."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(count):
        layout = str(rng.choice(sorted(LAYOUTS)))
        lay = LAYOUTS[layout]
        centres = [np.array(xy) for _, xy in lay.buoys]
        home = np.array(lay.home_xy)
        vessels = []
        for j in range(int(rng.choice([1, 2, 3], p=[0.5, 0.3, 0.2]))):
            kind, behaviour = str(rng.choice(ENCOUNTERS)), str(rng.choice(BEHAVIOURS))
            where = int(rng.integers(3))
            if where == 0:      # on the first leg
                at = home + rng.uniform(0.2, 0.8) * (centres[0] - home)
            elif where == 1:    # on an orbit
                angle = rng.uniform(0.0, 2 * math.pi)
                at = centres[int(rng.integers(len(centres)))] + rng.uniform(4.0, 6.0) * np.array([math.cos(angle),
                                                                                                     math.sin(angle)])
            else:               # on the way home
                at = centres[-1] + rng.uniform(0.3, 0.8) * (home - centres[-1])
            speed = rng.uniform(0.4, 0.8) if kind == "overtaking" else rng.uniform(0.6, 1.5)
            vessels.append(_encounter(f"V{j + 1}", kind, (round(float(at[0]), 2), round(float(at[1]), 2)), behaviour,
                                      radius_m=round(float(rng.uniform(3.0, 6.0)), 2),
                                      distance_m=round(float(rng.uniform(10.5, 12.0)), 2),
                                      speed_mps=round(float(speed), 2),
                                      course_offset_deg=round(float(rng.uniform(-15.0, 15.0)), 1),
                                      miss_m=round(float(rng.uniform(-1.0, 1.0)), 2)))
        cases.append(Case(f"random_{seed}_{i:04d}", "drawn by random_cases", layout, tuple(vessels)))
    return cases


def layout_mission_data(layout: str) -> dict:
    """The mission file (``docs/mission-file.md``) of a layout: its buoys and home."""
    lay = LAYOUTS[layout]
    return {"buoys": [{"id": bid, "position": {"x": xy[0], "y": xy[1]}} for bid, xy in lay.buoys],
            "home": {"x": lay.home_xy[0], "y": lay.home_xy[1]}}


def _case(name_or_case: str | Case) -> Case:
    return name_or_case if isinstance(name_or_case, Case) else get_case(name_or_case)


def case_scenario_data(name: str | Case, mission_path: str | None = None) -> dict:
    """The case's scenario file: ``mission: mission_path`` when given, else the buoys inline."""
    case = _case(name)
    where = {"mission": mission_path} if mission_path else {"buoys": layout_mission_data(case.layout)["buoys"]}
    return {**where, "obstacles": [dict(o) for o in case.obstacles], "wind": dict(WIND), "duration_s": case.max_time_s}


def case_plan(name: str | Case) -> MissionPlan:
    lay = LAYOUTS[_case(name).layout]
    return MissionPlan.of([xy for _, xy in lay.buoys], lay.home_xy, buoy_ids=[bid for bid, _ in lay.buoys])


def case_traffic(name: str | Case) -> list[ResolvedConstant | ResolvedEncounter]:
    """The case's vessels for :func:`sitl.closed_loop.fly` ``traffic=``, parsed and placed as
    ``usv-sim-world`` parses and places the case's file."""
    scenario = parse_scenario(case_scenario_data(name), f"<case {_case(name).name}>")
    return list(scenario.resolve().obstacles)


def write_case(name: str | Case, folder: str | os.PathLike) -> str:
    """Write ``<folder>/<name>.yaml`` and its mission ``<folder>/missions/<layout>.yaml`` (a
    library case by name, or any :class:`Case`); returns the scenario's path."""
    case = _case(name)
    name = case.name
    os.makedirs(os.path.join(folder, "missions"), exist_ok=True)
    mission = os.path.join("missions", f"{case.layout}.yaml")
    with open(os.path.join(folder, mission), "w") as f:
        f.write(f"# Buoys and home of the scenario library's {case.layout!r} layout (sitl/scenario_library.py).\n")
        yaml.safe_dump(layout_mission_data(case.layout), f, sort_keys=False)
    path = os.path.join(folder, f"{name}.yaml")
    with open(path, "w") as f:
        f.write(f"# Scenario library case {name!r} (sitl/scenario_library.py), for usv-sim-world; the runtime\n"
                f"# flies {mission}. Schema: docs/scenario-file.md.\n#\n")
        f.write("".join(f"# {line}\n" for line in textwrap.wrap(case.tests, 96)))
        yaml.safe_dump(case_scenario_data(case, mission), f, sort_keys=False)
    return path

