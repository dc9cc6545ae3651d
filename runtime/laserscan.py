"""ROS 2 ``sensor_msgs/msg/LaserScan`` ↔ bytes: the project's one implementation.

The wire format of docs/interfaces.md "Radar scans over Zenoh": the message serialised as CDR,
little-endian, with the 4-byte encapsulation header ``00 01 00 00`` (what rmw_zenoh and
zenoh-bridge-ros2dds carry). Serialisation goes through rosbags' typestore
(``Stores.ROS2_HUMBLE``); there is no hand-written struct packing here. The world simulator
publishes with :func:`encode_laserscan`, the runtime decodes with :func:`decode_laserscan`.

Decoding (:func:`decode_laserscan`) returns a :class:`Scan`:

- ``stamp_s = header.stamp.sec + header.stamp.nanosec · 1e-9`` (the time of the scan, on
  whatever clock the publisher stamps with: the simulation clock for the simulator). As a
  float64 it resolves ~0.2 µs at Unix-epoch magnitudes, ample for ordering scans. Encoding
  splits ``stamp_s`` into ``sec = floor``, ``nanosec = round(fraction·1e9)`` (carried into
  ``sec`` at 1e9).
- Beam ``i`` has the body angle ``angle_min + i·angle_increment`` (CCW from the bow,
  REP-103), computed in float64 and *not* wrapped; ``angle_max`` is ignored (drivers round
  it inconsistently; the beam count and the increment define the beams). A negative
  increment (a clockwise scan) is accepted.
- Ranges are sanitised by :func:`runtime.radar_image.sanitize_ranges` (the project's one
  no-return rule): inf, NaN, negative, below ``range_min`` or above ``range_max`` become
  ``range_max`` (no return). A negative ``range_min`` is read as 0.
- Intensities are validated (empty, or one per beam) and carried as float64 or ``None``
  when empty; nothing in the runtime uses them.
- Arrays in a :class:`Scan` are read-only, so a Scan can be shared between threads.

A payload is refused with :class:`MalformedScan` (a ``ValueError``) when:

1. it is not bytes-like, or shorter than the 4-byte encapsulation header;
2. the encapsulation is not plain CDR little-endian (first two bytes ``00 01``): big-endian
   CDR ``00 00``, XCDR2 and anything else are refused (the contract is little-endian); the
   two option bytes are not checked (XTypes uses them for the padding count);
3. rosbags cannot deserialise it (truncated, a length prefix past the end, a frame_id that is
   not UTF-8) or more than 3 bytes follow the message (3 bytes of CDR end padding are
   tolerated, as rosbags does);
4. the stamp is negative (``sec < 0``) or ``nanosec ≥ 1e9`` (not a valid ``builtin_interfaces/Time``);
5. there are zero beams;
6. ``angle_min`` or ``angle_increment`` is not finite;
7. ``angle_increment == 0`` with more than one beam (all beams at one angle);
8. ``|angle_min| > 2π``, ``|angle_increment| > 2π`` with more than one beam (a single
   beam's increment is never used), or the beams span more than ``2π + |angle_increment|``
   (``(B − 1)·|angle_increment|``): not a physical scan;
9. ``range_max`` is not finite or ``≤ 0``;
10. ``range_min`` is NaN or ``> range_max`` (no beam could be a return);
11. intensities are neither empty nor one per beam;
12. every beam is NaN. REP 117 reads NaN as a failed measurement; one NaN beam is a beam with
    no return (the contract), but a scan with no valid beam at all is a radar fault, not a
    picture of an empty sea: dropped, so that the runtime's stale-radar rule takes over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rosbags.typesys import Stores, get_typestore

from runtime.radar_image import sanitize_ranges

LASERSCAN_TYPE = "sensor_msgs/msg/LaserScan"
CDR_LE_HEADER = b"\x00\x01\x00\x00"
"""The encapsulation header of every payload :func:`encode_laserscan` writes."""

_TWO_PI = 2.0 * math.pi
_INT32_MAX = 2**31 - 1

_TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_LaserScan = _TYPESTORE.types[LASERSCAN_TYPE]
_Header = _TYPESTORE.types["std_msgs/msg/Header"]
_Time = _TYPESTORE.types["builtin_interfaces/msg/Time"]


class MalformedScan(ValueError):
    """A payload that is not a usable LaserScan (see the module docstring for the rules)."""


@dataclass(frozen=True, eq=False)
class Scan:
    """One decoded, sanitised radar scan. Arrays are float64 and read-only."""

    stamp_s: float
    """header.stamp in seconds (sec + nanosec·1e-9)."""
    angles_rad: np.ndarray
    """(B,) body angles CCW from the bow: angle_min + i·angle_increment, not wrapped."""
    ranges_m: np.ndarray
    """(B,) ranges; no return (inf/NaN/out of [range_min, range_max]) reads range_max_m."""
    range_max_m: float
    frame_id: str
    intensities: np.ndarray | None = None
    """(B,) intensities as sent, or None when the message had none."""

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[0])


def _stamp_to_sec_nanosec(stamp_s: float) -> tuple[int, int]:
    stamp_s = float(stamp_s)
    if not math.isfinite(stamp_s) or stamp_s < 0.0:
        raise ValueError(f"stamp_s must be finite and >= 0, got {stamp_s}")
    sec = math.floor(stamp_s)
    nanosec = round((stamp_s - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    if sec > _INT32_MAX:
        raise ValueError(f"stamp_s {stamp_s} does not fit builtin_interfaces/Time (int32 seconds)")
    return int(sec), int(nanosec)


def encode_laserscan(ranges_m, angle_min_rad: float, angle_increment_rad: float, range_min_m: float,
                     range_max_m: float, stamp_s: float, frame_id: str = "radar", intensities=None) -> bytes:
    """Serialise a scan as a ROS 2 LaserScan, CDR little-endian with the encapsulation header.

    ``angle_max`` is written as ``angle_min + (B − 1)·angle_increment``; ``time_increment`` and
    ``scan_time`` as 0 (unknown). Ranges are written as given (float32: inf/NaN pass through, as
    ROS drivers send them). ``intensities=None`` writes an empty array. Raises ``ValueError`` for
    an empty scan, mismatched intensities or a stamp that is negative/non-finite.
    """
    ranges = np.ascontiguousarray(np.asarray(ranges_m, dtype=np.float32).reshape(-1))
    if ranges.shape[0] == 0:
        raise ValueError("a LaserScan needs at least one beam")
    if intensities is None:
        inten = np.zeros(0, dtype=np.float32)
    else:
        inten = np.ascontiguousarray(np.asarray(intensities, dtype=np.float32).reshape(-1))
        if inten.shape[0] not in (0, ranges.shape[0]):
            raise ValueError(f"{inten.shape[0]} intensities for {ranges.shape[0]} beams")
    sec, nanosec = _stamp_to_sec_nanosec(stamp_s)
    angle_min = float(angle_min_rad)
    increment = float(angle_increment_rad)
    msg = _LaserScan(
        header=_Header(stamp=_Time(sec=sec, nanosec=nanosec), frame_id=str(frame_id)),
        angle_min=angle_min,
        angle_max=angle_min + (ranges.shape[0] - 1) * increment,
        angle_increment=increment,
        time_increment=0.0,
        scan_time=0.0,
        range_min=float(range_min_m),
        range_max=float(range_max_m),
        ranges=ranges,
        intensities=inten,
    )
    return bytes(_TYPESTORE.serialize_cdr(msg, LASERSCAN_TYPE, little_endian=True))


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def decode_laserscan(payload) -> Scan:
    """Decode and sanitise one LaserScan payload; :class:`MalformedScan` for anything unusable."""
    try:
        raw = bytes(payload)
    except Exception as exc:  # not bytes-like
        raise MalformedScan(f"payload is not bytes-like: {type(payload).__name__}") from exc
    if len(raw) < 4:
        raise MalformedScan(f"payload of {len(raw)} bytes is shorter than the CDR encapsulation header")
    if raw[:2] != CDR_LE_HEADER[:2]:
        raise MalformedScan(f"encapsulation {raw[:2].hex()} is not CDR little-endian (0001)")
    try:
        msg = _TYPESTORE.deserialize_cdr(raw, LASERSCAN_TYPE)
    except Exception as exc:  # rosbags raises SerdeError; be defensive about anything else
        raise MalformedScan(f"not a LaserScan: {exc}") from exc

    stamp = msg.header.stamp
    if stamp.sec < 0 or stamp.nanosec >= 1_000_000_000:
        raise MalformedScan(f"invalid stamp sec={stamp.sec} nanosec={stamp.nanosec}")
    with np.errstate(invalid="ignore"):  # float32 signalling NaNs raise the FP flag on cast
        ranges = np.asarray(msg.ranges, dtype=np.float64).reshape(-1)
        inten = np.asarray(msg.intensities, dtype=np.float64).reshape(-1)
    n = ranges.shape[0]
    if n == 0:
        raise MalformedScan("zero beams")
    angle_min = float(msg.angle_min)
    increment = float(msg.angle_increment)
    if not (math.isfinite(angle_min) and math.isfinite(increment)):
        raise MalformedScan(f"non-finite angle_min={angle_min} or angle_increment={increment}")
    if increment == 0.0 and n > 1:
        raise MalformedScan(f"angle_increment 0 with {n} beams")
    if abs(angle_min) > _TWO_PI:
        raise MalformedScan(f"|angle_min| = {abs(angle_min)} > 2π")
    if n > 1 and abs(increment) > _TWO_PI:
        raise MalformedScan(f"|angle_increment| = {abs(increment)} > 2π")
    if (n - 1) * abs(increment) > _TWO_PI + abs(increment):
        raise MalformedScan(f"{n} beams at {increment} rad span more than 2π + one increment")
    range_max = float(msg.range_max)
    if not math.isfinite(range_max) or range_max <= 0.0:
        raise MalformedScan(f"range_max {range_max} is not finite and > 0")
    range_min = float(msg.range_min)
    if math.isnan(range_min) or range_min > range_max:
        raise MalformedScan(f"range_min {range_min} is NaN or above range_max {range_max}")
    if inten.shape[0] not in (0, n):
        raise MalformedScan(f"{inten.shape[0]} intensities for {n} beams")

    if np.isnan(ranges).all():
        raise MalformedScan(f"every one of the {n} beams is NaN (a failed scan)")

    angles = angle_min + np.arange(n, dtype=np.float64) * increment
    clean = sanitize_ranges(ranges, range_max, max(range_min, 0.0))
    return Scan(
        stamp_s=stamp.sec + stamp.nanosec * 1e-9,
        angles_rad=_readonly(angles),
        ranges_m=_readonly(np.array(clean, dtype=np.float64)),
        range_max_m=range_max,
        frame_id=msg.header.frame_id,
        intensities=_readonly(inten.copy()) if inten.shape[0] else None,
    )
