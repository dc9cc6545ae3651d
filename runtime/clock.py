"""The vehicle's clock seen from this computer: how fast it runs against the wall clock (a
sped-up simulation runs faster), so that waits and ages measured in wall seconds convert
to vehicle seconds."""

from __future__ import annotations

from collections import deque


class ClockRate:
    """Vehicle-clock seconds per wall second, from recent (wall, vehicle) pairs (1.0 until known)."""

    def __init__(self, window_s: float = 3.0):
        self.samples: deque[tuple[float, float]] = deque()
        self.window_s = window_s

    def add(self, wall_s: float, vehicle_s: float) -> None:
        if self.samples and vehicle_s < self.samples[-1][1] - 1.0:
            self.samples.clear()  # vehicle rebooted
        elif self.samples and vehicle_s <= self.samples[-1][1]:
            return                # a late packet: the clock did not go back
        self.samples.append((wall_s, vehicle_s))
        while len(self.samples) > 2 and wall_s - self.samples[0][0] > self.window_s:
            self.samples.popleft()

    @property
    def rate(self) -> float:
        if len(self.samples) < 2 or self.samples[-1][0] - self.samples[0][0] < 0.5:
            return 1.0
        (w0, v0), (w1, v1) = self.samples[0], self.samples[-1]
        return max((v1 - v0) / (w1 - w0), 1e-3)


def utc_text(unix_s: float | None = None) -> str:
    """UTC as ISO 8601 to the millisecond with a ``Z`` (``2026-12-24T04:30:12.345Z``): the stamp of
    every log record beside its vehicle-clock ``t``; now when ``unix_s`` is None."""
    from datetime import datetime, timezone
    when = datetime.now(timezone.utc) if unix_s is None else datetime.fromtimestamp(unix_s, timezone.utc)
    return when.isoformat(timespec="milliseconds")[:-6] + "Z"
