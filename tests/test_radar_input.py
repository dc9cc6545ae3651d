"""Radar input and status over a real Zenoh link on loopback (runtime/radar_input.py)."""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest
import zenoh

from runtime.laserscan import encode_laserscan
from runtime.radar_input import (
    DEFAULT_RADAR_KEY,
    DEFAULT_STATUS_KEY,
    RadarSubscriber,
    StatusPublisher,
    encode_status,
    open_session,
    session_config,
)

LINK_TIMEOUT_S = 10.0
RMAX = 50.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s: float = LINK_TIMEOUT_S, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture
def sessions():
    """(listener, connector): two peers linked over tcp/127.0.0.1:<free port>, no multicast."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    listener = open_session(listen=[endpoint])
    connector = open_session(connect=[endpoint])
    try:
        wait_for(lambda: listener.info.peers_zid() and connector.info.peers_zid(), what="the Zenoh link")
        yield listener, connector
    finally:
        connector.close()
        listener.close()


def matched(publisher):
    wait_for(lambda: publisher.matching_status, what="the subscriber to be declared on the publisher side")
    return publisher


PROBE = b"probe"


@pytest.fixture
def route():
    """``route(listener, connector, key)``: block until a put on ``key`` from the connector
    reaches the listener. Measured with zenoh 1.10: the first put after ``matching_status``
    turns true is sometimes lost (about one link in three), later ones arrive; so the tests
    send probes (on a probe subscriber declared first, kept until teardown) before the code
    under test subscribes, and count exactly from then on."""
    probes = []

    def establish(listener, connector, key):
        seen = []
        probes.append(listener.declare_subscriber(key, lambda s: seen.append(s.payload.to_bytes())))
        deadline = time.monotonic() + LINK_TIMEOUT_S
        while not seen:
            assert time.monotonic() < deadline, f"no route to {key} after {LINK_TIMEOUT_S} s"
            connector.put(key, PROBE)
            time.sleep(0.02)

    yield establish
    for p in probes:
        p.undeclare()


def scan_bytes(stamp_s, n=360, value=10.0):
    return encode_laserscan(np.full(n, value), -math.pi, 2 * math.pi / n, 0.1, RMAX, stamp_s)


@pytest.fixture
def radar(sessions, route):
    listener, connector = sessions
    route(listener, connector, DEFAULT_RADAR_KEY)
    sub = RadarSubscriber(listener)
    pub = matched(connector.declare_publisher(DEFAULT_RADAR_KEY))
    try:
        yield sub, pub
    finally:
        pub.undeclare()
        sub.close()


def test_latest_is_newest_good_scan(radar):
    sub, pub = radar
    assert sub.latest() is None and sub.age_s() == math.inf
    for k, stamp in enumerate((100.0, 100.1, 100.2)):
        pub.put(scan_bytes(stamp, value=5.0 + k))
    wait_for(lambda: sub.received == 3, what="three scans")
    scan, received_at = sub.latest()
    assert scan.stamp_s == pytest.approx(100.2, abs=1e-9)
    assert scan.n_beams == 360
    np.testing.assert_array_equal(scan.ranges_m, 7.0)
    assert sub.malformed == sub.out_of_order == 0
    assert 0.0 <= sub.age_s() < 5.0
    assert received_at <= time.monotonic()


def test_any_beam_count(radar):
    sub, pub = radar
    for k, n in enumerate((1, 7, 1000)):
        pub.put(scan_bytes(float(k + 1), n=n))
        wait_for(lambda: sub.latest() is not None and sub.latest()[0].n_beams == n, what=f"a {n}-beam scan")


def test_garbage_counted_and_dropped(radar):
    sub, pub = radar
    pub.put(scan_bytes(5.0))
    wait_for(lambda: sub.latest() is not None, what="the first scan")
    kept = sub.latest()
    for junk in (b"", b"garbage", b"\x00\x01\x00\x00" + b"\xff" * 40, scan_bytes(6.0)[:-3], b'{"a": 1}'):
        pub.put(junk)
    wait_for(lambda: sub.malformed == 5, what="five malformed payloads")
    assert sub.latest() is kept
    assert sub.received == 6
    assert sub.last_error
    pub.put(scan_bytes(7.0))  # still alive afterwards
    wait_for(lambda: sub.latest()[0].stamp_s == 7.0, what="a good scan after garbage")


def test_out_of_order_and_duplicate_dropped(radar):
    sub, pub = radar
    pub.put(scan_bytes(10.0, value=1.0))
    pub.put(scan_bytes(9.5, value=2.0))   # older (within the clock-reset margin): dropped
    pub.put(scan_bytes(10.0, value=3.0))  # same stamp: dropped
    pub.put(scan_bytes(11.0, value=4.0))
    pub.put(scan_bytes(10.5, value=5.0))  # older than 11: dropped
    wait_for(lambda: sub.received == 5, what="five scans")
    scan, _ = sub.latest()
    assert scan.stamp_s == 11.0 and scan.ranges_m[0] == 4.0
    assert sub.out_of_order == 2 and sub.duplicates == 1 and sub.malformed == 0


def test_a_restarted_radar_clock_is_a_new_epoch_not_a_stale_sensor(radar):
    sub, pub = radar
    pub.put(scan_bytes(500.0, value=1.0))
    wait_for(lambda: sub.latest() is not None, what="the first scan")
    pub.put(scan_bytes(499.0, value=2.0))  # 1 s older: jitter/reordering, dropped
    pub.put(scan_bytes(0.1, value=3.0))    # 499.9 s older: the sensor restarted, kept
    pub.put(scan_bytes(0.2, value=4.0))    # and the new epoch goes on
    wait_for(lambda: sub.received == 4, what="four scans")
    scan, _ = sub.latest()
    assert scan.stamp_s == pytest.approx(0.2) and scan.ranges_m[0] == 4.0
    assert sub.out_of_order == 1 and sub.clock_resets == 1


def test_delete_samples_ignored(sessions, route):
    listener, connector = sessions
    route(listener, connector, "test/radar")
    sub = RadarSubscriber(listener, key="test/radar")
    pub = matched(connector.declare_publisher("test/radar"))
    try:
        pub.delete()
        pub.put(scan_bytes(1.0))
        wait_for(lambda: sub.latest() is not None, what="a scan")
        assert sub.received == 1 and sub.malformed == 0
    finally:
        pub.undeclare()
        sub.close()


def test_receive_time_from_clock_and_age(sessions, route):
    listener, connector = sessions
    route(listener, connector, "test/clock")
    now = [42.0]
    sub = RadarSubscriber(listener, key="test/clock", clock=lambda: now[0])
    pub = matched(connector.declare_publisher("test/clock"))
    try:
        pub.put(scan_bytes(3.0))
        wait_for(lambda: sub.latest() is not None, what="a scan")
        assert sub.latest()[1] == 42.0
        now[0] = 42.5
        assert sub.age_s() == pytest.approx(0.5)
        assert sub.age_s(now=45.0) == pytest.approx(3.0)
        stats = sub.stats()
        assert stats["received"] == 1 and stats["stamp_s"] == 3.0 and stats["age_s"] == pytest.approx(0.5)
    finally:
        pub.undeclare()
        sub.close()
        sub.close()  # idempotent


def test_burst_keeps_last(radar):
    sub, pub = radar
    n = 200
    for k in range(n):
        pub.put(scan_bytes(1.0 + 0.01 * k, n=90))
    wait_for(lambda: sub.received == n, what=f"{n} scans")
    assert sub.latest()[0].stamp_s == pytest.approx(1.0 + 0.01 * (n - 1))
    assert sub.out_of_order == sub.malformed == 0


def test_status_json_received(sessions, route):
    listener, connector = sessions
    route(listener, connector, DEFAULT_STATUS_KEY)
    got = []
    sink = listener.declare_subscriber(DEFAULT_STATUS_KEY, lambda s: got.append((s.payload.to_bytes(), str(s.encoding))))
    status_pub = StatusPublisher(connector)
    try:
        matched(status_pub._publisher)
        status = {"time_s": np.float32(1.5), "phase": "circle", "module": "circle", "buoy_index": np.int64(2),
                  "theta_total_rad": np.float64(3.25), "rudder_rad": float("nan"), "dist": float("inf"),
                  "obstacle": {"detected": np.bool_(False), "nearest_m": None, "bearing": np.array([0.5, np.nan])},
                  "link": {"ok": True, "age_s": (0.1, -np.inf)}}
        sent = status_pub.publish(status)
        wait_for(lambda: got, what="the status message")
        payload, encoding = got[0]
        assert payload == sent
        assert encoding.startswith("application/json")
        decoded = json.loads(payload)
        assert decoded == {"time_s": 1.5, "phase": "circle", "module": "circle", "buoy_index": 2,
                           "theta_total_rad": 3.25, "rudder_rad": None, "dist": None,
                           "obstacle": {"detected": False, "nearest_m": None, "bearing": [0.5, None]},
                           "link": {"ok": True, "age_s": [0.1, None]}}
        assert status_pub.published == 1
    finally:
        status_pub.close()
        sink.undeclare()


def test_encode_status_strict_json():
    payload = encode_status({"x": float("nan"), 3: np.int32(4)})
    assert json.loads(payload) == {"x": None, "3": 4}
    assert b"NaN" not in payload
    with pytest.raises(TypeError):
        encode_status({"x": object()})


# ------------------------------------------------------------------ configuration
def test_session_config_endpoints_and_scouting():
    c = session_config(connect=["tcp/127.0.0.1:7447"], listen="tcp/127.0.0.1:7448")
    assert json.loads(c.get_json("mode")) == "peer"
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    plain = session_config()
    assert json.loads(plain.get_json("mode")) == "peer"
    assert json.loads(plain.get_json("scouting/multicast/enabled")) is not False  # Zenoh's default
    with pytest.raises(ValueError):
        session_config(connect=["127.0.0.1:7447"])


def test_session_config_file_then_overrides(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{\n  // a standard Zenoh JSON5 config\n  mode: "client",\n'
                    '  connect: { endpoints: ["tcp/10.0.0.1:7447"] },\n'
                    '  scouting: { multicast: { enabled: true } },\n}\n')
    c = session_config(config_file=path)
    assert json.loads(c.get_json("mode")) == "client"
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is True
    c = session_config(connect=["tcp/127.0.0.1:9"], config_file=str(path))
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    (tmp_path / "peer.json5").write_text("{}")
    assert json.loads(session_config(config_file=tmp_path / "peer.json5").get_json("mode")) == "peer"


def test_open_session_with_config_file(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "listen.json5"
    path.write_text(json.dumps({"listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}))
    a = open_session(config_file=path)
    b = open_session(connect=[endpoint])
    try:
        wait_for(lambda: a.info.peers_zid() and b.info.peers_zid(), what="the link from a config file")
    finally:
        b.close()
        a.close()


def test_runtime_modules_do_not_import_training_stack():
    import subprocess
    import sys
    code = ("import sys, runtime.radar_input, runtime.laserscan; "
            "bad = [m for m in ('torch', 'sitl', 'training') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
