"""The encounter evaluation's judge (sitl/encounter_evaluation.py, ``usv-eval encounters``) on
flights built by hand, where each figure is worked out from the geometry."""

import math

import numpy as np
import pytest

from sitl.closed_loop import Flight
from sitl.encounter_evaluation import judge, main
from sitl.scenario_library import Case

DT = 0.2


def own_track(turn_at_s=None, turn_rate_rps=0.0, t_end_s=20.0):
    """North at 2 m/s from (0, 0); from ``turn_at_s`` on, turning at ``turn_rate_rps`` (ENU: + is to port)."""
    out, x, y, psi = [], 0.0, 0.0, math.pi / 2
    for k in range(int(t_end_s / DT) + 1):
        t = k * DT
        out.append((t, x, y, "goal"))
        if turn_at_s is not None and t >= turn_at_s:
            psi += turn_rate_rps * DT
        x, y = x + 2.0 * math.cos(psi) * DT, y + 2.0 * math.sin(psi) * DT
    return out


def vessel_track(start_xy, velocity_xy, t_end_s=20.0):
    return [(k * DT, start_xy[0] + velocity_xy[0] * k * DT, start_xy[1] + velocity_xy[1] * k * DT)
            for k in range(int(t_end_s / DT) + 1)]


def flight(track, vessels, starts, closest):
    return Flight(True, track[-1][0], {"B1": 10.0}, min(closest.values()), 0, 0,
                  events=[(t, "goal -> avoid: a danger") for t in starts], track=track,
                  vessel_tracks=vessels, closest_by_vessel_m=closest)


def case(*obstacles):
    return Case("hand", "by hand", "one_buoy", tuple(obstacles))


def test_a_head_on_vessel_avoided_to_starboard_is_necessary_and_compliant():
    # the vessel 40 m ahead, coming south at 1 m/s: closing at 3 m/s, CPA 0 in 13.3 s at t = 0;
    # avoidance at t = 2 s (TCPA 12.7 s < 15 s horizon), then a turn to starboard (course decreasing)
    own = own_track(turn_at_s=2.0, turn_rate_rps=-0.3)
    ves = {"O1": vessel_track((0.0, 40.0), (0.0, -1.0))}
    row = judge(flight(own, ves, [2.0], {"O1": 5.0}), case({"id": "O1", "encounter": "head_on", "behaviour": "hold"}))
    assert row["unnecessary"] == 0 and not row["collision"]
    assert row["vessels"]["O1"] == {"compliant": True, "closest_m": 5.0, "encounter": "head_on", "behaviour": "hold"}


def test_a_turn_to_port_for_a_head_on_vessel_is_not_compliant_and_a_contact_is_a_collision():
    own = own_track(turn_at_s=2.0, turn_rate_rps=+0.3)
    ves = {"O1": vessel_track((0.0, 40.0), (0.0, -1.0))}
    row = judge(flight(own, ves, [2.0], {"O1": 0.4}), case({"id": "O1", "encounter": "head_on", "behaviour": "ignore"}))
    assert row["collision"] and row["closest_vessel_m"] == 0.4 and not row["vessels"]["O1"]["compliant"]


def test_avoidance_for_a_vessel_whose_true_cpa_is_safe_is_unnecessary():
    # 10 m abeam to the east on a parallel course: the CPA is 10 m, above the safe 4 m
    own = own_track()
    ves = {"O1": vessel_track((10.0, 20.0), (0.0, -1.0))}
    row = judge(flight(own, ves, [1.0, 3.0], {"O1": 9.0}),
                case({"id": "O1", "encounter": "head_on", "behaviour": "hold"}))
    assert row["avoidance_starts"] == 2 and row["unnecessary"] == 2
    # the path: 2 m/s for 20 s
    assert row["path_m"] == pytest.approx(40.0)


def test_a_stand_on_vessel_acting_early_is_not_compliant_but_at_the_last_moment_it_is():
    # a vessel from port crossing: from (-26, 26) east at 2 m/s meets us at (0, 26) at t = 13 s.
    # Acting at t = 2 s (TCPA 11 s > 3.5 s): early, against rule 17(a). At t = 10 s (TCPA 3 s):
    # rule 17(b), and the turn is to starboard
    ves = {"O1": vessel_track((-26.0, 26.0), (2.0, 0.0))}
    spec = {"id": "O1", "encounter": "left_crossing", "behaviour": "ignore"}
    early = judge(flight(own_track(2.0, -0.3), ves, [2.0], {"O1": 3.0}), case(spec))
    late = judge(flight(own_track(10.0, -0.3), ves, [10.0], {"O1": 2.0}), case(spec))
    assert not early["vessels"]["O1"]["compliant"] and late["vessels"]["O1"]["compliant"]
    assert early["unnecessary"] == late["unnecessary"] == 0


def test_the_own_ships_duty_comes_from_the_true_geometry():
    from sitl.encounter_evaluation import stands_on
    north = (0.0, 0.0, 0.0, 2.0)
    assert stands_on((-10.0, 10.0, 1.0, 0.0), north)        # from port, heading east: it gives way
    assert not stands_on((10.0, 10.0, -1.0, 0.0), north)    # from starboard, heading west: we do
    assert not stands_on((0.0, 20.0, 0.0, -1.0), north)     # head-on: both do
    assert stands_on((0.0, -10.0, 0.0, 3.0), north)         # overtaking us from astern: it does
    assert not stands_on((0.0, 10.0, 0.0, 1.0), north)      # we overtake it: we do
    assert not stands_on((3.0, 10.0, 0.0, 0.0), north)      # at rest: kept clear of
    # a vessel 10 m off, 20° on our port bow, at (−3.42, 9.40): we bear −70° (ENU) from it, so
    # −70° − c from its bow on course c. c = 0° (east): −70°, our side of its beam, it gives way
    # (rule 15), and so for 0° ± 15°. c = 40°: −110°, still crossing, but 55° puts us −125°,
    # abaft its beam (> 112.5°), where we would overtake it: in doubt, we give way. c = 70°: −140°
    def course(deg):
        return (-10 * math.sin(math.radians(20)), 10 * math.cos(math.radians(20)),
                math.cos(math.radians(deg)), math.sin(math.radians(deg)))
    assert stands_on(course(0), north)
    assert not stands_on(course(40), north) and not stands_on(course(70), north)


def test_a_manoeuvre_for_a_give_way_vessel_is_not_an_early_act_for_a_stand_on_one():
    # at t = 2 s both are dangerous: O1 from port (stand on, TCPA 11.0 s) and O2 head-on (give
    # way, TCPA 11.3 s). The starboard turn gives way to O2; it is no act of O1's stand-on vessel
    ves = {"O1": vessel_track((-26.0, 26.0), (2.0, 0.0)), "O2": vessel_track((0.0, 40.0), (0.0, -1.0))}
    specs = ({"id": "O1", "encounter": "left_crossing", "behaviour": "hold"},
             {"id": "O2", "encounter": "head_on", "behaviour": "hold"})
    row = judge(flight(own_track(2.0, -0.3), ves, [2.0], {"O1": 3.0, "O2": 3.0}), case(*specs))
    assert row["vessels"]["O1"]["compliant"] and row["vessels"]["O2"]["compliant"]
    port = judge(flight(own_track(2.0, +0.3), ves, [2.0], {"O1": 3.0, "O2": 3.0}), case(*specs))
    assert port["vessels"]["O1"]["compliant"] and port["vessels"]["O2"]["why"] == ["turned to port at 2.0 s, giving way"]


def test_usv_eval_encounters_flies_a_library_case_with_both_triggers(capsys):
    assert main(["--cases", "head_on_leaving_buoy"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| head_on_leaving_buoy |")]
    assert [r.split(" | ")[1] for r in rows] == ["range", "tracks"]
    assert "| head_on | give_way | 1 |" in out


def test_usv_eval_encounters_refuses_an_unknown_case_or_trigger(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--cases", "no_such_case"])
    assert e.value.code == 2 and "unknown case" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--triggers", "sonar"])
    assert "is not range or tracks" in capsys.readouterr().err


def test_a_vessel_whose_hull_overlaps_a_buoy_is_flagged():
    # one_buoy: B1 at (0, 50). V1 runs east along y = 51.5: 1.5 m from the centre, under 0.8 + 0.75 m;
    # V2 along y = 47.0 keeps 3 m off
    own = own_track(t_end_s=20.0)
    vessels = {"V1": np.array(vessel_track((-5.0, 51.5), (1.0, 0.0))),
               "V2": np.array(vessel_track((-5.0, 47.0), (1.0, 0.0)))}
    row = judge(flight(own, vessels, [], {"V1": 30.0, "V2": 30.0}),
                case({"id": "V1", "behaviour": "hold"}, {"id": "V2", "behaviour": "hold"}))
    assert row["through_buoy"] == ["V1"]


def test_random_cases_are_reproducible_valid_scenarios_within_their_stated_ranges():
    from sitl.scenario_library import LAYOUTS, case_traffic, random_cases
    from sitl.traffic import BEHAVIOURS
    from sitl.world import ENCOUNTERS
    cases = random_cases(40, seed=3)
    assert cases == random_cases(40, seed=3) and cases != random_cases(40, seed=4)
    counts = [len(c.obstacles) for c in cases]
    assert set(counts) == {1, 2, 3}
    for c in cases:
        assert c.layout in LAYOUTS and len(case_traffic(c)) == len(c.obstacles)   # parsed like a file
        for o in c.obstacles:
            assert o["encounter"] in ENCOUNTERS and o["behaviour"] in BEHAVIOURS
            assert 10.5 <= o["distance_m"] <= 12.0 and 3.0 <= o["trigger"]["radius_m"] <= 6.0
            assert abs(o["course_offset_deg"]) <= 15.0 and abs(o["miss_m"]) <= 1.0
            low, high = (0.4, 0.8) if o["encounter"] == "overtaking" else (0.6, 1.5)
            assert low <= o["speed_mps"] <= high


def test_usv_eval_encounters_flies_random_cases_and_prints_only_the_summaries(capsys):
    assert main(["--random", "1", "--seed", "5", "--triggers", "tracks"]) == 0
    out = capsys.readouterr().out
    assert "| random_5_0000 |" not in out
    assert "| tracks | 1 | " in out and "a vessel through a buoy" in out
    with pytest.raises(SystemExit):
        main(["--random", "-1"])
