"""Radar stamps on the mission clock: which clock a LaserScan's ``header.stamp`` is on, and
where that puts the scan in the runtime's time (docs/interfaces.md, "Which clock").

Pure: no sockets, no clocks read here. :class:`RadarClock` is fed, per scan, its stamp, its
arrival on the mission clock and the tick's time, and returns the scan's time and the
*relation* used, tried in this order:

``vehicle clock``
    a stamp between :data:`VEHICLE_WINDOW_S` before and :data:`AHEAD_S` after the vehicle
    clock's present value is on the vehicle clock (``time_boot_ms`` in seconds: the world
    simulator; a driver fed the autopilot's time). Unix stamps (~1.7e9 s) never fall in it.
``SYSTEM_TIME``
    a Unix stamp, once the vehicle knows Unix time: ArduPilot's SYSTEM_TIME carries
    ``time_unix_usec`` (its RTC, from GPS; 0 until it has one, ``GCS_MAVLINK::send_system_time``)
    and ``time_boot_ms`` taken at the same instant, so vehicle time = stamp − (unix − boot).
    Used only when it agrees with the arrival: not after the tick by more than
    :data:`AHEAD_S`, not before the arrival by more than :data:`MAX_LAG_S`.
``estimated offset``
    otherwise (no GPS time, a radar whose Unix clock is off, or a clock of its own): the
    stamp-to-arrival offset estimated from the scans themselves (:class:`StampOffset`).

Whatever the relation, a scan is never placed after the tick (its age is never negative).
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

VEHICLE = "vehicle clock"
SYSTEM_TIME = "SYSTEM_TIME"
ESTIMATED = "estimated offset"
RELATIONS = (VEHICLE, SYSTEM_TIME, ESTIMATED)

VEHICLE_WINDOW_S = 30.0
AHEAD_S = 1.0
"""How far after the tick a stamp may fall (the runtime's view of the vehicle clock lags the
vehicle by the telemetry's link delay); such a scan is placed at the tick."""
MAX_LAG_S = 1.0
"""A SYSTEM_TIME-mapped stamp more than this before its arrival disagrees (a radar Unix clock
that is off, or a transport that late): the estimate is used instead."""

WINDOW_S = 60.0
"""Arrival seconds of scans the offset estimate keeps."""
MIN_SPACING_S = 0.1
"""Scans closer than this (stamp seconds) share one sample, the one with the smaller offset
(at most 600 samples in the window, whatever the scan rate)."""
MIN_SKEW_SPAN_S = 4.0
"""Stamp seconds the window must span before a drift rate is estimated (0 until then)."""
MAX_SKEW = 0.02
"""Largest drift rate believed, s/s (20 ms/s; a crystal oscillator is within 1e-4)."""
JUMP_S = 1.0
"""A scan whose offset differs from the estimate by more than this restarts it (a radar clock
that was reset or stepped)."""


def unix_at_boot_s(time_unix_usec: int | None, time_boot_ms: int | None, boot_s: float | None) -> float | None:
    """Unix time at the vehicle clock's zero from SYSTEM_TIME, or None: no SYSTEM_TIME yet, no
    Unix time on the vehicle (``time_unix_usec`` 0: ArduPilot has no GPS time yet), or a
    SYSTEM_TIME from before an autopilot restart (its ``time_boot_ms`` is ahead of the vehicle
    clock ``boot_s`` by more than a second)."""
    if not time_unix_usec or time_boot_ms is None:
        return None
    if boot_s is not None and time_boot_ms / 1e3 > boot_s + 1.0:
        return None
    return time_unix_usec / 1e6 - time_boot_ms / 1e3


class StampOffset:
    """arrival − stamp, the transport delay minus the radar clock's error, as a lower envelope.

    Each scan gives ``o = arrival − stamp``. Over :data:`WINDOW_S` the smallest ``o`` is the
    fastest transport plus the clock offset; a drifting clock tilts that envelope, whose slope
    ``b`` is fitted once the window spans :data:`MIN_SKEW_SPAN_S` (:meth:`_fit_skew`). The
    estimate for a stamp ``s`` is ``min_i(o_i + b (s − s_i))``. A scan's own ``o`` is in the
    window (or a smaller one within :data:`MIN_SPACING_S`), so ``stamp + offset`` is never
    after that scan's arrival by more than ``MAX_SKEW·MIN_SPACING_S`` (2 ms;
    :class:`RadarClock` clamps it to the arrival).

    Error: with d_w the fastest transport delay in the window, ``stamp + offset`` is the
    capture time + d_w to within ``|b̂ − b|·W`` (W = :data:`WINDOW_S`, b̂ − b the error of the
    fitted drift rate). Measured (``tests/test_clocks.py``): a radar clock drifting 5 ms/s for
    10 min, scans at 10 Hz, delays 20–70 ms: within 5 ms of capture + 20 ms once the window
    has filled (the first 60 s), within the delay spread + 25 ms before.

    A stamp that goes back, or an offset more than :data:`JUMP_S` from the estimate (a radar
    clock reset or stepped), restarts the window (``resets``).
    """

    def __init__(self, window_s: float = WINDOW_S, jump_s: float = JUMP_S):
        self.window_s, self.jump_s = float(window_s), float(jump_s)
        self.samples: deque[tuple[float, float]] = deque()   # (stamp, arrival − stamp)
        self._newest_arrival = -math.inf
        self._last_stamp: float | None = None
        self._skew = 0.0
        self.resets = 0

    def add(self, stamp_s: float, arrival_s: float) -> None:
        """One scan (a repeated stamp is ignored: the same scan read again)."""
        stamp_s, arrival_s = float(stamp_s), float(arrival_s)
        if not (math.isfinite(stamp_s) and math.isfinite(arrival_s)):
            return
        o = arrival_s - stamp_s
        if self.samples:
            if stamp_s == self._last_stamp:
                return
            if stamp_s < self._last_stamp or abs(o - self.offset(stamp_s)) > self.jump_s:
                self.samples.clear()
                self.resets += 1
        self._last_stamp = stamp_s
        if self.samples and stamp_s - self.samples[-1][0] < MIN_SPACING_S:
            if o < self.samples[-1][1]:
                self.samples[-1] = (stamp_s, o)
        else:
            self.samples.append((stamp_s, o))
        self._newest_arrival = max(self._newest_arrival, arrival_s)
        while len(self.samples) > 1 and self.samples[0][0] + self.samples[0][1] < self._newest_arrival - self.window_s:
            self.samples.popleft()
        self._skew = self._fit_skew()

    @property
    def skew(self) -> float:
        """d(arrival − stamp)/d(stamp) of the lower envelope (−drift rate of the radar clock), clamped."""
        return self._skew

    def _fit_skew(self) -> float:
        """The slope of the line below every sample that is closest to them all (the linear
        programme of Moon, Skelly & Towsley, "Estimation and removal of clock skew from network
        delay measurements", INFOCOM 1999): the lower convex hull's edge over the mean stamp."""
        pts = self.samples
        if len(pts) < 3 or pts[-1][0] - pts[0][0] < MIN_SKEW_SPAN_S:
            return 0.0
        hull: list[tuple[float, float]] = []
        for p in pts:
            while len(hull) >= 2 and ((hull[-1][0] - hull[-2][0]) * (p[1] - hull[-2][1])
                                      - (hull[-1][1] - hull[-2][1]) * (p[0] - hull[-2][0])) <= 0:
                hull.pop()
            hull.append(p)
        mean_s = sum(p[0] for p in pts) / len(pts)
        for a, b in zip(hull, hull[1:]):
            if b[0] >= mean_s:
                return max(-MAX_SKEW, min(MAX_SKEW, (b[1] - a[1]) / (b[0] - a[0])))
        return 0.0

    def offset(self, stamp_s: float) -> float | None:
        """arrival − stamp expected for a scan stamped ``stamp_s`` at the fastest transport; None before any scan."""
        if not self.samples:
            return None
        b = self._skew
        return min(o + b * (stamp_s - s) for s, o in self.samples)

    def place(self, stamp_s: float) -> float | None:
        """The stamp on the arrival clock (``stamp + offset``), or None before any scan."""
        off = self.offset(stamp_s)
        return None if off is None else stamp_s + off


class Placed(NamedTuple):
    t_s: float
    """The scan's time on the mission clock."""
    relation: str
    """One of :data:`RELATIONS`."""
    changed: bool
    """The relation differs from the previous scan's (log it)."""


class RadarClock:
    """Places each scan on the mission clock (module docstring); keeps the offset estimate."""

    def __init__(self, window_s: float = WINDOW_S):
        self.offset = StampOffset(window_s)
        self.relation: str | None = None

    def place(self, stamp_s: float, arrival_s: float, now_s: float, vt_offset_s: float = 0.0,
              unix_at_boot: float | None = None) -> Placed:
        """``stamp_s`` (the scan's header stamp), ``arrival_s`` (its arrival, mission clock),
        ``now_s`` (the tick, mission clock), ``vt_offset_s`` (mission − vehicle clock) and
        ``unix_at_boot`` (:func:`unix_at_boot_s`, or None)."""
        self.offset.add(stamp_s, arrival_s)
        on_vehicle = stamp_s + vt_offset_s
        if -AHEAD_S < now_s - on_vehicle < VEHICLE_WINDOW_S:
            t, rel = min(on_vehicle, now_s), VEHICLE
        else:
            t, rel = None, ESTIMATED
            if unix_at_boot is not None:
                mapped = stamp_s - unix_at_boot + vt_offset_s
                if arrival_s - MAX_LAG_S <= mapped <= now_s + AHEAD_S:
                    t, rel = min(mapped, now_s), SYSTEM_TIME
            if t is None:
                est = self.offset.place(stamp_s)
                t = min(arrival_s if est is None else est, arrival_s, now_s)
        changed, self.relation = rel != self.relation, rel
        return Placed(t, rel, changed)
