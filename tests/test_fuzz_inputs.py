"""Bad input, fuzzed (issue 7, part 3): the runtime never crashes with a traceback on bad input.

Every input the runtime reads from outside is fuzzed with hypothesis. The property is the
same for each: the input is accepted (and then it is valid), or refused with the module's
documented error and a message naming the file, or dropped and counted. Never another
exception.

================  =========================  =============================================  ==============
input kind        handled in                 cases tried                                    max_examples
================  =========================  =============================================  ==============
mission YAML      runtime/mission.py         schema-shaped documents with any field          300
                  ``load_mission`` (and      replaced by junk (wrong types, huge/negative/
                  ``Mission.resolve`` of     NaN/inf numbers, ints up to 10^400, dates,
                  what it accepts)           bytes), missing and extra keys, duplicate and
                                             unicode ids and keys, deeply nested junk,
                                             non-mapping top levels; missions at the limits
                                             (radius 2/100 m, laps 1/100, ±90°/±180°, 10 km,
                                             orbits nearly touching); then as text: a value
                                             rewritten as a scalar PyYAML trips on (5000-
                                             digit int, month 13, !!int 09, !!bool maybe,
                                             !!timestamp yesterday, ...), truncated, bytes
                                             flipped, invalid UTF-8, BOM, a key repeated,
                                             random bytes, and raw templates
mission, raw      runtime/mission.py         every raw template once: empty/blank/comment,   44 (fixed)
templates                                    multi-document, nesting 3000 deep, recursive /
                                             undefined aliases, a small billion-laughs,
                                             unsafe and unknown tags, merge keys, complex
                                             keys, directives, tabs, invalid UTF-8
mission, CLI      ``python -m runtime.app``  invalid UTF-8, a 5000-digit int, a schema       3 (fixed)
                                             error: exit code 2, no 'Traceback'
LaserScan CDR     runtime/laserscan.py       messages with arbitrary float32 fields (NaN,    500
                  ``decode_laserscan``       ±inf, negative, 0, huge angle_min/increment/
                                             range_min/range_max and ranges), negative and
                                             overflowing stamps, intensities of the wrong
                                             length, beam counts claimed in the length
                                             prefixes (0 … 2^32−1), truncation, byte flips,
                                             appended bytes, other encapsulations, random
                                             bytes; intact messages checked against the
                                             module's documented rules 4–12
LaserScan,        runtime/radar_input.py     sequences of 1–6 of the payloads above, good    200
subscriber        ``RadarSubscriber``        scans with repeated stamps, DELETE samples, a
callback                                     payload whose ``to_bytes()`` raises
MAVLink, junk     runtime/link.py            1–3 datagrams: random bytes, v1/v2 start bytes  200
                  ``VehicleLink.poll``       and noise, foreign frames truncated or with a
                                             byte changed, over real UDP; then the
                                             vehicle's own frames must get through again
MAVLink, foreign  runtime/link.py            1–12 valid HEARTBEAT, GLOBAL_POSITION_INT,      200
system                                       ATTITUDE, HOME_POSITION, STATUSTEXT,
                                             PARAM_VALUE from another system id, any field
                                             values, one or many frames per datagram,
                                             target pinned or adopted from the heartbeat
ONNX file         runtime/policy.py          truncation at any offset (manifest stale,        60
                  ``load_policy``            consistent or not checked)
                                             1–8 byte changes at distinct offsets (graph     60
                                             head, metadata strings, anywhere; manifest
                                             stale or consistent)
                                             files swapped between modules with a            6 + 2 (fixed)
                                             consistent manifest; empty file; a metadata
                                             key that is not UTF-8
ONNX manifest     runtime/policy.py          random bytes, truncated or byte-changed JSON,   60
                                             nesting 50/5000/100000 deep, fields of the
                                             real manifest replaced by junk JSON values
================  =========================  =============================================  ==============

The ONNX cases use copies of the shipped ``models/`` (no torch needed). The radar callback
is driven directly with sample objects shaped like ``zenoh.Sample`` (kind, payload.to_bytes):
the real-Zenoh delivery path is covered by tests/test_radar_input.py.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as apm
from rosbags.typesys import Stores, get_typestore

from runtime.embedded import free_port as free_udp_port
from runtime import mission as ms
from runtime import policy as P
from runtime.laserscan import CDR_LE_HEADER, MalformedScan, Scan, decode_laserscan
from runtime.link import LinkConfig, VehicleLink
from runtime.radar_input import RadarSubscriber

pytestmark = pytest.mark.faults

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
FIXTURE_HC = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]


# ================================================================== 1. mission YAML
SCHEMA_KEYS = ms.TOP_KEYS + ms.BUOY_KEYS + ms.LOCAL_KEYS + ms.GEODETIC_KEYS
WEIRD_TEXT = ["", " ", "\t", "B1", "b1", "7", "ü", "буй-1", "浮标", "🛟", "a\nb", "\u202eevil", "\x00",
              "x" * 65, "cw", "CW", " clockwise ", "anticlockwise", "1e5", "5.0", "nan", ".inf", "-3", "~",
              "null", "yes", "<<", "*a", "&a", "{", "- x"]

scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(), st.integers(min_value=-10**400, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324]),
    st.text(max_size=12), st.sampled_from(WEIRD_TEXT),
    st.binary(max_size=8), st.dates(), st.datetimes(),
)
keys = st.one_of(st.sampled_from(SCHEMA_KEYS + ("radius", "latitude", "lng", "Buoys", " id", "x ")),
                 st.text(max_size=10), st.sampled_from(WEIRD_TEXT),
                 st.integers(-3, 3), st.booleans(), st.none(), st.floats(allow_nan=False))
junk = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(keys, inner, max_size=4),
                    max_leaves=10)
deep_junk = st.integers(20, 60).flatmap(
    lambda depth: st.sampled_from(["list", "map"]).map(
        lambda kind: _nest(depth, kind)))


def _nest(depth: int, kind: str):
    value: object = "bottom"
    for i in range(depth):
        value = [value] if kind == "list" else {f"k{i}": value}
    return value


numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(),
                    st.integers(min_value=-10**400, max_value=10**400),
                    st.sampled_from([0, -1, 1, 2, 5, 5.0, 60, -60, 100, 101, 200, 1e4, 1e5, 90, 180, 181]))


def maybe_junk(strategy, junk_weight: int = 1):
    return st.one_of(*([strategy] * 4), *([junk] * junk_weight))


local_positions = st.fixed_dictionaries({"x": maybe_junk(numbers), "y": maybe_junk(numbers)})
geo_positions = st.fixed_dictionaries({"lat": maybe_junk(numbers), "lon": maybe_junk(numbers)})


@st.composite
def positions(draw):
    pos = draw(st.one_of(local_positions, geo_positions, junk))
    if isinstance(pos, dict) and pos and draw(st.booleans()):
        pos = dict(pos)
        mode = draw(st.sampled_from(["drop", "extra", "mix"]))
        if mode == "drop":
            del pos[draw(st.sampled_from(sorted(pos, key=repr)))]
        elif mode == "extra":
            pos[draw(keys)] = draw(junk)
        else:
            pos[draw(st.sampled_from(["x", "y", "lat", "lon"]))] = draw(numbers)
    return pos


ids = st.one_of(st.sampled_from(["B1", "B2", "B3", "ü", "🛟", "буй"]), st.sampled_from(WEIRD_TEXT),
                st.integers(-10**70, 10**70), st.text(max_size=70), junk)


@st.composite
def buoys(draw):
    b = {"id": draw(ids), "position": draw(positions())}
    for key, strategy in (("orbit_radius", numbers), ("direction", st.sampled_from(WEIRD_TEXT + ["ccw", "either"])),
                          ("laps", numbers)):
        if draw(st.booleans()):
            b[key] = draw(maybe_junk(strategy))
    for key in draw(st.lists(st.sampled_from(ms.BUOY_KEYS), max_size=2)):
        b.pop(key, None)  # missing keys
    for _ in range(draw(st.integers(0, 2))):
        b[draw(keys)] = draw(junk)  # extra keys, unicode keys, non-string keys
    return b


@st.composite
def near_valid_missions(draw):
    """Valid-looking missions at the limits (radius 2 / 100 m, laps 1 / 100, ±90°/±180°, 10 km,
    orbits that nearly touch), often with one field then replaced by junk."""
    geo = draw(st.booleans())
    spacing = draw(st.sampled_from([40.0, 14.6, 200.0, 5000.0]))
    out = []
    for i in range(draw(st.integers(1, 4))):
        if geo:
            pos = {"lat": draw(st.sampled_from([22.25, 90.0, -90.0, 90.0001, 0.0])) + i * spacing * 9e-6,
                   "lon": draw(st.sampled_from([113.53, 180.0, -180.0, -180.0001]))}
        else:
            pos = {"x": i * spacing, "y": draw(st.sampled_from([60.0, -60.0, 9999.0, 10000.5, 0.0]))}
        b = {"id": draw(st.sampled_from([f"B{i}", f"B{i}", "B0", "🛟" * (i + 1)])), "position": pos}
        if draw(st.booleans()):
            b["orbit_radius"] = draw(st.sampled_from([2.0, 1.99, 5, 12.0, 100, 100.01]))
        if draw(st.booleans()):
            b["direction"] = draw(st.sampled_from(["cw", "ccw", "either", " CCW ", "clockwise"]))
        if draw(st.booleans()):
            b["laps"] = draw(st.sampled_from([1, 100, 101, 0, 2.0]))
        out.append(b)
    doc = {"buoys": out}
    if draw(st.booleans()):
        doc["home"] = {"lat": 22.25, "lon": 113.53} if geo and draw(st.booleans()) else {"x": 0.0, "y": 0.0}
    if draw(st.booleans()):
        doc["origin"] = {"lat": draw(st.sampled_from([22.25, 90.0, -91.0])), "lon": 113.53}
    if draw(st.booleans()):  # one field replaced by junk
        target = doc["buoys"][draw(st.integers(0, len(out) - 1))]
        key = draw(st.sampled_from(sorted(target)))
        inner = target[key] if key == "position" and draw(st.booleans()) else target
        inner[draw(st.sampled_from(sorted(inner)))] = draw(junk)
    return doc


@st.composite
def mission_documents(draw):
    kind = draw(st.sampled_from(["mission"] * 4 + ["near"] * 3 + ["junk", "deep"]))
    if kind == "near":
        return draw(near_valid_missions())
    if kind == "junk":
        return draw(junk)  # non-mapping top levels among them
    if kind == "deep":
        return {"buoys": [{"id": "B1", "position": draw(deep_junk)}], "home": draw(deep_junk)}
    doc = {}
    if draw(st.integers(0, 9)):
        doc["buoys"] = draw(st.one_of(st.lists(buoys(), min_size=1, max_size=5), junk)) \
            if draw(st.integers(0, 5)) else draw(junk)
    for key in ("home", "origin"):
        if draw(st.booleans()):
            doc[key] = draw(positions())
    for _ in range(draw(st.integers(0, 1))):
        doc[draw(keys)] = draw(junk)
    return doc


RAW_TEMPLATES = [
    b"", b"\n", b"   \n\t\n", b"# only a comment\n", b"---\n", b"--- \n...\n", b"~\n", b"null\n",
    b"---\nbuoys: []\n---\nbuoys: []\n",                       # two documents
    b"[" * 3000, b"{a: " * 2000, b"- " * 3000 + b"x\n",        # nested far too deep
    b"buoys: &a [*a]\n", b"buoys: *undefined\n",                # aliases: recursive, undefined
    b"a: &a [x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\nc: &c [*b, *b, *b, *b, *b, *b]\n"
    b"buoys: [*c, *c, *c, *c, *c, *c, *c, *c]\n",                # a small billion-laughs
    b"buoys: !!python/object/apply:os.system ['true']\n",       # unsafe tags
    b"buoys: !!binary '!!!'\n", b"buoys: !!set {a, b}\n", b"buoys: !!omap [a: 1, a: 2]\n",
    b"buoys: !!int 09\n", b"buoys: !!float abc\n", b"buoys: !!bool maybe\n", b"buoys: !!timestamp yesterday\n",
    b"buoys: !custom x\n",
    b"buoys: 1" + b"9" * 5000 + b"\n",                           # int() refuses > 4300 digits
    b"buoys:\n- id: B1\n  position: {x: 0, y: 2001-13-45}\n",   # month 13 matches the timestamp regexp
    b"home: 2001-02-30 10:00:00\n",
    b"buoys:\n- id: B1\n  id: B2\n  position: {x: 0, y: 60}\n",  # duplicate key
    b"buoys:\n- {id: B1, position: {x: 0, y: 60}}\nbuoys: []\n",
    b"d: &d {x: 0, y: 60}\nbuoys:\n- id: B1\n  position: {<<: *d}\n", b"buoys:\n- <<: 7\n",
    b"? [1]\n: 2\n", b"? {a: 1}\n: 2\n", b".nan: 1\n.nan: 2\n",
    b"%YAML 9.9\n---\nbuoys: []\n", b"%TAG ! tag:x,2000:\n---\n", b"\tbuoys: []\n", b"buoys:\n\t- x\n",
    b"\xef\xbb\xbfbuoys: []\n", b"\xff\xfe\x00b\x00u", b"buoys: \xc3\x28\n", b"\x00\x01\x02", b"buoys: '\x07'\n",
    b"buoys:\n- id: B1\n  position: {x: 0, y: 60}\n  orbit_radius: .nan\n  laps: .inf\n",
]


POISON_SCALARS = [
    b"1" + b"9" * 5000, b"-" + b"9" * 4400, b"0x" + b"f" * 5000, b"2001-13-45", b"2001-02-30 10:00:00",
    b"9999-99-99t99:99:99z", b"!!int 09", b"!!int x", b"!!float abc", b"!!bool maybe", b"!!binary '!!!'",
    b"!!timestamp yesterday", b"!!null x", b"*undefined", b"!!str", b"!!map x", b"1_0_0", b"0b2", b"0o9", b"190:20:30",
    b".NaN", b"-.inf", b"1e999", b"1.0e999", b"~", b"!!python/name:os.system",
]


@st.composite
def mission_files(draw) -> bytes:
    if draw(st.integers(0, 7)) == 0:
        return draw(st.sampled_from(RAW_TEMPLATES))
    if draw(st.integers(0, 15)) == 0:
        return draw(st.binary(max_size=300))
    doc = draw(mission_documents())
    text = yaml.safe_dump(doc, allow_unicode=draw(st.booleans()), default_flow_style=draw(st.booleans()),
                          sort_keys=False).encode("utf-8")
    mutation = draw(st.sampled_from(["none"] * 4 + ["truncate", "flip", "utf8", "bom", "dup", "template", "poison",
                                                    "poison"]))
    values = list(re.finditer(rb"(?<=: )[^\s,{}\[\]]+", text))
    if mutation == "poison" and values:  # one value rewritten as a plain scalar YAML itself trips on
        where = values[draw(st.integers(0, len(values) - 1))]
        text = text[:where.start()] + draw(st.sampled_from(POISON_SCALARS)) + text[where.end():]
    elif mutation == "truncate" and text:
        text = text[:draw(st.integers(0, len(text) - 1))]
    elif mutation == "flip" and text:
        buf = bytearray(text)
        for _ in range(draw(st.integers(1, 4))):
            buf[draw(st.integers(0, len(buf) - 1))] = draw(st.integers(0, 255))
        text = bytes(buf)
    elif mutation == "utf8":
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80"])) \
            + text[at:]
    elif mutation == "bom":
        text = b"\xef\xbb\xbf" + text
    elif mutation == "dup" and text.strip():
        first = text.splitlines(keepends=True)[0]
        text = text + (first if first.endswith(b"\n") else first + b"\n")  # a top-level key again
    elif mutation == "template":
        text = text + b"\n" + draw(st.sampled_from(RAW_TEMPLATES))
    return text


def check_mission_outcome(path: Path) -> str:
    """load_mission(path) returns a valid Mission or raises MissionError naming the file;
    returns which ("accepted" / "refused")."""
    try:
        m = ms.load_mission(path)
    except ms.MissionError as e:
        text = str(e)
        assert text.strip(), "empty MissionError message"
        assert e.source == str(path)
        for line in text.splitlines():
            assert line.startswith(str(path)), f"a message line does not name the file: {line!r}"
        return "refused"
    # accepted: then it really is a valid mission
    assert isinstance(m, ms.Mission) and m.buoys
    bids = [b.id for b in m.buoys]
    assert len(set(bids)) == len(bids)
    for b in m.buoys:
        assert isinstance(b.id, str) and 0 < len(b.id) <= ms.MAX_ID_LENGTH and b.id.isprintable()
        assert ms.MIN_ORBIT_RADIUS_M <= b.orbit_radius_m <= ms.MAX_ORBIT_RADIUS_M
        assert b.direction in ms.DIRECTIONS and 1 <= b.laps <= ms.MAX_LAPS
    for p in [b.position for b in m.buoys] + ([m.home] if m.home else []):
        coords = (p.lat_deg, p.lon_deg) if p.is_geodetic else (p.x_m, p.y_m)
        assert all(math.isfinite(c) for c in coords)
    # resolving it against a vehicle home and a boat position is input-driven too
    try:
        r = m.resolve(origin_lat=22.25, origin_lon=113.53, boat_xy=(0.0, 0.0))
    except ms.MissionError as e:
        assert str(e).strip() and all(line.startswith(str(path)) for line in str(e).splitlines())
        return "accepted, resolve refused"
    assert len(r) == len(m.buoys) and np.isfinite(r.centres_xy).all() and np.isfinite(r.home_xy).all()
    return "accepted"


@pytest.fixture(scope="module")
def mission_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("missions")


MISSION_NAMES = ["buoys.yaml", "mission ü 浮标.yaml", "m.yml", "no-extension"]


@settings(max_examples=300, deadline=None, suppress_health_check=FIXTURE_HC)
@given(content=mission_files(), name=st.sampled_from(MISSION_NAMES))
def test_mission_file_fuzz_is_refused_with_a_message_or_valid(mission_dir, content, name):
    path = mission_dir / name
    path.write_bytes(content)
    event(check_mission_outcome(path))


@pytest.mark.parametrize("content", RAW_TEMPLATES, ids=range(len(RAW_TEMPLATES)))
def test_mission_raw_templates(mission_dir, content):
    path = mission_dir / "template.yaml"
    path.write_bytes(content)
    check_mission_outcome(path)


def test_mission_values_pyyaml_cannot_convert_are_refused_with_the_line(mission_dir):
    """PyYAML's scalar constructors let ValueError, KeyError and AttributeError out for these
    values; each must be a MissionError naming the file and the line."""
    cases = {b"buoys: 1" + b"9" * 5000 + b"\n": 1, b"buoys:\n- id: B1\n  position: {x: 0, y: 2001-13-45}\n": 3,
             b"buoys: !!int 09\n": 1, b"home: 2001-02-30 10:00:00\n": 1, b"buoys: !!bool maybe\n": 1,
             b"buoys:\n- id: !!timestamp yesterday\n": 2}
    for content, line in cases.items():
        path = mission_dir / "values.yaml"
        path.write_bytes(content)
        with pytest.raises(ms.MissionError) as e:
            ms.load_mission(path)
        assert str(e.value).startswith(f"{path}:{line}:") and "invalid YAML: cannot read" in str(e.value)


@pytest.mark.parametrize("content", [
    b"buoys:\n- id: B1\n  position: {x: 0, y: \xff60}\n",                # not UTF-8
    b"buoys: 1" + b"9" * 5000 + b"\n",                                   # int() refuses > 4300 digits
    b"buoys:\n- id: B1\n  position: {x: 0, y: 60}\n  orbit_radius: -3\n",  # schema
], ids=["invalid-utf8", "5000-digit-int", "negative-radius"])
def test_runtime_cli_refuses_a_bad_mission_with_exit_code_2(tmp_path, content):
    path = tmp_path / "BAD.yaml"
    path.write_bytes(content)
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", str(path),
                           "--link", f"udpin:127.0.0.1:{free_udp_port()}"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert str(path) in proc.stderr and "invalid mission" in proc.stderr


# ================================================================== 2. LaserScan payloads
TS = get_typestore(Stores.ROS2_HUMBLE)
LaserScanMsg = TS.types["sensor_msgs/msg/LaserScan"]
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]
TYPE = "sensor_msgs/msg/LaserScan"
TWO_PI = 2.0 * math.pi

f32 = st.one_of(
    st.floats(width=32, allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-30, -1e-30, 3.4e38, -3.4e38, TWO_PI, -TWO_PI, 6.3, -6.3, math.pi, 0.01, -0.01,
                     1.0, 50.0, -1.0]),
)
sane_f32 = st.floats(0.0, 60.0, width=32)


def _f32_array(draw, n: int, element) -> np.ndarray:
    """n float32 values: each drawn when few, else one value everywhere but one beam."""
    if n <= 64:
        return np.array(draw(st.lists(element, min_size=n, max_size=n)), dtype=np.float32)
    out = np.full(n, draw(element), dtype=np.float32)
    out[draw(st.integers(0, n - 1))] = draw(element)
    return out


@st.composite
def scan_fields(draw):
    """LaserScan fields. ``plausible``: header, angles and limits valid, only the ranges wild
    (exercises the no-return rule); otherwise any field may be absurd."""
    plausible = draw(st.booleans())
    n = draw(st.one_of(st.integers(0, 8), st.integers(0, 400), st.sampled_from([360, 1000, 2000])))
    ranges = _f32_array(draw, n, draw(st.sampled_from([f32, sane_f32, st.one_of(f32, sane_f32)])))
    if plausible or draw(st.booleans()):
        angle_min = draw(st.sampled_from([-math.pi, 0.0, 1.0]))
        increment = draw(st.sampled_from([TWO_PI / max(n, 1), -TWO_PI / max(n, 1), 0.01]))
    else:
        angle_min, increment = draw(f32), draw(f32)
    n_int = draw(st.sampled_from([0, n]) if plausible else st.sampled_from([0, 0, n, n, n + 1, max(n - 1, 0), 3]))
    if plausible:
        sec, nanosec = draw(st.integers(0, 2**31 - 1)), draw(st.integers(0, 999_999_999))
        range_min, range_max = draw(st.sampled_from([0.0, 0.5, -1.0])), draw(st.sampled_from([50.0, 1.0, 1e4]))
    else:
        sec = draw(st.one_of(st.integers(0, 2_000_000_000), st.integers(-2**31, 2**31 - 1)))
        nanosec = draw(st.one_of(st.integers(0, 999_999_999), st.integers(0, 2**32 - 1)))
        range_min, range_max = draw(st.one_of(st.just(0.0), f32)), draw(st.one_of(st.just(50.0), f32))
    return dict(sec=sec, nanosec=nanosec, frame_id=draw(st.one_of(st.just("radar"), st.text(max_size=20))),
                angle_min=angle_min, angle_increment=increment, range_min=range_min, range_max=range_max,
                ranges=ranges, intensities=_f32_array(draw, n_int, f32))


def serialize(fields) -> bytes:
    msg = LaserScanMsg(
        header=Header(stamp=Time(sec=fields["sec"], nanosec=fields["nanosec"]), frame_id=fields["frame_id"]),
        angle_min=fields["angle_min"], angle_max=0.0, angle_increment=fields["angle_increment"],
        time_increment=0.0, scan_time=0.0, range_min=fields["range_min"], range_max=fields["range_max"],
        ranges=fields["ranges"], intensities=fields["intensities"])
    return bytes(TS.serialize_cdr(msg, TYPE, little_endian=True))


def documented_refusal(fields) -> bool:
    """Rules 4–12 of runtime/laserscan.py's docstring, on the float32 values as sent."""
    f = lambda key: float(np.float32(fields[key]))  # noqa: E731
    n = fields["ranges"].shape[0]
    amin, inc, rmin, rmax = f("angle_min"), f("angle_increment"), f("range_min"), f("range_max")
    return (fields["sec"] < 0 or fields["nanosec"] >= 1_000_000_000 or n == 0
            or not (math.isfinite(amin) and math.isfinite(inc))
            or (inc == 0.0 and n > 1) or abs(amin) > TWO_PI or (n > 1 and abs(inc) > TWO_PI)
            or (n - 1) * abs(inc) > TWO_PI + abs(inc)
            or not math.isfinite(rmax) or rmax <= 0.0 or math.isnan(rmin) or rmin > rmax
            or fields["intensities"].shape[0] not in (0, n)
            or bool(np.isnan(fields["ranges"]).all()))  # rule 12: every beam NaN


def check_scan(scan) -> None:
    """What every decoded Scan guarantees: finite ranges in [0, range_max], finite angles."""
    assert isinstance(scan, Scan)
    n = scan.n_beams
    assert n >= 1 and scan.angles_rad.shape == (n,) and scan.ranges_m.shape == (n,)
    assert math.isfinite(scan.range_max_m) and scan.range_max_m > 0
    assert np.isfinite(scan.ranges_m).all() and (scan.ranges_m >= 0).all() and (scan.ranges_m <= scan.range_max_m).all()
    assert np.isfinite(scan.angles_rad).all() and math.isfinite(scan.stamp_s) and scan.stamp_s >= 0
    assert not scan.ranges_m.flags.writeable and not scan.angles_rad.flags.writeable
    assert scan.intensities is None or scan.intensities.shape == (n,)


def decode_or_refuse(payload):
    """decode_laserscan's outcome: a checked Scan, or None for a MalformedScan with a message."""
    try:
        scan = decode_laserscan(payload)
    except MalformedScan as e:
        assert str(e), "MalformedScan without a message"
        return None
    check_scan(scan)
    return scan


def ranges_count_offset(payload: bytes, fields) -> int:
    """Offset of the ranges length prefix: the message ends with two 4-aligned float32 sequences."""
    off = len(payload) - 4 - 4 * fields["intensities"].shape[0] - 4 * fields["ranges"].shape[0] - 4
    assert struct.unpack_from("<I", payload, off)[0] == fields["ranges"].shape[0]
    return off


@st.composite
def scan_payloads(draw):
    """(payload, fields or None): fields when the payload is exactly the serialised fields."""
    kind = draw(st.sampled_from(["fields"] * 4 + ["count", "truncate", "flip", "append", "encap", "random",
                                                  "random-cdr"]))
    if kind == "random":
        return draw(st.binary(max_size=200)), None
    if kind == "random-cdr":
        return CDR_LE_HEADER + draw(st.binary(max_size=200)), None
    fields = draw(scan_fields())
    payload = serialize(fields)
    if kind == "fields":
        return payload, fields
    buf = bytearray(payload)
    if kind == "count":  # a beam / intensity / frame_id count that the data does not back
        claim = draw(st.one_of(st.sampled_from([0, 1, 2**16, 2**31 - 1, 2**31, 2**32 - 1]), st.integers(0, 2**32 - 1)))
        which = draw(st.sampled_from(["ranges", "intensities", "frame_id"]))
        off = {"ranges": ranges_count_offset(payload, fields), "intensities": len(payload) - 4 - 4 * fields[
            "intensities"].shape[0], "frame_id": 12}[which]
        struct.pack_into("<I", buf, off, claim)
    elif kind == "truncate":
        del buf[draw(st.integers(0, len(buf) - 1)):]
    elif kind == "flip":
        for _ in range(draw(st.integers(1, 6))):
            buf[draw(st.integers(0, len(buf) - 1))] ^= draw(st.integers(1, 255))
    elif kind == "append":
        buf += draw(st.binary(min_size=1, max_size=40))
    elif kind == "encap":
        buf[:4] = draw(st.sampled_from([b"\x00\x00\x00\x00", b"\x00\x07\x00\x00", b"\x00\x0b\x00\x00",
                                        b"\x01\x00\x00\x00", b"\x00\x01\xff\xff"]))
        if buf[:2] == b"\x00\x01":
            return bytes(buf), fields  # option bytes are not checked: still the same message
    return bytes(buf), None


@settings(max_examples=500, deadline=None)
@given(case=scan_payloads())
def test_laserscan_decode_fuzz(case):
    payload, fields = case
    scan = decode_or_refuse(payload)
    if fields is None:
        event("mutated: " + ("refused" if scan is None else "decoded"))
        return
    # an intact message: refused exactly when the module's documented rules say so
    refuse = documented_refusal(fields)
    assert (scan is None) == refuse, f"decode {'refused' if scan is None else 'accepted'} {fields}"
    event("intact: " + ("refused" if refuse else "decoded"))
    if scan is None:
        return
    raw = fields["ranges"].astype(np.float64)
    rmin, rmax = max(float(np.float32(fields["range_min"])), 0.0), float(np.float32(fields["range_max"]))
    with np.errstate(invalid="ignore"):
        expected = np.where((raw >= rmin) & (raw <= rmax), raw, rmax)  # no return reads range_max
    np.testing.assert_array_equal(scan.ranges_m, expected)
    assert scan.range_max_m == rmax
    assert scan.stamp_s == fields["sec"] + fields["nanosec"] * 1e-9
    n = raw.shape[0]
    np.testing.assert_array_equal(scan.angles_rad, float(np.float32(fields["angle_min"]))
                                  + np.arange(n) * float(np.float32(fields["angle_increment"])))


@pytest.mark.parametrize("claim", [2**31 - 1, 2**32 - 1])
def test_laserscan_huge_claimed_beam_count_is_refused_quickly(claim):
    fields = dict(sec=1, nanosec=0, frame_id="radar", angle_min=0.0, angle_increment=0.01, range_min=0.0,
                  range_max=50.0, ranges=np.ones(3, np.float32), intensities=np.zeros(0, np.float32))
    buf = bytearray(serialize(fields))
    struct.pack_into("<I", buf, ranges_count_offset(bytes(buf), fields), claim)
    t0 = time.perf_counter()
    with pytest.raises(MalformedScan, match="not a LaserScan"):
        decode_laserscan(bytes(buf))
    assert time.perf_counter() - t0 < 1.0  # no allocation of the claimed size


# ------------------------------------------------------------------ the subscriber's callback
class _FakeSession:
    def declare_subscriber(self, key, callback):
        self.key, self.callback = key, callback
        return self

    def undeclare(self):
        pass


class _Payload:
    def __init__(self, data):
        self.data = data

    def to_bytes(self):
        if isinstance(self.data, Exception):
            raise self.data
        return self.data


class _Sample:
    """Shaped like zenoh.Sample as RadarSubscriber uses it: kind, payload.to_bytes()."""

    def __init__(self, data, kind=zenoh.SampleKind.PUT):
        self.kind = kind
        self.payload = _Payload(data)


samples = st.one_of(
    scan_payloads().map(lambda case: _Sample(case[0])),
    st.integers(0, 5).map(lambda s: _Sample(serialize(dict(
        sec=s, nanosec=0, frame_id="radar", angle_min=0.0, angle_increment=0.5, range_min=0.0, range_max=50.0,
        ranges=np.full(4, 7.0, np.float32), intensities=np.zeros(0, np.float32))))),  # good scans, repeats
    st.just(None).map(lambda _: _Sample(b"", kind=zenoh.SampleKind.DELETE)),
    st.sampled_from([RuntimeError("payload gone"), MemoryError("shm"), UnicodeDecodeError("utf-8", b"", 0, 1, "x")])
    .map(_Sample),
)


@settings(max_examples=200, deadline=None)
@given(batch=st.lists(samples, min_size=1, max_size=6))
def test_radar_subscriber_callback_never_raises_and_counts_malformed(batch):
    session = _FakeSession()
    sub = RadarSubscriber(session, clock=iter(range(10**6)).__next__)
    puts = malformed = 0
    good: list[float] = []
    for sample in batch:
        before = sub.latest()
        assert session.callback(sample) is None  # never raises onto the Zenoh thread
        if sample.kind != zenoh.SampleKind.PUT:
            assert sub.latest() is before
            continue
        puts += 1
        data = sample.payload.data
        scan = None if isinstance(data, Exception) else decode_or_refuse(data)
        if scan is None:
            malformed += 1
            assert sub.latest() is before, "a malformed payload replaced the kept scan"
        else:
            good.append(scan.stamp_s)
        assert (sub.received, sub.malformed) == (puts, malformed)
    # the ordering rules (out of order, duplicates, clock resets) are tests/test_radar_input.py's;
    # here: only good scans are kept, the first good one always, and every dropped one is counted
    latest = sub.latest()
    assert (latest is None) == (not good)
    if latest is not None:
        assert latest[0].stamp_s in good
        check_scan(latest[0])
        assert sub.out_of_order + sub.duplicates <= len(good) - 1
    assert (sub.last_error is not None) == (malformed > 0) and (sub.last_error is None or sub.last_error.strip())
    json.dumps(sub.stats(), allow_nan=True)  # the stats stay serialisable


# ================================================================== 3. MAVLink garbage
VEHICLE = 1
BASE_MODE = 5  # ArduRover LOITER
SENTINEL_MODE = 15  # GUIDED: sent after the garbage to prove the link still works
POLL_TIMEOUT_S = 5.0


class _Frames:
    """A write()-able file that keeps each packed MAVLink frame."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, data):
        self.frames.append(bytes(data))


def encoder(sysid: int, compid: int = 1):
    out = _Frames()
    mav = apm.MAVLink(out, srcSystem=sysid, srcComponent=compid)
    return mav, out


def vehicle_frames(custom_mode: int = BASE_MODE) -> list[bytes]:
    mav, out = encoder(VEHICLE, 1)
    mav.heartbeat_send(apm.MAV_TYPE_SURFACE_BOAT, apm.MAV_AUTOPILOT_ARDUPILOTMEGA,
                       apm.MAV_MODE_FLAG_SAFETY_ARMED | apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode,
                       apm.MAV_STATE_ACTIVE)
    mav.global_position_int_send(12_000, 222_500_000, 1_135_300_000, 0, 0, 100, -50, 0, 9000)
    mav.attitude_send(12_000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.1)
    mav.home_position_send(222_500_000, 1_135_300_000, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    mav.statustext_send(apm.MAV_SEVERITY_INFO, b"baseline")
    mav.param_value_send(b"RC1_MIN", 1000.0, apm.MAV_PARAM_TYPE_REAL32, 1, 0)
    return out.frames


def snapshot(link: VehicleLink) -> dict:
    t = link.telemetry
    return dict(target=(link.target_system, link.target_component), mode=t.mode, armed=t.armed,
                system_status=t.system_status, heartbeat=t.heartbeat_wall_s, boot=t.boot_s, lat=t.lat_deg,
                lon=t.lon_deg, vx=t.vx_mps, vy=t.vy_mps, pos_boot=t.position_boot_s, att_boot=t.attitude_boot_s,
                heading=t.heading_rad, yaw_rate=t.yaw_rate_rps, home=t.home, statustext=list(t.statustext),
                params=dict(t.params))


def poll_until(link: VehicleLink, condition, timeout_s: float = POLL_TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        link.poll()  # must never raise, whatever arrived
        if condition():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)


class _Boat:
    """A VehicleLink on udpin:127.0.0.1:<ephemeral>, with a UDP socket playing the network."""

    def __init__(self, target_system=None):
        self.link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(target_system=target_system))
        self.addr = self.link.conn.port.getsockname()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, datagram: bytes):
        self.sock.sendto(datagram, self.addr)

    def establish(self):
        """The vehicle's own state, from system 1."""
        for frame in vehicle_frames():
            self.send(frame)
        assert poll_until(self.link, lambda: "RC1_MIN" in self.link.telemetry.params
                          and self.link.telemetry.heading_rad is not None and self.link.telemetry.home is not None
                          and self.link.telemetry.mode == BASE_MODE), "the vehicle's own frames did not arrive"
        return snapshot(self.link)

    def close(self):
        self.sock.close()
        self.link.conn.close()


@st.composite
def foreign_messages(draw, mav):
    """One valid message from a foreign system, any field values."""
    u8, u16, u32 = st.integers(0, 255), st.integers(0, 2**16 - 1), st.integers(0, 2**32 - 1)
    i16, i32 = st.integers(-2**15, 2**15 - 1), st.integers(-2**31, 2**31 - 1)
    fl = st.floats(width=32, allow_nan=True, allow_infinity=True)
    kind = draw(st.sampled_from(["HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "HOME_POSITION", "STATUSTEXT",
                                 "PARAM_VALUE"]))
    if kind == "HEARTBEAT":
        return mav.heartbeat_encode(draw(st.one_of(st.sampled_from([apm.MAV_TYPE_SURFACE_BOAT, apm.MAV_TYPE_GROUND_ROVER,
                                                                    apm.MAV_TYPE_GCS]), u8)),
                                    draw(st.one_of(st.just(apm.MAV_AUTOPILOT_ARDUPILOTMEGA), u8)), draw(u8), draw(u32),
                                    draw(u8))
    if kind == "GLOBAL_POSITION_INT":
        return mav.global_position_int_encode(draw(u32), draw(i32), draw(i32), draw(i32), draw(i32), draw(i16),
                                              draw(i16), draw(i16), draw(u16))
    if kind == "ATTITUDE":
        return mav.attitude_encode(draw(u32), *(draw(fl) for _ in range(6)))
    if kind == "HOME_POSITION":
        return mav.home_position_encode(draw(i32), draw(i32), draw(i32), draw(fl), draw(fl), draw(fl),
                                        [draw(fl) for _ in range(4)], draw(fl), draw(fl), draw(fl))
    if kind == "STATUSTEXT":
        return mav.statustext_encode(draw(u8), draw(st.binary(max_size=50)))
    return mav.param_value_encode(draw(st.one_of(st.just(b"RC1_MIN"), st.binary(max_size=16))), draw(fl), draw(u8),
                                  draw(u16), draw(u16))


@st.composite
def foreign_traffic(draw):
    sysid = draw(st.integers(0, 255).filter(lambda s: s != VEHICLE))
    mav, out = encoder(sysid, draw(st.integers(0, 255)))
    for msg in draw(st.lists(foreign_messages(mav), min_size=1, max_size=12)):
        mav.send(msg)
    return sysid, out.frames, draw(st.booleans())


@settings(max_examples=200, deadline=None)
@given(traffic=foreign_traffic(), pinned=st.booleans())
def test_mavlink_from_a_foreign_system_is_counted_and_changes_nothing(traffic, pinned):
    sysid, frames, one_datagram = traffic
    boat = _Boat(target_system=VEHICLE if pinned else None)
    try:
        before = boat.establish()
        foreign0, bad0 = boat.link.telemetry.ignored_foreign, boat.link.telemetry.bad_data
        if one_datagram:
            boat.send(b"".join(frames))
        else:
            for frame in frames:
                boat.send(frame)
        expected = foreign0 + len(frames)
        assert poll_until(boat.link, lambda: boat.link.telemetry.ignored_foreign >= expected)
        boat.link.poll()
        assert boat.link.telemetry.ignored_foreign == expected
        assert boat.link.telemetry.bad_data == bad0
        assert snapshot(boat.link) == before, f"system {sysid} changed the vehicle's telemetry"
    finally:
        boat.close()


@st.composite
def junk_datagrams(draw):
    """Random bytes, and foreign frames truncated or with one byte changed."""
    out = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["random", "random", "truncated", "flipped", "magic"]))
        if kind == "random":
            out.append(draw(st.binary(min_size=1, max_size=400)))
            continue
        if kind == "magic":  # start bytes of v2 / v1 frames followed by noise
            out.append(draw(st.sampled_from([b"\xfd", b"\xfe"])) + draw(st.binary(max_size=300)))
            continue
        mav, frames = encoder(draw(st.integers(2, 255)), 1)
        mav.send(draw(foreign_messages(mav)))
        frame = bytearray(frames.frames[0])
        if kind == "truncated":
            del frame[draw(st.integers(1, len(frame) - 1)):]
        else:
            i = draw(st.integers(0, len(frame) - 1))
            frame[i] ^= draw(st.integers(1, 255))
        out.append(bytes(frame))
    return out


@settings(max_examples=200, deadline=None)
@given(datagrams=junk_datagrams())
def test_mavlink_garbage_is_counted_and_the_link_recovers(datagrams):
    boat = _Boat()
    try:
        before = boat.establish()
        bad0 = boat.link.telemetry.bad_data
        for d in datagrams:
            boat.send(d)
        if datagrams[0][0] not in (0xFD, 0xFE):  # a bad start byte: at least one BAD_DATA, counted
            assert poll_until(boat.link, lambda: boat.link.telemetry.bad_data > bad0), "garbage was not counted"
        else:
            poll_until(boat.link, lambda: False, timeout_s=0.01)
        after = snapshot(boat.link)
        # only foreign frames and noise were sent: the vehicle's state is untouched
        assert after == before
        # ...and the vehicle's next frames get through once the parser resynchronises
        # (a pending frame claims at most 280 bytes: 20 heartbeats of 21 bytes are plenty)
        sentinel = vehicle_frames(SENTINEL_MODE)[0]
        for _ in range(20):
            boat.send(sentinel)
        assert poll_until(boat.link, lambda: boat.link.telemetry.mode == SENTINEL_MODE), \
            "the link did not recover after garbage"
    finally:
        boat.close()


# ================================================================== 4. ONNX files and manifest
@pytest.fixture(scope="module")
def shipped():
    """The shipped policies and manifest, as bytes."""
    if not (MODELS / P.MANIFEST_NAME).is_file():
        pytest.skip("no shipped models/ in this checkout")
    files = {m: (MODELS / f"{m}.onnx").read_bytes() for m in P.MODULES}
    return files, json.loads((MODELS / P.MANIFEST_NAME).read_text())


class _Models:
    """A working models folder: ``path``; :meth:`restore` puts the shipped files back."""

    def __init__(self, path: Path, files: dict, manifest: dict):
        self.path, self.files, self.manifest = path, files, manifest

    def __repr__(self):  # hypothesis prints fixtures in a failing example: keep it short
        return f"_Models({self.path})"

    def restore(self) -> Path:
        for m, data in self.files.items():
            (self.path / f"{m}.onnx").write_bytes(data)
        (self.path / P.MANIFEST_NAME).write_text(json.dumps(self.manifest))
        return self.path


@pytest.fixture(scope="module")
def models(tmp_path_factory, shipped):
    """One working models folder for the module; every example starts with restore()."""
    return _Models(tmp_path_factory.mktemp("models"), *shipped)


def with_sha(manifest: dict, module: str, data: bytes) -> dict:
    out = json.loads(json.dumps(manifest))
    out["modules"][module]["sha256"] = hashlib.sha256(data).hexdigest()
    return out


def expect_policy_error(path: Path, module: str, manifest_path: Path | None = None) -> P.PolicyFileError:
    try:
        P.load_policy(path, module, verify_manifest=manifest_path is not None)
    except P.PolicyFileError as e:
        named = {path} | ({manifest_path} if manifest_path else set())
        assert e.path in named, f"error names {e.path}, expected one of {named}"
        assert str(e).startswith(f"{e.path}: ") and e.problem.strip()
        return e
    raise AssertionError(f"{path} was loaded as the {module} policy")


onnx_modules = st.sampled_from(["goal", "circle", "goal", "circle", "avoid"])  # avoid is 20x larger: fewer


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURE_HC)
@given(module=onnx_modules, data=st.data(), manifest_mode=st.sampled_from(["stale", "consistent", "none"]))
def test_onnx_truncated_is_refused(models, module, data, manifest_mode):
    files, manifest = models.files, models.manifest
    models_dir = models.restore()
    path = models_dir / f"{module}.onnx"
    cut = data.draw(st.one_of(st.integers(0, len(files[module]) - 1), st.integers(0, 64)), label="offset")
    body = files[module][:cut]
    path.write_bytes(body)
    if manifest_mode == "consistent":
        (models_dir / P.MANIFEST_NAME).write_text(json.dumps(with_sha(manifest, module, body)))
    e = expect_policy_error(path, module, None if manifest_mode == "none" else models_dir / P.MANIFEST_NAME)
    if cut == 0:
        assert "empty" in e.problem
    elif manifest_mode == "stale":
        assert "sha256" in e.problem


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURE_HC)
@given(module=onnx_modules, data=st.data(), consistent=st.booleans())
def test_onnx_byte_flips_are_refused_or_load_a_checked_policy(models, module, data, consistent):
    files, manifest = models.files, models.manifest
    models_dir = models.restore()
    path = models_dir / f"{module}.onnx"
    buf = bytearray(files[module])
    n = len(buf)
    # distinct offsets (two flips of one byte could cancel): in the first 4 KiB (graph structure,
    # names, shapes), in the metadata strings at the end (from the first "usv." key), anywhere
    meta = buf.find(b"usv.")
    at = data.draw(st.lists(st.one_of(st.integers(0, min(n, 4096) - 1), st.integers(max(meta - 16, 0), n - 1),
                                      st.integers(0, n - 1)),
                            min_size=1, max_size=8, unique=True), label="offsets")
    for i in at:
        buf[i] ^= data.draw(st.integers(1, 255), label="xor")
    assert bytes(buf) != files[module]
    path.write_bytes(bytes(buf))
    if not consistent:  # the manifest catches any change
        e = expect_policy_error(path, module, models_dir / P.MANIFEST_NAME)
        assert "sha256" in e.problem
        return
    (models_dir / P.MANIFEST_NAME).write_text(json.dumps(with_sha(manifest, module, bytes(buf))))
    try:
        policy = P.load_policy(path, module)
    except P.PolicyFileError as e:
        assert e.path == path and str(e).startswith(f"{path}: ") and e.problem.strip()
        event("flipped: refused")
        return
    # a flip in the weights loads (only the manifest can tell): it still meets the contract
    event("flipped: loaded")
    assert policy.module == module and policy.metadata["usv.module"] == module
    assert policy.input_names == ((P.IMAGE_INPUT, P.MOTION_INPUT) if module == "avoid" else (P.NAV_INPUT,))


def test_onnx_metadata_not_utf8_is_refused(models):
    """Regression: onnxruntime loads a model whose metadata key is not UTF-8, then Python's
    read of custom_metadata_map raised UnicodeDecodeError (a traceback, not a PolicyFileError)."""
    models_dir = models.restore()
    path = models_dir / "goal.onnx"
    buf = bytearray(models.files["goal"])
    buf[buf.find(b"usv.seed")] = 0xFF
    path.write_bytes(bytes(buf))
    (models_dir / P.MANIFEST_NAME).write_text(json.dumps(with_sha(models.manifest, "goal", bytes(buf))))
    assert "not UTF-8" in expect_policy_error(path, "goal", models_dir / P.MANIFEST_NAME).problem


@pytest.mark.parametrize("src,dst", [(a, b) for a in P.MODULES for b in P.MODULES if a != b])
def test_onnx_swapped_between_modules_is_refused(models, src, dst):
    files, manifest = models.files, models.manifest
    models_dir = models.restore()
    path = models_dir / f"{dst}.onnx"
    path.write_bytes(files[src])
    (models_dir / P.MANIFEST_NAME).write_text(json.dumps(with_sha(manifest, dst, files[src])))
    e = expect_policy_error(path, dst, models_dir / P.MANIFEST_NAME)
    assert f"is a {src!r} policy" in e.problem and f"loaded as the {dst!r} policy" in e.problem
    with pytest.raises(P.PolicyFileError, match=f"{dst}.onnx"):
        P.load_policies(models_dir)


def test_onnx_empty_file_is_refused(models):
    models_dir = models.restore()
    path = models_dir / "circle.onnx"
    path.write_bytes(b"")
    for manifest_path in (models_dir / P.MANIFEST_NAME, None):
        assert "file is empty" in expect_policy_error(path, "circle", manifest_path).problem


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False), st.text(max_size=10)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=8)


@st.composite
def manifests(draw, manifest: dict) -> bytes:
    text = json.dumps(manifest).encode()
    kind = draw(st.sampled_from(["random", "truncated", "deep", "field", "field", "top", "flip"]))
    if kind == "random":
        return draw(st.binary(max_size=200))
    if kind == "truncated":
        return text[:draw(st.integers(0, len(text) - 1))]
    if kind == "flip":
        buf = bytearray(text)
        for _ in range(draw(st.integers(1, 4))):
            buf[draw(st.integers(0, len(buf) - 1))] = draw(st.integers(0, 255))
        return bytes(buf)
    if kind == "deep":
        depth = draw(st.sampled_from([50, 5000, 100_000]))
        opener = draw(st.sampled_from(["[", '{"a":']))
        return ('{"modules": ' + opener * depth).encode() if draw(st.booleans()) else (opener * depth).encode()
    if kind == "top":
        return json.dumps(draw(json_values)).encode()
    out = json.loads(text)
    where = draw(st.sampled_from(["modules", "goal", "sha256", "file", "format_version", "bytes"]))
    if where == "modules":
        out["modules"] = draw(json_values)
    elif where == "goal":
        out["modules"]["goal"] = draw(json_values)
    elif where in ("sha256", "file", "bytes"):
        out["modules"]["goal"][where] = draw(json_values)
    else:
        out[where] = draw(json_values)
    return json.dumps(out).encode()


def manifest_accepts(content: bytes, name: str, sha: str, module: str) -> bool:
    """What runtime/policy.py documents: readable JSON with a 'modules' table listing the file."""
    try:
        doc = json.loads(content.decode("utf-8"))
    except (ValueError, RecursionError):
        return False
    if not isinstance(doc, dict) or not isinstance(doc.get("modules"), dict):
        return False
    entry = doc["modules"].get(module)
    return isinstance(entry, dict) and "sha256" in entry and entry.get("file", name) == name \
        and str(entry["sha256"]) == sha


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURE_HC)
@given(data=st.data())
def test_onnx_manifest_corrupted_is_refused(models, data):
    files, manifest = models.files, models.manifest
    models_dir = models.restore()
    content = data.draw(manifests(manifest), label="manifest")
    manifest_path = models_dir / P.MANIFEST_NAME
    manifest_path.write_bytes(content)
    path = models_dir / "goal.onnx"
    if manifest_accepts(content, path.name, hashlib.sha256(files["goal"]).hexdigest(), "goal"):
        event("manifest still valid")
        assert P.load_policy(path, "goal").module == "goal"
        return
    event("manifest refused")
    expect_policy_error(path, "goal", manifest_path)
