"""LaserScan ↔ CDR bytes (runtime/laserscan.py, docs/interfaces.md "Radar scans over Zenoh")."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from runtime.laserscan import CDR_LE_HEADER, MalformedScan, Scan, decode_laserscan, encode_laserscan

TS = get_typestore(Stores.ROS2_HUMBLE)
LaserScan = TS.types["sensor_msgs/msg/LaserScan"]
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]
TYPE = "sensor_msgs/msg/LaserScan"
RMAX = 50.0


def raw_msg(ranges=(1.0, 2.0, 3.0), angle_min=0.0, angle_increment=0.1, range_min=0.0, range_max=RMAX,
            sec=12, nanosec=500_000_000, frame_id="radar", intensities=()):
    """A LaserScan built with rosbags' message class directly (no validation)."""
    ranges = np.asarray(ranges, dtype=np.float32)
    return LaserScan(
        header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id),
        angle_min=angle_min, angle_max=angle_min + (len(ranges) - 1) * angle_increment,
        angle_increment=angle_increment, time_increment=0.0, scan_time=0.0,
        range_min=range_min, range_max=range_max,
        ranges=ranges, intensities=np.asarray(intensities, dtype=np.float32))


def raw_bytes(**kw) -> bytes:
    return bytes(TS.serialize_cdr(raw_msg(**kw), TYPE, little_endian=True))


# ------------------------------------------------------------------ round trip
@pytest.mark.parametrize("n", [1, 7, 360, 1000])
def test_round_trip(n):
    rng = np.random.default_rng(n)
    ranges = rng.uniform(0.5, RMAX - 0.5, n).astype(np.float32)
    inc = 2 * math.pi / n
    payload = encode_laserscan(ranges, -math.pi, inc, 0.1, RMAX, 1234.25, frame_id="base_radar")
    scan = decode_laserscan(payload)
    assert isinstance(scan, Scan)
    assert scan.n_beams == n
    assert scan.angles_rad.shape == (n,) and scan.ranges_m.shape == (n,)
    assert scan.angles_rad.dtype == np.float64 and scan.ranges_m.dtype == np.float64
    np.testing.assert_array_equal(scan.ranges_m, ranges.astype(np.float64))
    # float32 on the wire: angle_min and the increment round to float32
    expected = np.float32(-math.pi) + np.arange(n) * float(np.float32(inc))
    np.testing.assert_allclose(scan.angles_rad, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(scan.angles_rad, -math.pi + np.arange(n) * inc, atol=1e-4)
    assert scan.stamp_s == 1234.25
    assert scan.range_max_m == RMAX
    assert scan.frame_id == "base_radar"
    assert scan.intensities is None


def test_angles_not_wrapped_and_negative_increment():
    scan = decode_laserscan(encode_laserscan([5.0] * 4, 3.0, 0.25, 0.0, RMAX, 0.0))
    np.testing.assert_allclose(scan.angles_rad, [3.0, 3.25, 3.5, 3.75], atol=1e-6)  # past π: kept
    scan = decode_laserscan(encode_laserscan([5.0] * 3, 0.5, -0.25, 0.0, RMAX, 0.0))
    np.testing.assert_allclose(scan.angles_rad, [0.5, 0.25, 0.0], atol=1e-6)


def test_single_beam_any_increment():
    for inc in (0.0, 0.1):
        scan = decode_laserscan(encode_laserscan([7.0], 0.3, inc, 0.0, RMAX, 1.0))
        assert scan.n_beams == 1
        np.testing.assert_allclose(scan.angles_rad, [0.3], atol=1e-7)
        assert scan.ranges_m[0] == 7.0


def test_stamp_conversion():
    for stamp in (0.0, 1.0, 1e-9, 1761234567.123456789, 99.9999999999):
        payload = encode_laserscan([1.0], 0.0, 0.0, 0.0, RMAX, stamp)
        msg = TS.deserialize_cdr(payload, TYPE)
        assert 0 <= msg.header.stamp.nanosec < 1_000_000_000
        assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(stamp, abs=1e-9)
        assert decode_laserscan(payload).stamp_s == msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    assert decode_laserscan(raw_bytes(sec=7, nanosec=250_000_000)).stamp_s == 7.25


def test_intensities_round_trip():
    scan = decode_laserscan(encode_laserscan([1.0, 2.0], 0.0, 0.1, 0.0, RMAX, 0.0, intensities=[10.0, 20.0]))
    np.testing.assert_array_equal(scan.intensities, [10.0, 20.0])
    assert scan.intensities.dtype == np.float64


def test_scan_arrays_read_only():
    scan = decode_laserscan(encode_laserscan([1.0, 2.0], 0.0, 0.1, 0.0, RMAX, 0.0, intensities=[1.0, 2.0]))
    for a in (scan.angles_rad, scan.ranges_m, scan.intensities):
        with pytest.raises(ValueError):
            a[0] = 0.0


# --------------------------------------------------------------- wire format
def test_bytes_equal_rosbags_message_class():
    ranges = [1.0, float("inf"), 3.5, float("nan"), 49.0]
    ours = encode_laserscan(ranges, -0.5, 0.25, 0.2, RMAX, 12.5, frame_id="radar", intensities=[1, 2, 3, 4, 5])
    theirs = raw_bytes(ranges=ranges, angle_min=-0.5, angle_increment=0.25, range_min=0.2, range_max=RMAX,
                       sec=12, nanosec=500_000_000, frame_id="radar", intensities=[1, 2, 3, 4, 5])
    assert isinstance(ours, bytes)
    assert ours == theirs


def test_encapsulation_header_is_cdr_le():
    payload = encode_laserscan([1.0, 2.0], 0.0, 0.1, 0.0, RMAX, 3.0)
    assert payload[:4] == b"\x00\x01\x00\x00" == CDR_LE_HEADER


def test_bytes_match_hand_computed_ros2_layout():
    """An independent check of the XCDR1 layout rosbags writes (test-side packing only)."""
    payload = encode_laserscan([1.5, 2.5], -1.0, 0.5, 0.25, 40.0, 3.000000007, frame_id="ab")
    body = struct.pack("<iI", 3, 7)                      # header.stamp
    body += struct.pack("<I", 3) + b"ab\x00" + b"\x00"   # frame_id: length incl. NUL, pad to 4
    body += struct.pack("<7f", -1.0, -0.5, 0.5, 0.0, 0.0, 0.25, 40.0)
    body += struct.pack("<I2f", 2, 1.5, 2.5)             # ranges
    body += struct.pack("<I", 0)                         # intensities: empty
    assert payload == b"\x00\x01\x00\x00" + body


# ------------------------------------------------------------------ sanitising
def test_sanitising_rules():
    ranges = [float("inf"), float("nan"), -1.0, 60.0, 0.05, 0.1, 10.0, RMAX, float("-inf")]
    scan = decode_laserscan(encode_laserscan(ranges, 0.0, 0.1, 0.1, RMAX, 0.0))
    np.testing.assert_array_equal(scan.ranges_m, [RMAX, RMAX, RMAX, RMAX, RMAX, np.float32(0.1), 10.0, RMAX, RMAX])


def test_negative_range_min_reads_as_zero():
    scan = decode_laserscan(raw_bytes(ranges=[-0.5, 0.0, 2.0], range_min=-1.0))
    np.testing.assert_array_equal(scan.ranges_m, [RMAX, 0.0, 2.0])


# ------------------------------------------------------------------ refusals
@pytest.mark.parametrize("payload", [
    pytest.param(b"", id="empty"),
    pytest.param(b"\x00\x01\x00", id="short-header"),
    pytest.param(b"\x00\x01\x00\x00", id="header-only"),
    pytest.param(b"\x00\x00\x00\x00" + raw_bytes()[4:], id="cdr-big-endian"),
    pytest.param(b"\x00\x07\x00\x00" + raw_bytes()[4:], id="xcdr2"),
    pytest.param(b"\x01\x01\x00\x00" + raw_bytes()[4:], id="bad-encapsulation"),
    pytest.param(b"{\"ranges\": [1, 2]}", id="json"),
    pytest.param(raw_bytes() + b"\x00" * 4, id="trailing-bytes"),
    pytest.param(raw_bytes(frame_id="r") [:16] + b"\xff" + raw_bytes(frame_id="r")[17:], id="frame-id-not-utf8"),
    pytest.param(raw_bytes(ranges=[]), id="zero-beams"),
    pytest.param(raw_bytes(ranges=[float("nan")] * 360), id="every-beam-nan"),
    pytest.param(raw_bytes(angle_min=float("nan")), id="angle-min-nan"),
    pytest.param(raw_bytes(angle_min=float("inf")), id="angle-min-inf"),
    pytest.param(raw_bytes(angle_increment=float("nan")), id="increment-nan"),
    pytest.param(raw_bytes(angle_increment=float("-inf")), id="increment-inf"),
    pytest.param(raw_bytes(angle_increment=0.0), id="increment-zero-multi-beam"),
    pytest.param(raw_bytes(range_max=float("inf")), id="range-max-inf"),
    pytest.param(raw_bytes(range_max=float("nan")), id="range-max-nan"),
    pytest.param(raw_bytes(range_max=0.0), id="range-max-zero"),
    pytest.param(raw_bytes(range_max=-5.0), id="range-max-negative"),
    pytest.param(raw_bytes(range_min=float("nan")), id="range-min-nan"),
    pytest.param(raw_bytes(range_min=60.0), id="range-min-above-max"),
    pytest.param(raw_bytes(angle_min=7.0), id="angle-min-beyond-2pi"),
    pytest.param(raw_bytes(angle_min=-6.3), id="angle-min-below-minus-2pi"),
    pytest.param(raw_bytes(ranges=[1.0] * 400, angle_increment=2 * math.pi / 360), id="span-over-2pi"),
    pytest.param(raw_bytes(ranges=[1.0] * 4, angle_increment=-3.5), id="span-over-2pi-negative"),
    pytest.param(raw_bytes(ranges=[1.0] * 2, angle_increment=6.5), id="increment-beyond-2pi"),
    pytest.param(raw_bytes(intensities=[1.0, 2.0]), id="intensities-mismatch"),
    pytest.param(raw_bytes(sec=-1), id="stamp-negative"),
    pytest.param(raw_bytes(nanosec=1_000_000_000), id="nanosec-overflow"),
])
def test_malformed(payload):
    with pytest.raises(MalformedScan):
        decode_laserscan(payload)


def test_malformed_is_value_error_and_non_bytes_refused():
    assert issubclass(MalformedScan, ValueError)
    for bad in (None, 3.5, object()):
        with pytest.raises(MalformedScan):
            decode_laserscan(bad)


def test_span_limits_accepted():
    decode_laserscan(raw_bytes(ranges=[1.0] * 360, angle_min=-math.pi, angle_increment=2 * math.pi / 360))
    decode_laserscan(raw_bytes(ranges=[1.0] * 362, angle_increment=2 * math.pi / 360 * 0.9999))  # 2π + one step
    decode_laserscan(raw_bytes(ranges=[1.0], angle_min=-2 * math.pi + 1e-3))
    decode_laserscan(raw_bytes() + b"\x00\x00\x00")  # up to 3 bytes of CDR end padding


def test_memoryview_payload_accepted():
    assert decode_laserscan(memoryview(raw_bytes())).n_beams == 3


def test_encode_refuses_invalid_input():
    with pytest.raises(ValueError):
        encode_laserscan([], 0.0, 0.1, 0.0, RMAX, 0.0)
    with pytest.raises(ValueError):
        encode_laserscan([1.0, 2.0], 0.0, 0.1, 0.0, RMAX, 0.0, intensities=[1.0])
    for stamp in (-0.1, float("nan"), float("inf"), 2.0**31):
        with pytest.raises(ValueError):
            encode_laserscan([1.0], 0.0, 0.1, 0.0, RMAX, stamp)


# --------------------------------------------------------------- robustness
@pytest.mark.parametrize("intensities", [None, [float(i) for i in range(5)]])
def test_every_truncation_is_malformed(intensities):
    payload = encode_laserscan([1.0, 2.0, 3.0, 4.0, 5.0], 0.0, 0.1, 0.0, RMAX, 5.0, frame_id="radar_link",
                               intensities=intensities)
    decode_laserscan(payload)
    for n in range(len(payload)):
        with pytest.raises(MalformedScan):
            decode_laserscan(payload[:n])


def _decodes_or_refuses(data: bytes) -> None:
    try:
        scan = decode_laserscan(data)
    except MalformedScan:
        return
    assert isinstance(scan, Scan)
    assert scan.n_beams >= 1
    assert np.all(np.isfinite(scan.angles_rad))
    assert np.all((scan.ranges_m >= 0) & (scan.ranges_m <= scan.range_max_m))
    assert scan.stamp_s >= 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_random_bytes(data):
    _decodes_or_refuses(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_random_bytes_behind_valid_header(data):
    _decodes_or_refuses(CDR_LE_HEADER + data)


_VALID = encode_laserscan(np.linspace(1.0, 40.0, 12), -1.0, 0.1, 0.0, RMAX, 9.5, intensities=np.arange(12.0))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(_VALID) - 1), st.integers(0, 255)), min_size=1, max_size=6))
def test_corrupted_valid_payload(edits):
    data = bytearray(_VALID)
    for i, b in edits:
        data[i] = b
    _decodes_or_refuses(bytes(data))
