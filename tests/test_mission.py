"""Mission file: parsing, every validation rule, geometry, resolution, YAML handling."""

import pathlib
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from runtime import mission as ms
from runtime.constants import BUOY_RADIUS_M, ORBIT_RADIUS_M, ORBIT_TOLERANCE_M
from runtime.conventions import enu_to_geodetic, geodetic_to_enu
from runtime.mission import MissionError, load_mission, parse_mission

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SRC = "buoys.yaml"


def buoy(id_="B1", x=0.0, y=60.0, **extra):
    return {"id": id_, "position": {"x": x, "y": y}, **extra}


def mission(*buoys, **top):
    return {"buoys": list(buoys) or [buoy()], **top}


def errors_of(data, source=SRC):
    with pytest.raises(MissionError) as info:
        parse_mission(data, source)
    return str(info.value).splitlines()


def one_error(data, field):
    lines = errors_of(data)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{SRC}: {field}: "), lines[0]
    return lines[0]


def write(tmp_path, text, name=SRC, encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
    return path


# ------------------------------------------------------------------ the examples
def test_local_example_is_the_multi_buoy_scenario():
    m = load_mission(EXAMPLES / "buoys.yaml")
    assert [b.id for b in m.buoys] == ["B1", "B2"]
    assert all(not b.position.is_geodetic for b in m.buoys)
    assert all(b.orbit_radius_m == ORBIT_RADIUS_M for b in m.buoys)
    r = m.resolve(boat_xy=(0.0, 0.0))
    np.testing.assert_allclose(r.centres_xy, [[0.0, 60.0], [50.0, 90.0]])
    assert r.home_xy == (0.0, 0.0) and not r.home_from_boat


def test_geodetic_example_matches_the_local_one():
    local = load_mission(EXAMPLES / "buoys.yaml").resolve()
    geo = load_mission(EXAMPLES / "buoys_geodetic.yaml")
    assert geo.origin == (22.25, 113.53) and not geo.needs_origin
    r = geo.resolve(origin_lat=0.0, origin_lon=0.0)  # the file's origin wins over the vehicle home
    assert r.origin == (22.25, 113.53) and r.origin_from_file
    np.testing.assert_allclose(r.centres_xy, local.centres_xy, atol=0.02)
    np.testing.assert_allclose(r.home_xy, (0.0, 0.0), atol=1e-6)
    assert r.ids == local.ids and r.directions == local.directions and r.laps == local.laps


def test_design_example_parses():
    m = parse_mission({
        "buoys": [{"id": "B1", "position": {"lat": 22.25040, "lon": 113.53030}, "orbit_radius": 5.0,
                   "direction": "either"},
                  {"id": "B2", "position": {"x": 60.0, "y": -10.0}}],
        "home": {"x": 0.0, "y": 0.0}, "origin": {"lat": 22.25, "lon": 113.53}}, SRC)
    assert m.buoys[1].position == ms.Position.local(60.0, -10.0)


# ------------------------------------------------------------------ defaults and model
def test_defaults():
    m = parse_mission(mission(buoy()), SRC)
    (b,) = m.buoys
    assert (b.orbit_radius_m, b.direction, b.laps) == (ORBIT_RADIUS_M, "either", 1)
    assert m.home is None and m.origin is None and m.source == SRC and not m.needs_origin


def test_everything_given():
    m = parse_mission(mission(buoy("A", orbit_radius=7.5, direction="cw", laps=3),
                              buoy("B", x=40.0, direction="ccw"), home={"x": -5, "y": -5},
                              origin={"lat": 10, "lon": 20}), SRC)
    assert m.buoys[0] == ms.Buoy("A", ms.Position.local(0, 60), 7.5, "cw", 3)
    assert m.buoys[1].direction == "ccw"
    assert m.home == ms.Position.local(-5, -5) and m.origin == (10.0, 20.0)


def test_dataclasses_are_frozen():
    m = parse_mission(mission(), SRC)
    with pytest.raises(AttributeError):
        m.buoys[0].orbit_radius_m = 1.0
    with pytest.raises(ValueError):
        ms.Position(x_m=1.0, lat_deg=2.0)
    r = m.resolve(boat_xy=(0, 0))
    with pytest.raises(ValueError):
        r.centres_xy[0, 0] = 1.0


def test_limits_come_from_the_constants():
    assert ms.ORBIT_MARGIN_M == pytest.approx(BUOY_RADIUS_M + ORBIT_TOLERANCE_M)
    assert ms.MIN_ORBIT_RADIUS_M == pytest.approx(2.0)
    assert ms.MIN_ORBIT_RADIUS_M - ORBIT_TOLERANCE_M > BUOY_RADIUS_M


# ------------------------------------------------------------------ top level
@pytest.mark.parametrize("data, found", [([1, 2], "a list of 2 items"), ("buoys", "'buoys' (a string)"),
                                          (None, "null"), (3, "3")])
def test_top_level_must_be_a_mapping(data, found):
    (line,) = errors_of(data)
    assert line.startswith(f"{SRC}: expected a mapping with keys buoys, home, origin") and found in line


def test_unknown_top_level_key_suggests_the_closest():
    line = one_error(mission(buoy(), hom={"x": 0, "y": 0}), "hom")
    assert "unknown key" in line and "did you mean 'home'?" in line


def test_unknown_key_without_a_close_match_lists_the_known_ones():
    line = one_error(mission(buoy(), speed=2.0), "speed")
    assert "expected one of buoys, home, origin" in line and "did you mean" not in line


def test_buoys_required():
    assert "required key missing" in one_error({"home": {"x": 0, "y": 0}}, "buoys")


@pytest.mark.parametrize("value, found", [([], "an empty list"), ({}, "an empty mapping"),
                                           ("B1", "'B1' (a string)"), (None, "null")])
def test_buoys_must_be_a_non_empty_list(value, found):
    line = one_error({"buoys": value}, "buoys")
    assert "expected a non-empty list of buoys" in line and found in line


# ------------------------------------------------------------------ buoys
def test_buoy_must_be_a_mapping():
    line = one_error(mission("B1"), "buoys[0]")
    assert "expected a mapping with id and position" in line


def test_unknown_buoy_key_suggests_the_closest():
    line = one_error(mission(buoy(orbit_radus=5.0)), "buoys[0].orbit_radus")
    assert "did you mean 'orbit_radius'?" in line


def test_unknown_key_aliases():
    assert "did you mean 'orbit_radius'?" in one_error(mission(buoy(radius=5.0)), "buoys[0].radius")
    data = mission({"id": "B1", "position": {"latitude": 22.25, "lon": 113.53}})
    assert any("did you mean 'lat'?" in line for line in errors_of(data))


def test_id_required():
    data = mission({"position": {"x": 0, "y": 60}})
    assert "required key missing" in one_error(data, "buoys[0].id")


@pytest.mark.parametrize("value", ["", "   "])
def test_id_not_empty(value):
    assert "expected a non-empty string" in one_error(mission(buoy(value)), "buoys[0].id")


@pytest.mark.parametrize("value", [True, 1.5, None, [1], {"a": 1}])
def test_id_string_or_whole_number(value):
    assert "expected a string (or a whole number)" in one_error(mission(buoy(value)), "buoys[0].id")


def test_id_whole_number_becomes_a_string():
    assert parse_mission(mission(buoy(7)), SRC).buoys[0].id == "7"


def test_id_too_long_or_unprintable():
    assert "printable" in one_error(mission(buoy("B" * 65)), "buoys[0].id")
    assert "printable" in one_error(mission(buoy("B\n1")), "buoys[0].id")


def test_duplicate_ids():
    line = one_error(mission(buoy("B1"), buoy("B1", x=50.0)), "buoys[1].id")
    assert "expected a unique id, got 'B1' again (first at buoys[0])" in line
    # an int id and its string form are the same id
    assert "unique id" in one_error(mission(buoy(1), buoy("1", x=50.0)), "buoys[1].id")


def test_position_required():
    assert "required key missing" in one_error(mission({"id": "B1"}), "buoys[0].position")


@pytest.mark.parametrize("position", [[0, 60], "0, 60", None, 5])
def test_position_must_be_a_mapping(position):
    line = one_error(mission({"id": "B1", "position": position}), "buoys[0].position")
    assert "{x, y}" in line and "{lat, lon}" in line


def test_position_mixing_local_and_geodetic():
    line = one_error(mission({"id": "B1", "position": {"x": 1, "lat": 22.2}}), "buoys[0].position")
    assert "not a mix" in line and "x, lat" in line


@pytest.mark.parametrize("position, missing", [({"x": 1}, "y"), ({"y": 1}, "x"), ({"lat": 1}, "lon"),
                                                ({"lon": 1}, "lat")])
def test_position_partial(position, missing):
    line = one_error(mission({"id": "B1", "position": position}), f"buoys[0].position.{missing}")
    assert "needs both" in line


def test_position_neither():
    line = one_error(mission({"id": "B1", "position": {}}), "buoys[0].position")
    assert "an empty mapping" in line


def test_position_unknown_key():
    lines = errors_of(mission({"id": "B1", "position": {"x": 1, "y": 2, "z": 3}}))
    assert lines == [f"{SRC}: buoys[0].position.z: unknown key, expected one of x, y, lat, lon"]


@pytest.mark.parametrize("value, found", [
    ("5", "'5' (a string; write it without quotes)"), (True, "true (a boolean)"), (None, "null"),
    (float("nan"), "nan"), (float("inf"), "inf"), (-float("inf"), "-inf"), ([1], "a list"),
    (10 ** 400, "1000"),
])
def test_numbers_must_be_finite_reals(value, found):
    line = one_error(mission(buoy(x=value)), "buoys[0].position.x")
    assert "expected a finite number of metres" in line and found in line


@pytest.mark.parametrize("field, value", [("lat", 90.01), ("lat", -91), ("lon", 180.5), ("lon", -181)])
def test_latitude_longitude_ranges(field, value):
    pos = {"lat": 22.25, "lon": 113.53, field: value}
    line = one_error(mission({"id": "B1", "position": pos}, origin={"lat": 22.25, "lon": 113.53}),
                     f"buoys[0].position.{field}")
    assert "between" in line and str(value) in line


def test_latitude_longitude_bounds_inclusive():
    data = mission({"id": "B1", "position": {"lat": 90.0, "lon": -180.0}})
    assert parse_mission(data, SRC).buoys[0].position.lat_deg == 90.0


@pytest.mark.parametrize("value, expected", [
    (-3, "expected a positive number of metres, got -3"), (0, "expected a positive number of metres, got 0"),
    (1.0, "expected at least 2 m"), (100.5, "expected at most 100 m"),
    ("5", "'5' (a string; write it without quotes)"), (float("nan"), "got nan"),
])
def test_orbit_radius_limits(value, expected):
    assert expected in one_error(mission(buoy(orbit_radius=value)), "buoys[0].orbit_radius")


@pytest.mark.parametrize("value", [ms.MIN_ORBIT_RADIUS_M, 5, ms.MAX_ORBIT_RADIUS_M])
def test_orbit_radius_accepted(value):
    assert parse_mission(mission(buoy(y=300.0, orbit_radius=value)), SRC).buoys[0].orbit_radius_m == value


@pytest.mark.parametrize("value, expected", [("CW", "cw"), ("Ccw", "ccw"), (" either ", "either")])
def test_direction_case_insensitive(value, expected):
    assert parse_mission(mission(buoy(direction=value)), SRC).buoys[0].direction == expected


@pytest.mark.parametrize("value, hint", [("clockwise", "'cw'"), ("anti-clockwise", "'ccw'"),
                                          ("eihter", "'either'"), (1, None), (None, None)])
def test_direction_one_of_three(value, hint):
    line = one_error(mission(buoy(direction=value)), "buoys[0].direction")
    assert "expected one of cw, ccw, either" in line
    assert (f"did you mean {hint}?" in line) if hint else ("did you mean" not in line)


@pytest.mark.parametrize("value", [0, -1, 101, 1.5, 2.0, "2", True, None])
def test_laps_positive_whole_number(value):
    assert "expected a whole number of laps from 1 to 100" in one_error(mission(buoy(laps=value)),
                                                                         "buoys[0].laps")


@pytest.mark.parametrize("value", [1, 100])
def test_laps_accepted(value):
    assert parse_mission(mission(buoy(laps=value)), SRC).buoys[0].laps == value


# ------------------------------------------------------------------ home and origin
def test_home_local_or_geodetic():
    assert parse_mission(mission(home={"x": 1, "y": 2}), SRC).home == ms.Position.local(1, 2)
    m = parse_mission(mission(home={"lat": 22.25, "lon": 113.53}), SRC)
    assert m.home.is_geodetic and m.needs_origin


@pytest.mark.parametrize("home", [None, {"x": 1}, {"x": 1, "lon": 2}, [0, 0]])
def test_home_invalid(home):
    assert errors_of(mission(home=home))[0].startswith(f"{SRC}: home")


def test_origin_is_geodetic_only():
    line = one_error(mission(origin={"x": 0, "y": 0}), "origin")
    assert "expected {lat, lon}" in line
    assert "required key missing" in one_error(mission(origin={"lat": 22.25}), "origin.lon")
    assert "between -90 and 90" in one_error(mission(origin={"lat": 99, "lon": 0}), "origin.lat")


# ------------------------------------------------------------------ geometry
def test_overlapping_local_orbits_name_both_ids_and_the_distance():
    need = 2 * (ORBIT_RADIUS_M + ms.ORBIT_MARGIN_M)
    line = one_error(mission(buoy("B1"), buoy("B2", x=10.0)), "buoys[1].position")
    assert "'B2' overlaps the orbit of 'B1' (buoys[0])" in line
    assert "10.00 m apart" in line and f"{need:.2f} m" in line


def test_orbits_just_clear_are_fine():
    need = 2 * (ORBIT_RADIUS_M + ms.ORBIT_MARGIN_M)
    parse_mission(mission(buoy("B1"), buoy("B2", x=need + 1e-6)), SRC)
    with pytest.raises(MissionError):
        parse_mission(mission(buoy("B1"), buoy("B2", x=need - 1e-6)), SRC)


def test_overlap_uses_each_radius():
    # 3 m + 8 m radii need 11 m + 2.6 m
    with pytest.raises(MissionError, match=r"13\.60 m"):
        parse_mission(mission(buoy("A", orbit_radius=3), buoy("B", x=13.0, orbit_radius=8)), SRC)


def test_overlapping_geodetic_orbits_with_explicit_origin_caught_statically():
    lat, lon = enu_to_geodetic(8.0, 60.0, 22.25, 113.53)
    data = mission(buoy("B1"), {"id": "B2", "position": {"lat": float(lat), "lon": float(lon)}},
                   origin={"lat": 22.25, "lon": 113.53})
    assert "8.00 m apart" in one_error(data, "buoys[1].position")


def test_overlapping_geodetic_orbits_without_origin_caught_in_resolve():
    lat, lon = enu_to_geodetic(8.0, 60.0, 22.25, 113.53)
    m = parse_mission(mission(buoy("B1"), {"id": "B2", "position": {"lat": float(lat), "lon": float(lon)}}), SRC)
    assert m.needs_origin
    with pytest.raises(MissionError) as info:
        m.resolve(22.25, 113.53, boat_xy=(0, 0))
    assert str(info.value).startswith(f"{SRC}: buoys[1].position: orbit of 'B2' overlaps the orbit of 'B1'")


def test_home_inside_an_orbit_is_an_error():
    line = one_error(mission(buoy("B1"), home={"x": 0.0, "y": 55.0}), "home")
    assert "inside the orbit of 'B1' (buoys[0]): 5.00 m from its centre" in line


def test_boat_start_inside_an_orbit_is_an_error():
    m = parse_mission(mission(buoy("B1")), SRC)
    with pytest.raises(MissionError, match=r"home \(boat_xy, the boat at the start\): inside the orbit of 'B1'"):
        m.resolve(boat_xy=(1.0, 58.0))
    m2 = parse_mission(mission(buoy("B1"), home={"x": 0, "y": 0}), SRC)
    with pytest.raises(MissionError, match=r"boat_xy \(the boat at the start\): inside the orbit"):
        m2.resolve(boat_xy=(1.0, 58.0))


def test_positions_far_from_the_origin():
    assert "expected within 10000 m of the origin" in one_error(mission(buoy(x=20_000.0)), "buoys[0].position")
    # a slipped digit in a latitude: 28 km away
    data = mission({"id": "B1", "position": {"lat": 22.5, "lon": 113.53}}, origin={"lat": 22.25, "lon": 113.53})
    assert "m away" in one_error(data, "buoys[0].position")


# ------------------------------------------------------------------ resolve
def test_resolve_uses_the_project_conversion_and_fills_home_from_the_boat():
    m = parse_mission(mission({"id": "G", "position": {"lat": 22.2505, "lon": 113.5302}}, buoy("L", x=-40.0)), SRC)
    r = m.resolve(22.25, 113.53, boat_xy=(1.5, -2.0))
    x, y = geodetic_to_enu(22.2505, 113.5302, 22.25, 113.53)
    np.testing.assert_allclose(r.centres_xy, [[x, y], [-40.0, 60.0]])
    assert r.home_xy == (1.5, -2.0) and r.home_from_boat and not r.origin_from_file
    assert r.origin == (22.25, 113.53) and len(r) == 2
    assert r.centres_xy.shape == (2, 2) and r.orbit_radii_m.tolist() == [5.0, 5.0]


def test_resolve_geodetic_home():
    m = parse_mission(mission(home={"lat": 22.25, "lon": 113.5301}), SRC)
    r = m.resolve(22.25, 113.53)
    assert r.home_xy[0] == pytest.approx(geodetic_to_enu(22.25, 113.5301, 22.25, 113.53)[0])


def test_resolve_needs_an_origin_for_geodetic_positions():
    m = parse_mission(mission({"id": "G", "position": {"lat": 22.2505, "lon": 113.53}}), SRC)
    with pytest.raises(MissionError, match=r"buoys\.yaml: origin: geodetic positions need an origin"):
        m.resolve(boat_xy=(0, 0))


def test_resolve_needs_a_home_or_the_boat():
    with pytest.raises(MissionError, match=r"home: expected a 'home' in the file or boat_xy"):
        parse_mission(mission(), SRC).resolve()


def test_resolve_all_local_without_origin():
    r = parse_mission(mission(home={"x": 0, "y": 0}), SRC).resolve()
    assert r.origin is None and r.home_xy == (0.0, 0.0)


@pytest.mark.parametrize("kwargs, field", [
    ({"origin_lat": 95.0, "origin_lon": 0.0}, "origin_lat"), ({"origin_lat": 1.0}, "origin_lon"),
    ({"origin_lat": float("nan"), "origin_lon": 1.0}, "origin_lat"), ({"boat_xy": (1.0,)}, "boat_xy"),
    ({"boat_xy": (1.0, "a")}, "boat_xy[1]"),
])
def test_resolve_rejects_bad_arguments(kwargs, field):
    m = parse_mission(mission(home={"x": 0, "y": 0}), SRC)
    with pytest.raises(MissionError, match=re.escape(f"{SRC}: {field}: expected")):
        m.resolve(**kwargs)


# ------------------------------------------------------------------ all errors together
BAD = """\
buoys:
  - id: B1
    position: {x: 0.0, y: 60.0}
    orbit_radus: 5.0
  - id: B2
    position: {x: 3.0}
    orbit_radius: -3
    direction: clockwise
  - id: B1
    position: {x: 1, lat: 22.2}
    laps: 0
home: {x: 0.0, y: 58.0}
speed: 2
"""


def test_all_errors_reported_together_with_file_line_field_expected_found(tmp_path):
    with pytest.raises(MissionError) as info:
        load_mission(write(tmp_path, BAD))
    src = str(tmp_path / SRC)
    got = [line.replace(src, SRC) for line in str(info.value).splitlines()]
    assert got == [
        "buoys.yaml:4: buoys[0].orbit_radus: unknown key, expected one of id, position, orbit_radius, direction, "
        "laps; did you mean 'orbit_radius'?",
        "buoys.yaml:6: buoys[1].position.y: required key missing: {x, y} needs both, got only x",
        "buoys.yaml:7: buoys[1].orbit_radius: expected a positive number of metres, got -3",
        "buoys.yaml:8: buoys[1].direction: expected one of cw, ccw, either, got 'clockwise' (a string); "
        "did you mean 'cw'?",
        "buoys.yaml:9: buoys[2].id: expected a unique id, got 'B1' again (first at buoys[0])",
        "buoys.yaml:10: buoys[2].position: expected either {x, y} (metres) or {lat, lon} (degrees), not a mix, "
        "got keys x, lat",
        "buoys.yaml:11: buoys[2].laps: expected a whole number of laps from 1 to 100, got 0",
        "buoys.yaml:12: home: inside the orbit of 'B1' (buoys[0]): 2.00 m from its centre, expected at least "
        "6.30 m (orbit radius 5 m + 1.3 m margin)",
        "buoys.yaml:13: speed: unknown key, expected one of buoys, home, origin",
    ]
    assert len(info.value.issues) == 9 and info.value.source == src
    assert isinstance(info.value, ValueError)


def test_resolve_time_errors_carry_the_file_line(tmp_path):
    lat, lon = enu_to_geodetic(8.0, 60.0, 22.25, 113.53)
    text = f"buoys:\n  - id: B1\n    position: {{x: 0, y: 60}}\n  - id: B2\n    position: {{lat: {lat}, lon: {lon}}}\n"
    m = load_mission(write(tmp_path, text))
    with pytest.raises(MissionError, match=r"buoys\.yaml:5: buoys\[1\]\.position: orbit of 'B2'"):
        m.resolve(22.25, 113.53, boat_xy=(0, 0))


# ------------------------------------------------------------------ reading the file
def test_missing_file(tmp_path):
    with pytest.raises(MissionError, match=r"nope\.yaml: cannot read the mission file: no such file"):
        load_mission(tmp_path / "nope.yaml")


def test_directory(tmp_path):
    with pytest.raises(MissionError, match="directory"):
        load_mission(tmp_path)


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n"])
def test_empty_file(tmp_path, text):
    with pytest.raises(MissionError, match=r"buoys\.yaml: the file is empty"):
        load_mission(write(tmp_path, text))


def test_not_utf8(tmp_path):
    path = write(tmp_path, "buoys:\n  - id: Bü\n".encode("latin-1"))
    with pytest.raises(MissionError, match=r"buoys\.yaml:2: expected UTF-8 text, got byte 0xfc"):
        load_mission(path)


def test_utf8_bom_and_unicode_ids(tmp_path):
    m = load_mission(write(tmp_path, "\ufeffbuoys:\n  - id: Bouée-1\n    position: {x: 0, y: 60}\n"))
    assert m.buoys[0].id == "Bouée-1"


def test_yaml_syntax_error_gives_line_and_column(tmp_path):
    path = write(tmp_path, "buoys:\n  - id: B1\n    position: {x: 0, y: 60\n")
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert re.match(rf"{re.escape(str(path))}:\d+:\d+: invalid YAML: ", str(info.value))
    path = write(tmp_path, "buoys:\n  - id: B1\n   position: {x: 0, y: 60}\n")
    with pytest.raises(MissionError, match=r"buoys\.yaml:3:\d+: invalid YAML"):
        load_mission(path)


def test_yaml_duplicate_keys_rejected(tmp_path):
    path = write(tmp_path, "buoys:\n  - id: B1\n    position: {x: 0, y: 60}\n    id: B2\n")
    with pytest.raises(MissionError, match=r"buoys\.yaml:4:5: invalid YAML: found duplicate key 'id' "
                                           r"\(first at line 2\)"):
        load_mission(path)
    path = write(tmp_path, "buoys: []\nbuoys:\n  - id: B1\n    position: {x: 0, y: 60}\n")
    with pytest.raises(MissionError, match="duplicate key 'buoys'"):
        load_mission(path)


def test_yaml_merge_keys_still_work(tmp_path):
    text = ("defaults: &d {orbit_radius: 7.0, direction: cw}\n")  # unknown top-level key: an error
    with pytest.raises(MissionError, match="defaults: unknown key"):
        load_mission(write(tmp_path, text + "buoys:\n  - {<<: *d, id: B1, position: {x: 0, y: 60}}\n"))
    text = "buoys:\n  - &b {id: B1, position: {x: 0, y: 60}, orbit_radius: 7.0}\n  - {<<: *b, id: B2, position: {x: 50, y: 90}}\n"
    m = load_mission(write(tmp_path, text))
    assert m.buoys[1].orbit_radius_m == 7.0 and m.buoys[1].id == "B2"


def test_yaml_multiple_documents(tmp_path):
    with pytest.raises(MissionError, match="invalid YAML"):
        load_mission(write(tmp_path, "buoys: []\n---\nbuoys: []\n"))


def test_yaml_recursive_alias_is_a_mission_error(tmp_path):
    with pytest.raises(MissionError):
        load_mission(write(tmp_path, "buoys: &a [*a]\n"))


def test_yaml_unquoted_specials(tmp_path):
    # YAML 1.1: `yes` is a boolean, `.inf` a float, `~` null: each reported, not crashed on
    text = "buoys:\n  - id: yes\n    position: {x: .inf, y: ~}\n"
    with pytest.raises(MissionError) as info:
        load_mission(write(tmp_path, text))
    msg = str(info.value)
    assert "buoys[0].id: expected a string (or a whole number), got true (a boolean)" in msg
    assert "buoys[0].position.x: expected a finite number of metres, got inf" in msg
    assert "buoys[0].position.y: expected a finite number of metres, got null" in msg


# ------------------------------------------------------------------ property: never another exception
_scalar = st.one_of(st.none(), st.booleans(), st.integers(), st.integers(min_value=-10 ** 500, max_value=10 ** 500),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                    st.sampled_from(["x", "y", "lat", "lon", "cw", "CCW", "either", "B1", "5", "", " "]))
_key = st.one_of(st.sampled_from(ms.TOP_KEYS + ms.BUOY_KEYS + ms.LOCAL_KEYS + ms.GEODETIC_KEYS),
                 st.text(max_size=8), st.integers(), st.none(), st.booleans(), st.floats(allow_nan=False))
_junk = st.recursive(_scalar, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(_key, inner, max_size=4)), max_leaves=12)


def _maybe(strategy):
    """Mostly well-formed, sometimes junk: reaches the deep checks as well as the shallow ones."""
    return st.integers(0, 7).flatmap(lambda k: _junk if k == 0 else strategy)


_number = st.one_of(st.floats(-300, 300), st.integers(-300, 300))
_position = _maybe(st.one_of(
    st.fixed_dictionaries({"x": _maybe(_number), "y": _maybe(_number)}),
    st.fixed_dictionaries({"lat": _maybe(st.floats(22.249, 22.251)), "lon": _maybe(st.floats(113.529, 113.531))}),
    st.fixed_dictionaries({"lat": _maybe(st.floats(-95, 95)), "lon": _maybe(st.floats(-185, 185))}),
    st.dictionaries(st.sampled_from(["x", "y", "lat", "lon", "z"]), _maybe(_number), max_size=4)))
_buoy = _maybe(st.fixed_dictionaries(
    {"id": _maybe(st.sampled_from(["B1", "B2", "B3", 4, ""])), "position": _position},
    optional={"orbit_radius": _maybe(st.floats(-5, 120)),
              "direction": _maybe(st.sampled_from(["cw", "ccw", "either", "CW", "left"])),
              "laps": _maybe(st.integers(-2, 120))}))
_mission_like = st.fixed_dictionaries(
    {"buoys": _maybe(st.lists(_buoy, max_size=4))}, optional={"home": _position,
                  "origin": _maybe(st.fixed_dictionaries({"lat": _maybe(st.floats(-95, 95)),
                                                          "lon": _maybe(st.floats(-185, 185))}))})


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(_junk, _mission_like))
def test_junk_gives_a_mission_or_a_mission_error(data):
    try:
        m = parse_mission(data, SRC)
    except MissionError as exc:
        assert exc.issues and all(line.startswith(SRC) for line in str(exc).splitlines())
        return
    assert isinstance(m, ms.Mission) and m.buoys
    try:
        r = m.resolve(22.25, 113.53, boat_xy=(0.0, -500.0))
    except MissionError:
        return
    assert np.all(np.isfinite(r.centres_xy)) and len(r) == len(m.buoys)
    assert all(ms.MIN_ORBIT_RADIUS_M <= x <= ms.MAX_ORBIT_RADIUS_M for x in r.orbit_radii_m)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=200))
def test_any_text_file_gives_a_mission_or_a_mission_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("m") / SRC
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_mission(path)
    except MissionError:
        pass


# ------------------------------------------------------------------ the schema behind the checks
DOCS_EXAMPLE = """\
buoys:
  - id: B1
    position: {x: 0.0, y: 60.0}
    orbit_radus: 5.0
  - id: B2
    position: {x: 3.0}
    orbit_radius: -3
    direction: clockwise
  - id: B1
    position: {x: 1, lat: 22.2}
    laps: 0
  - id: ""
    position: {lat: 95, lon: "113.5"}
home: {x: 0.0, y: 58.0}
origin: {x: 0, y: 0}
speed: 2
"""


def test_the_documented_example_gives_the_documented_messages(tmp_path):
    # docs/mission-file.md, "Errors": the same file and, line for line, the same messages
    with pytest.raises(MissionError) as info:
        load_mission(write(tmp_path, DOCS_EXAMPLE))
    got = [line.replace(str(tmp_path / SRC), SRC) for line in str(info.value).splitlines()]
    assert got[7:] == [
        "buoys.yaml:12: buoys[3].id: expected a non-empty string, got '' (an empty string)",
        "buoys.yaml:13: buoys[3].position.lat: expected a latitude between -90 and 90 degrees, got 95",
        "buoys.yaml:13: buoys[3].position.lon: expected a finite longitude in degrees, got '113.5' (a string; "
        "write it without quotes)",
        "buoys.yaml:14: home: inside the orbit of 'B1' (buoys[0]): 2.00 m from its centre, expected at least "
        "6.30 m (orbit radius 5 m + 1.3 m margin)",
        "buoys.yaml:15: origin: expected {lat, lon} in degrees (the origin anchors the local frame, so it cannot "
        "be given in local x/y), got keys x, y",
        "buoys.yaml:16: speed: unknown key, expected one of buoys, home, origin",
    ]
    assert len(got) == 13


def test_the_schema_is_a_valid_json_schema():
    from jsonschema import Draft202012Validator

    from runtime.mission_schema import MISSION_SCHEMA
    Draft202012Validator.check_schema(MISSION_SCHEMA)
    assert ms.TOP_KEYS == ("buoys", "home", "origin")
    assert ms.BUOY_KEYS == ("id", "position", "orbit_radius", "direction", "laps")


def test_importing_the_mission_module_does_not_import_the_schema_library():
    import subprocess
    import sys
    code = "import sys, runtime.mission; assert 'jsonschema' not in sys.modules, 'imported eagerly'"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


def test_errors_in_data_order_without_lines():
    # a duplicate id is reported with its buoy, not after every other problem
    lines = errors_of(mission(buoy("B1"), buoy("B1", x=50.0, laps=0), buoy("B3", x=100.0, orbit_radius=1)))
    assert [line.split(": ")[1] for line in lines] == ["buoys[1].id", "buoys[1].laps", "buoys[2].orbit_radius"]


def test_one_message_per_value():
    # -3 breaks both "positive" and "at least 2 m": only the first is said
    assert one_error(mission(buoy(orbit_radius=-3)), "buoys[0].orbit_radius").endswith("got -3")
    # a position of the wrong form: its values are not checked as well
    assert "not a mix" in one_error(mission({"id": "B1", "position": {"x": "a", "lat": None}}), "buoys[0].position")
    assert "needs both" in one_error(mission({"id": "B1", "position": {"x": "a"}}), "buoys[0].position.y")


def test_unknown_keys_do_not_hide_the_other_checks():
    data = mission(buoy("B1"), home={"x": 0.0, "y": 58.0, "z": 1})
    assert [line.split(": ")[1] for line in errors_of(data)] == ["home.z", "home"]
    lines = errors_of(mission(origin={"x": 0, "y": 0, "z": 1}))
    assert lines[0] == f"{SRC}: origin.z: unknown key, expected one of lat, lon"
    assert lines[1].startswith(f"{SRC}: origin: expected {{lat, lon}} in degrees") and len(lines) == 2


@pytest.mark.parametrize("value", ["EİTHER", "ＣＷ", "c w", "cw!"])
def test_direction_only_ascii_case_and_spaces_are_forgiven(value):
    assert "expected one of cw, ccw, either" in one_error(mission(buoy(direction=value)), "buoys[0].direction")


@pytest.mark.parametrize("value, expected", [
    (10 ** 64 - 1, None), (10 ** 64, "at most 64 characters"), (-(10 ** 63 - 1), None),
    (-(10 ** 63), "at most 64 characters"), ("B" * 64, None),
])
def test_id_length_limit_for_strings_and_whole_numbers(value, expected):
    data = mission(buoy(value))
    if expected is None:
        assert len(parse_mission(data, SRC).buoys[0].id) <= ms.MAX_ID_LENGTH
    else:
        assert expected in one_error(data, "buoys[0].id")


@pytest.mark.parametrize("field", ["x", "lat", "orbit_radius", "laps", "id"])
def test_ints_too_long_to_print_are_reported_not_raised(field):
    huge = 16 ** 5000  # str() refuses it (more than 4300 digits); YAML reads 0x... literals this big
    b = buoy(**({field: huge} if field in ("orbit_radius", "laps") else {}))
    if field == "id":
        b["id"] = huge
    elif field in ("x", "lat"):
        b["position"] = {"x": huge, "y": 0} if field == "x" else {"lat": huge, "lon": 0}
    lines = errors_of(mission(b))
    assert len(lines) == 1 and "got 0x1000" in lines[0], lines


def test_hex_literal_too_long_to_print_in_a_file(tmp_path):
    with pytest.raises(MissionError, match=r"buoys\.yaml:1: origin: expected a mapping \{lat, lon\} in degrees, got 0x"):
        load_mission(write(tmp_path, "origin: 0x" + "f" * 5000 + "\nbuoys:\n  - {id: B1, position: {x: 0, y: 60}}\n"))


def test_scenario_helpers_follow_the_schema():
    chk = ms._Checker(None)
    assert ms._check_position(chk, {"lat": 1, "lon": 2}, "start") == ms.Position.geodetic(1, 2)
    assert ms._check_position(chk, {"x": 1, "y": 2}, "origin", geodetic_only=True) is None
    assert ms._check_id(chk, 7, "obstacles[0].id") == "7" and ms._check_id(chk, " ", "obstacles[1].id") is None
    assert [(i.path, i.message.split(" (")[0]) for i in chk.issues] == [
        ("origin", "expected {lat, lon} in degrees"),
        ("obstacles[1].id", "expected a non-empty string, got ' '")]
