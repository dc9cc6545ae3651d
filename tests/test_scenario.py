"""Scenario files of the world simulator: the example, every validation rule, resolution."""

import math
import pathlib

import numpy as np
import pytest

from runtime.constants import BUOY_RADIUS_M, OBSTACLE_RADIUS_M, RADAR_BEAMS, RADAR_RANGE_M
from runtime.conventions import enu_to_geodetic
from runtime.mission import MissionError
from sitl.scenario import (
    ConstantObstacle, EncounterObstacle, ResolvedConstant, ResolvedEncounter, ScenarioError, load_scenario,
    parse_scenario,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SRC = "scenario.yaml"


def encounter(**over):
    item = {"id": "O1", "encounter": "head_on", "trigger": {"x": 0.0, "y": 20.0, "radius_m": 3.0},
            "distance_m": 10.5, "speed_mps": 1.0}
    item.update(over)
    return {k: v for k, v in item.items() if v is not None}


def constant(**over):
    item = {"id": "C1", "start": {"x": 10.0, "y": 0.0}, "course_deg": 270.0, "speed_mps": 1.0}
    item.update(over)
    return {k: v for k, v in item.items() if v is not None}


def scenario(*obstacles, **top):
    data = {"buoys": [{"id": "B1", "position": {"x": 0.0, "y": 60.0}}], "obstacles": list(obstacles)}
    data.update(top)
    return data


def errors_of(data, base_dir=None):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, SRC, base_dir=base_dir)
    return str(info.value).splitlines()


def one_error(data, field, base_dir=None):
    lines = errors_of(data, base_dir)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{SRC}: {field}: "), lines[0]
    return lines[0]


# ------------------------------------------------------------------ the example and the model
def test_example_is_the_papers_multi_buoy_scenario():
    s = load_scenario(EXAMPLES / "scenario_multi_buoy.yaml")
    assert [b.id for b in s.buoys] == ["B1", "B2"] and s.mission is not None
    assert pathlib.Path(s.mission_path).resolve() == (EXAMPLES / "buoys.yaml").resolve()
    o1, o2 = s.obstacles
    assert (o1.encounter, o2.encounter) == ("head_on", "right_crossing")
    for o in (o1, o2):
        assert o.radius_m == 0.75 and o.speed_mps == pytest.approx(1.0) and o.assumed_own_speed_mps == 2.0
        assert o.distance_m - o.radius_m > s.radar.range_m          # spawned just outside radar range
        assert o.distance_m - o.radius_m < s.radar.range_m + 1.0
    assert s.wind.speed_mps == 1.0 and s.wind.towards_enu_rad == pytest.approx(0.0, abs=1e-12)  # towards east
    r = s.resolve(22.25, 113.53)
    np.testing.assert_allclose(r.buoy_xy, [[0.0, 60.0], [50.0, 90.0]])
    # each trigger is a circle round the buoy of its leg, wide enough that any approach path
    # fires it before the orbit (and the radar's reach of it), and excluding the leg's start:
    # home for O1 (leg home -> B1), B1's orbit for O2 (leg B1 -> B2)
    for o, buoy, leg_start, start_radius in ((r.obstacles[0], (0.0, 60.0), (0.0, 0.0), 0.0),
                                             (r.obstacles[1], (50.0, 90.0), (0.0, 60.0), 5.0)):
        assert o.trigger_xy == buoy
        assert o.trigger_radius_m > 5.0 + s.radar.range_m
        assert math.dist(buoy, leg_start) > o.trigger_radius_m + start_radius


def test_defaults_and_compass_courses():
    s = parse_scenario(scenario(constant(), encounter()), SRC)
    c, e = s.obstacles
    assert isinstance(c, ConstantObstacle) and isinstance(e, EncounterObstacle)
    assert c.radius_m == e.radius_m == OBSTACLE_RADIUS_M
    assert (e.course_offset_deg, e.miss_m, e.assumed_own_speed_mps) == (0.0, 0.0, None)
    assert c.course_enu_rad == pytest.approx(-math.pi)     # compass 270 (west) = ENU ±π, wrapped to [-π, π)
    assert s.radar.beams == RADAR_BEAMS and s.radar.range_m == RADAR_RANGE_M and s.radar.rate_hz == 10.0
    assert s.buoy_radius_m == BUOY_RADIUS_M and s.duration_s is None and s.origin is None
    r = s.resolve()
    rc, re_ = r.obstacles
    assert isinstance(rc, ResolvedConstant) and isinstance(re_, ResolvedEncounter)
    np.testing.assert_allclose(rc.velocity_xy, [-1.0, 0.0], atol=1e-12)
    # a positive (clockwise) compass offset is a negative ENU angle
    e2 = parse_scenario(scenario(encounter(course_offset_deg=10.0)), SRC).obstacles[0]
    assert e2.course_offset_enu_rad == pytest.approx(-math.radians(10.0))


def test_wind_from_is_converted_to_towards():
    s = parse_scenario(scenario(wind={"speed_mps": 1.0, "from_deg": 270.0}), SRC)
    assert s.wind.towards_deg == pytest.approx(90.0)


def test_no_buoys_is_a_world_with_obstacles_only():
    s = parse_scenario({"obstacles": [constant()]}, SRC)
    assert s.buoys == () and s.resolve().buoy_xy.shape == (0, 2)


def test_geodetic_positions_resolve_around_the_vehicle_home():
    lat, lon = enu_to_geodetic(10.0, 0.0, 22.25, 113.53)
    s = parse_scenario(scenario(constant(start={"lat": float(lat), "lon": float(lon)})), SRC)
    assert s.needs_origin
    with pytest.raises(ScenarioError, match="origin"):
        s.resolve()
    np.testing.assert_allclose(s.resolve(22.25, 113.53).obstacles[0].start_xy, [10.0, 0.0], atol=1e-6)


def test_scenario_error_is_a_mission_error():
    assert issubclass(ScenarioError, MissionError)


# ------------------------------------------------------------------ validation: one test per rule
def test_unknown_top_level_key_suggests_the_closest():
    line = one_error(scenario(obstacle=[]), "obstacle")
    assert "unknown key" in line and "did you mean 'obstacles'?" in line


def test_unknown_obstacle_key_rejected_with_hint():
    line = one_error(scenario(encounter(sped_mps=2.0)), "obstacles[0].sped_mps")
    assert "did you mean 'speed_mps'?" in line


def test_key_of_the_other_kind_rejected():
    one_error(scenario(constant(miss_m=1.0)), "obstacles[0].miss_m")


def test_bad_encounter_name_with_hint():
    line = one_error(scenario(encounter(encounter="head-on")), "obstacles[0].encounter")
    assert "did you mean 'head_on'?" in line
    line = one_error(scenario(encounter(encounter="tbone")), "obstacles[0].encounter")
    assert "expected one of overtaking, head_on, right_crossing, left_crossing" in line


def test_encounter_name_case_insensitive():
    assert parse_scenario(scenario(encounter(encounter=" Head_On ")), SRC).obstacles[0].encounter == "head_on"


@pytest.mark.parametrize("field", ["speed_mps", "radius_m"])
def test_negative_speed_or_radius(field):
    line = one_error(scenario(encounter(**{field: -1.0})), f"obstacles[0].{field}")
    assert "got -1.0" in line
    one_error(scenario(constant(**{field: -1.0})), f"obstacles[0].{field}")


def test_zero_radius_rejected_zero_speed_allowed():
    one_error(scenario(constant(radius_m=0.0)), "obstacles[0].radius_m")
    assert parse_scenario(scenario(constant(speed_mps=0.0)), SRC).obstacles[0].speed_mps == 0.0


def test_missing_trigger():
    line = one_error(scenario(encounter(trigger=None)), "obstacles[0].trigger")
    assert "required key missing" in line


def test_trigger_needs_a_radius_and_a_point():
    one_error(scenario(encounter(trigger={"x": 0.0, "y": 20.0})), "obstacles[0].trigger.radius_m")
    one_error(scenario(encounter(trigger={"x": 0.0, "radius_m": 2.0})), "obstacles[0].trigger.y")


def test_neither_start_nor_encounter():
    line = one_error(scenario({"id": "X", "speed_mps": 1.0}), "obstacles[0]")
    assert "start" in line and "encounter" in line


def test_both_start_and_encounter():
    one_error(scenario(constant(encounter="head_on")), "obstacles[0]")


def test_missing_mission_file(tmp_path):
    line = one_error({"mission": "nope.yaml"}, "mission", base_dir=tmp_path)
    assert "'nope.yaml'" in line and "no such file" in line


def test_invalid_mission_file_quotes_its_errors(tmp_path):
    (tmp_path / "m.yaml").write_text("buoys:\n  - id: B1\n    position: {x: 0, y: 60}\n    orbit_radius: -3\n")
    lines = errors_of({"mission": "m.yaml"}, base_dir=tmp_path)
    assert lines[0].startswith(f"{SRC}: mission: expected a valid mission file")
    assert any("m.yaml:4: buoys[0].orbit_radius" in ln for ln in lines)


def test_mission_path_is_relative_to_the_scenario_file(tmp_path):
    sub = tmp_path / "worlds"
    sub.mkdir()
    (tmp_path / "m.yaml").write_text("buoys:\n  - id: B1\n    position: {x: 0, y: 60}\n")
    (sub / "s.yaml").write_text("mission: ../m.yaml\n")
    assert [b.id for b in load_scenario(sub / "s.yaml").buoys] == ["B1"]


def test_mission_and_buoys_are_exclusive():
    one_error(scenario(mission="buoys.yaml"), "buoys")


def test_inline_buoys_validated_like_missions():
    line = one_error({"buoys": [{"id": "B1", "position": {"x": 0, "y": 60}, "orbit_radius": -3}]},
                     "buoys[0].orbit_radius")
    assert "positive number of metres" in line


@pytest.mark.parametrize("value, found", [("fast", "'fast' (a string)"), ("1.5", "write it without quotes"),
                                          (True, "true (a boolean)"), (float("nan"), "nan"), (None, "null")])
def test_non_numeric_values(value, found):
    item = encounter()
    item["distance_m"] = value
    line = one_error(scenario(item), "obstacles[0].distance_m")
    assert found in line


def test_non_numeric_course_and_radar_values():
    one_error(scenario(constant(course_deg="north")), "obstacles[0].course_deg")
    one_error(scenario(radar={"beams": 360.5}), "radar.beams")
    one_error(scenario(radar={"rate_hz": 0}), "radar.rate_hz")
    one_error(scenario(radar={"range_m": "10"}), "radar.range_m")


def test_duplicate_obstacle_ids():
    line = one_error(scenario(constant(id="O1"), encounter(id="O1")), "obstacles[1].id")
    assert "unique" in line and "obstacles[0]" in line


def test_spawn_distance_must_exceed_the_radius():
    one_error(scenario(encounter(distance_m=0.5, radius_m=0.75)), "obstacles[0].distance_m")


def test_overtaken_vessel_must_be_slower_than_the_assumed_own_speed():
    one_error(scenario(encounter(encounter="overtaking", speed_mps=2.0, assumed_own_speed_mps=2.0)),
              "obstacles[0].speed_mps")


def test_wind_needs_a_direction_when_blowing():
    one_error(scenario(wind={"speed_mps": 1.0}), "wind.towards_deg")
    line = one_error(scenario(wind={"speed_mps": 1.0, "direction_deg": 90}), "wind.direction_deg")
    assert "ambiguous" in line and "towards_deg" in line


def test_scenario_origin_must_match_the_missions(tmp_path):
    (tmp_path / "m.yaml").write_text("origin: {lat: 22.25, lon: 113.53}\nbuoys:\n  - id: B1\n"
                                     "    position: {x: 0, y: 60}\n")
    one_error({"mission": "m.yaml", "origin": {"lat": 22.26, "lon": 113.53}}, "origin", base_dir=tmp_path)
    s = parse_scenario({"mission": "m.yaml"}, SRC, base_dir=tmp_path)
    assert s.origin == (22.25, 113.53) and s.origin_source == "mission"


def test_all_errors_at_once_with_lines(tmp_path):
    path = tmp_path / SRC
    path.write_text("buoys:\n  - id: B1\n    position: {x: 0, y: 60}\nobstacles:\n"
                    "  - id: O1\n    encounter: headon\n    distance_m: -2\n    speed_mps: 1\n"
                    "    trigger: {x: 0, y: 10, radius_m: 2}\nradar: {beems: 360}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 3, lines
    assert lines[0].startswith(f"{path}:6: obstacles[0].encounter: ") and "did you mean 'head_on'?" in lines[0]
    assert lines[1].startswith(f"{path}:7: obstacles[0].distance_m: ")
    assert lines[2].startswith(f"{path}:10: radar.beems: ")


@pytest.mark.parametrize("text, message", [
    ("", "the file is empty"), ("obstacles: [\n", "invalid YAML"), ("radar: {}\nradar: {}\n", "duplicate key"),
    ("- 1\n", "expected a mapping")])
def test_file_level_errors(tmp_path, text, message):
    path = tmp_path / SRC
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")


@pytest.mark.parametrize("data", [None, 3, "text", [], {"obstacles": "x"}, {"obstacles": [None]},
                                  {"radar": []}, {"wind": 2}, {1: 2}, {"obstacles": [{"id": [1]}]}])
def test_never_any_other_exception(data):
    with pytest.raises(ScenarioError):
        parse_scenario(data, SRC)


# ------------------------------------------------------------------ traffic behaviour
def test_behaviour_defaults_to_hold_and_is_carried_to_the_resolved_obstacles():
    s = parse_scenario(scenario(encounter(), constant(behaviour=" Give_Way ")), SRC)
    assert [o.behaviour for o in s.obstacles] == ["hold", "give_way"]
    assert [o.behaviour for o in s.resolve().obstacles] == ["hold", "give_way"]
    s = parse_scenario(scenario(encounter(behaviour="late"), constant(behaviour="ignore")), SRC)
    assert [o.behaviour for o in s.resolve().obstacles] == ["late", "ignore"]


@pytest.mark.parametrize("value, hint", [("give-way", "did you mean 'give_way'?"), ("giveway", "did you mean 'give_way'?"),
                                         (3, "got 3")])
def test_a_wrong_behaviour_is_an_error_with_a_did_you_mean(value, hint):
    line = one_error(scenario(constant(behaviour=value)), "obstacles[0].behaviour")
    assert "expected one of hold, give_way, late, ignore" in line and hint in line


def test_behaviour_errors_name_the_file_and_line(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("buoys:\n  - id: B1\n    position: {x: 0, y: 60}\nobstacles:\n"
                    "  - id: C1\n    start: {x: 10, y: 0}\n    course_deg: 270\n    speed_mps: 1\n"
                    "    behavior: late\n"
                    "  - id: O1\n    encounter: head_on\n    trigger: {x: 0, y: 20, radius_m: 3}\n"
                    "    distance_m: 11\n    speed_mps: 1\n    behaviour: giveway\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    lines = str(info.value).splitlines()
    assert lines == [
        f"{path}:9: obstacles[0].behavior: unknown key, expected one of id, start, course_deg, speed_mps, radius_m, "
        "behaviour; did you mean 'behaviour'?",
        f"{path}:15: obstacles[1].behaviour: expected one of hold, give_way, late, ignore, got 'giveway' (a string); "
        "did you mean 'give_way'?"]


def test_the_world_can_fly_another_mission_than_the_one_its_scenario_names():
    s = load_scenario(EXAMPLES / "scenario_multi_buoy.yaml", EXAMPLES / "buoys_geodetic.yaml")
    assert pathlib.Path(s.mission_path).resolve() == (EXAMPLES / "buoys_geodetic.yaml").resolve()
    assert s.origin == pytest.approx((22.25, 113.53))               # the mission's own origin
    np.testing.assert_allclose(s.resolve().buoy_xy, [[0.0, 60.0], [50.0, 90.0]], atol=0.05)
