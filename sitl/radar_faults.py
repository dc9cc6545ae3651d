"""Radar fault modes for the world simulator (``usv-sim-world --radar-faults ...``).

A small state machine between the ray-caster and the publisher. Each due scan goes in
with its vehicle-time stamp; zero or one LaserScan payloads come out:

==================  =========================================================================
fault               effect
==================  =========================================================================
``dropout=P``       each scan is lost with probability P
``freeze=P+D``      with probability P per scan the driver hangs for D s: the last payload is
                    re-sent unchanged (its old stamp too) at the scan rate
``nan=P+D``         with probability P per scan a burst of D s of scans whose every beam is NaN
``spurious=P+D``    with probability P per scan a burst of D s in which 5 % of the beams carry
                    a random false return U(0.5 m, range)
``clutter=N``       sea clutter: on every scan a Poisson(N) number of spots, each 3–6 adjacent
                    beams returning at one random range U(1 m, range − 0.5 m) (± 2 cm): each
                    looks like a small object to the tracker, and none persists
``beams=T+N``       from vehicle time T on (seconds after the world started) the scan has N
                    beams over 360° instead of the scenario's count
``seed=S``          seed of the fault draws (default 0)
==================  =========================================================================

Bursts do not overlap: a new one can start only after the current one ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class RadarFaults:
    dropout: float = 0.0
    freeze: tuple[float, float] = (0.0, 0.0)
    nan: tuple[float, float] = (0.0, 0.0)
    spurious: tuple[float, float] = (0.0, 0.0)
    clutter: float = 0.0
    beams: tuple[float, int] | None = None
    seed: int = 0

    @classmethod
    def parse(cls, text: str) -> "RadarFaults":
        f = cls()
        for item in filter(None, (t.strip() for t in text.split(","))):
            key, sep, value = item.partition("=")
            key = key.strip().lower()
            try:
                if not sep:
                    raise KeyError
                if key == "dropout":
                    f.dropout = _probability(value)
                elif key in ("freeze", "nan", "spurious"):
                    p, plus, d = value.partition("+")
                    duration = float(d) if plus else 1.0
                    if not (math.isfinite(duration) and duration > 0):
                        raise ValueError
                    setattr(f, key, (_probability(p), duration))
                elif key == "clutter":
                    f.clutter = float(value)
                    if not (math.isfinite(f.clutter) and f.clutter >= 0):
                        raise ValueError
                elif key == "beams":
                    t, plus, n = value.partition("+")
                    if not plus or not float(t) >= 0 or int(n) < 1:
                        raise ValueError
                    f.beams = (float(t), int(n))
                elif key == "seed":
                    f.seed = int(value)
                else:
                    raise KeyError
            except KeyError:
                raise ValueError(f"radar fault {item!r}: expected KEY=VALUE with KEY one of "
                                 "dropout, freeze, nan, spurious, clutter, beams, seed") from None
            except ValueError:
                expect = {"dropout": "a probability in [0, 1]", "beams": "T+N (seconds ≥ 0, beams ≥ 1)",
                          "clutter": "a mean number of spots per scan ≥ 0",
                          "seed": "an integer"}.get(key, "P+D (a probability and a positive duration in s)")
                raise ValueError(f"radar fault {item!r}: {key} expects {expect}") from None
        return f

    @property
    def any(self) -> bool:
        return bool(self.dropout or self.freeze[0] or self.nan[0] or self.spurious[0] or self.clutter or self.beams)

    def describe(self) -> str:
        parts = [f"dropout {self.dropout:.0%}"] if self.dropout else []
        for name in ("freeze", "nan", "spurious"):
            p, d = getattr(self, name)
            if p:
                parts.append(f"{name} bursts p={p:g} of {d:g} s")
        if self.clutter:
            parts.append(f"sea clutter {self.clutter:g} spots per scan")
        if self.beams:
            parts.append(f"{self.beams[1]} beams from t+{self.beams[0]:g} s")
        return ", ".join(parts) or "no radar faults"


def _probability(text: str) -> float:
    p = float(text)
    if not 0.0 <= p <= 1.0:
        raise ValueError
    return p


class RadarFaultModel:
    """Applies :class:`RadarFaults` scan by scan; counts what it did in :attr:`counts`."""

    def __init__(self, faults: RadarFaults, range_max_m: float):
        self.faults = faults
        self.range_max_m = range_max_m
        self.rng = np.random.default_rng(faults.seed)
        self.burst: str | None = None
        self.burst_until_s = -math.inf
        self.last_payload: bytes | None = None
        self.counts = {"scans": 0, "dropped": 0, "frozen": 0, "nan": 0, "spurious": 0, "bursts": 0,
                       "clutter_spots": 0}

    def beam_count(self, t_since_start_s: float, default: int) -> int:
        b = self.faults.beams
        return b[1] if b is not None and t_since_start_s >= b[0] else default

    def _maybe_start_burst(self, t_s: float) -> None:
        if self.burst is not None and t_s < self.burst_until_s:
            return
        self.burst = None
        for name in ("freeze", "nan", "spurious"):
            p, duration = getattr(self.faults, name)
            if p and self.rng.random() < p:
                if name == "freeze" and self.last_payload is None:
                    continue
                self.burst, self.burst_until_s = name, t_s + duration
                self.counts["bursts"] += 1
                return

    def apply(self, t_s: float, ranges_m: np.ndarray, encode) -> bytes | None:
        """The payload to publish for the scan due at ``t_s`` (``encode(ranges, stamp)`` makes one),
        or None when the scan is lost."""
        self.counts["scans"] += 1
        self._maybe_start_burst(t_s)
        if self.burst == "freeze":
            self.counts["frozen"] += 1
            return self.last_payload
        if self.faults.dropout and self.rng.random() < self.faults.dropout:
            self.counts["dropped"] += 1
            return None
        ranges = np.array(ranges_m, dtype=float)
        if self.burst == "nan":
            self.counts["nan"] += 1
            ranges[:] = np.nan
        elif self.burst == "spurious":
            self.counts["spurious"] += 1
            k = max(1, int(round(0.05 * ranges.size)))
            beams = self.rng.choice(ranges.size, size=min(k, ranges.size), replace=False)
            ranges[beams] = np.minimum(ranges[beams], self.rng.uniform(0.5, self.range_max_m, size=beams.size))
        if self.faults.clutter:
            self._sea_clutter(ranges)
        payload = encode(ranges, t_s)
        self.last_payload = payload
        return payload

    def _sea_clutter(self, ranges: np.ndarray) -> None:
        """Spots of 3–6 adjacent beams at one random range each (``clutter=N``), in place."""
        for _ in range(self.rng.poisson(self.faults.clutter)):
            width = int(self.rng.integers(3, 7))
            beams = (int(self.rng.integers(ranges.size)) + np.arange(width)) % ranges.size
            spot_m = self.rng.uniform(1.0, self.range_max_m - 0.5) + self.rng.normal(0.0, 0.02, width)
            ranges[beams] = np.minimum(ranges[beams], spot_m)
            self.counts["clutter_spots"] += 1


def main(argv=None) -> int:
    """``python -m sitl.radar_faults --check SPEC``: parse a spec, print what it means (exit 2 if bad)."""
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--check"]:
        argv = argv[1:]
    spec = argv[0] if argv else ""
    try:
        print(RadarFaults.parse(spec).describe())
        return 0
    except ValueError as e:
        print(f"--radar-faults: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
