"""Radar target tracking: successive scans' detections into tracks with course, speed, CPA, TCPA.

What a marine radar's ARPA gives the watch-keeper, for our 10 m LaserScan. One constant-velocity
Kalman filter per target (:mod:`runtime.tracking.kalman`); known buoys are fixed targets
(:mod:`runtime.tracking.detections`) and never start a vessel track.

======================  ==================================================================
rule                    what the tracker does
======================  ==================================================================
scan time               a scan whose stamp does not advance (a frozen driver re-sending its
                        last scan) is not used; between scans tracks are predicted
association             each vessel detection to the predicted track nearest in Mahalanobis
                        distance within the gate (χ² ``gate_chi2``, or ``gate_min_m``),
                        nearest pairs first; the rest start tentative tracks
confirmation            ``confirm_hits`` updates in the last ``confirm_window`` scans
                        (clutter seldom repeats at one place)
loss: tentative         ``tentative_misses`` scans in a row without an update
buoy shadow             a slow track centred within ``buoy_shadow_m`` of a known buoy is
                        the buoy seen off its place: never reported as a vessel
loss: confirmed         no update for ``coast_s`` while predicted inside the radar's cover;
                        ``out_of_cover_coast_s`` once predicted beyond it (a target that
                        leaves the 10 m disc keeps its track a while); or a position
                        uncertainty above ``max_position_sigma_m``
implausible             a detection that would make a track faster than ``max_speed_mps``
                        is not associated with it
======================  ==================================================================
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from runtime.tracking import kalman as kf
from runtime.tracking.cpa import closest_point_of_approach
from runtime.tracking.detections import Detection

TENTATIVE, CONFIRMED, COASTING, BUOY = "tentative", "confirmed", "coasting", "buoy"
"""Track status: not yet confirmed; confirmed and updated by the last scan; confirmed but
not seen on the last scan; a known buoy (fixed)."""


@dataclass(frozen=True)
class TrackerConfig:
    position_sigma_m: float = 0.35
    """Standard deviation of a detection's centre (the chord-based centre of a 0.75 m hull)."""
    accel_sigma_mps2: float = 0.4
    """White-acceleration noise of the constant-velocity model (a vessel turning at 1 m/s)."""
    initial_speed_sigma_mps: float = 2.5
    gate_chi2: float = 13.8
    """χ² gate with 2 degrees of freedom (99.9 %)."""
    gate_min_m: float = 1.0
    """A detection this close to a track's prediction is always inside its gate."""
    confirm_hits: int = 3
    confirm_window: int = 4
    tentative_misses: int = 2
    coast_s: float = 2.0
    out_of_cover_coast_s: float = 15.0
    cover_margin_m: float = 1.0
    """A track predicted within this of the radar's maximum range counts as out of cover."""
    max_position_sigma_m: float = 4.0
    max_speed_mps: float = 8.0
    buoy_shadow_m: float = 2.5
    """A track slower than ``buoy_shadow_speed_mps`` whose centre stays within this of a known
    buoy's centre is that buoy's returns displaced (pose and scan out of step on a turning
    boat), not a vessel: it is not reported. So a vessel lying stopped against a buoy is not
    reported either; the keep-out's 2.8 m pass of the buoy's centre does not keep the boat off it."""
    buoy_shadow_speed_mps: float = 0.3


@dataclass(frozen=True)
class TargetTrack:
    """One tracked target as the decide unit and the operator see it, at one time."""

    track_id: str
    status: str
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    range_m: float
    bearing_rad: float
    """World ENU bearing from the own ship."""
    cpa_m: float
    """Closest point of approach to the own ship on present courses (centres)."""
    tcpa_s: float
    """Time to it; negative: past (opening)."""
    age_s: float
    since_update_s: float
    position_sigma_m: float
    buoy_index: int | None = None
    velocity_sigma_mps: float = 0.0
    """Standard deviation of the velocity estimate (the larger axis): large on a young track."""

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_mps, self.vy_mps)

    @property
    def course_rad(self) -> float:
        return math.atan2(self.vy_mps, self.vx_mps)

    @property
    def is_vessel(self) -> bool:
        return self.buoy_index is None

    @property
    def confirmed(self) -> bool:
        return self.status in (CONFIRMED, COASTING)

    def as_dict(self) -> dict:
        d = asdict(self)
        d.update(speed_mps=self.speed_mps, course_rad=self.course_rad)
        return {k: (round(v, 3) if isinstance(v, float) and math.isfinite(v) else v) for k, v in d.items()}


@dataclass
class _Track:
    number: int
    x: np.ndarray
    p: np.ndarray
    t_s: float
    first_s: float
    last_update_s: float
    hits: deque = field(default_factory=deque)
    misses: int = 0
    confirmed: bool = False


def relative_cpa(x_m: float, y_m: float, vx_mps: float, vy_mps: float, own) -> tuple[float, float]:
    """CPA and TCPA of a target against the own ship ``own`` = (x, y, vx, vy)."""
    ox, oy, ovx, ovy = own
    return closest_point_of_approach((x_m - ox, y_m - oy), (vx_mps - ovx, vy_mps - ovy))


class Tracker:
    """Tracks from scans; :meth:`update` with each new scan's detections, :meth:`tracks` any time."""

    def __init__(self, config: TrackerConfig | None = None, buoy_ids=(), buoy_xy=()):
        self.cfg = config or TrackerConfig()
        self.buoy_ids = tuple(buoy_ids)
        self.buoy_xy = np.asarray(buoy_xy, dtype=float).reshape(-1, 2)
        self._tracks: list[_Track] = []
        self._buoys: dict[int, tuple[Detection, float]] = {}
        self._next = 1
        self.last_scan_s = -math.inf
        self.confirmed_total = 0
        """Vessel tracks confirmed since the start (a figure for the benchmark)."""

    # ------------------------------------------------------------------ scans
    def update(self, t_s: float, detections: list[Detection], own_xy, range_max_m: float) -> bool:
        """Use one scan stamped ``t_s``; False (nothing done) when its stamp does not advance."""
        if not t_s > self.last_scan_s:
            return False
        self.last_scan_s = t_s
        c = self.cfg
        for tr in self._tracks:
            tr.x, tr.p = kf.predict(tr.x, tr.p, t_s - tr.t_s, c.accel_sigma_mps2)
            tr.t_s = t_s
        vessels = [d for d in detections if d.buoy_index is None]
        for d in detections:
            if d.buoy_index is not None:
                self._buoys[d.buoy_index] = (d, t_s)
        used_tracks, used_dets = self._associate(vessels)
        for i, tr in enumerate(self._tracks):
            hit = i in used_tracks
            tr.hits.append(hit)
            while len(tr.hits) > c.confirm_window:
                tr.hits.popleft()
            if hit:
                d = vessels[used_tracks[i]]
                tr.x, tr.p = kf.update(tr.x, tr.p, (d.x_m, d.y_m), c.position_sigma_m)
                tr.last_update_s, tr.misses = t_s, 0
                if not tr.confirmed and sum(tr.hits) >= c.confirm_hits:
                    tr.confirmed = True
                    self.confirmed_total += 1
            else:
                tr.misses += 1
        self._tracks = [tr for tr in self._tracks if self._keep(tr, t_s, own_xy, range_max_m)]
        for j, d in enumerate(vessels):
            if j not in used_dets:
                x, p = kf.initial((d.x_m, d.y_m), c.position_sigma_m, c.initial_speed_sigma_mps)
                self._tracks.append(_Track(self._next, x, p, t_s, t_s, t_s, deque([True])))
                self._next += 1
        return True

    def _associate(self, vessels: list[Detection]) -> tuple[dict[int, int], set[int]]:
        c = self.cfg
        pairs = []
        for i, tr in enumerate(self._tracks):
            for j, d in enumerate(vessels):
                z = (d.x_m, d.y_m)
                d2 = kf.mahalanobis2(tr.x, tr.p, z, c.position_sigma_m)
                dist = math.dist(z, tr.x[:2])
                if d2 > c.gate_chi2 and dist > c.gate_min_m:
                    continue
                dt = tr.t_s - tr.last_update_s
                if tr.confirmed and dt > 0 and dist / dt > c.max_speed_mps + float(np.hypot(*tr.x[2:])):
                    continue
                pairs.append((d2, i, j))
        used_tracks, used_dets = {}, set()
        for _d2, i, j in sorted(pairs):
            if i not in used_tracks and j not in used_dets:
                used_tracks[i] = j
                used_dets.add(j)
        return used_tracks, used_dets

    def _buoy_shadow(self, tr: _Track) -> bool:
        if self.buoy_xy.size == 0 or float(np.hypot(*tr.x[2:])) >= self.cfg.buoy_shadow_speed_mps:
            return False
        return float(np.min(np.hypot(*(self.buoy_xy - tr.x[:2]).T))) <= self.cfg.buoy_shadow_m

    def _keep(self, tr: _Track, t_s: float, own_xy, range_max_m: float) -> bool:
        c = self.cfg
        if not tr.confirmed:
            return tr.misses < c.tentative_misses
        if math.sqrt(max(tr.p[0, 0], tr.p[1, 1])) > c.max_position_sigma_m:
            return False
        out_of_cover = math.dist(tr.x[:2], own_xy) >= range_max_m - c.cover_margin_m
        return t_s - tr.last_update_s <= (c.out_of_cover_coast_s if out_of_cover else c.coast_s)

    # ------------------------------------------------------------------ output
    def tracks(self, t_s: float, own, include_tentative: bool = False) -> list[TargetTrack]:
        """Every track predicted to ``t_s`` (not stored), with CPA and TCPA against the own ship
        ``own`` = (x, y, vx, vy); known buoys seen in the last ``coast_s`` as fixed targets."""
        out = []
        ox, oy = own[0], own[1]
        for tr in self._tracks:
            if not (tr.confirmed or include_tentative) or (tr.confirmed and self._buoy_shadow(tr)):
                continue
            x, p = kf.predict(tr.x, tr.p, max(0.0, t_s - tr.t_s), self.cfg.accel_sigma_mps2)
            status = (COASTING if tr.last_update_s < self.last_scan_s else CONFIRMED) if tr.confirmed else TENTATIVE
            out.append(self._target(f"T{tr.number}", status, x, t_s - tr.first_s, t_s - tr.last_update_s,
                                    math.sqrt(max(p[0, 0], p[1, 1])), own, None, math.sqrt(max(p[2, 2], p[3, 3]))))
        for k, (d, seen_s) in sorted(self._buoys.items()):
            if t_s - seen_s <= self.cfg.coast_s:
                name = self.buoy_ids[k] if k < len(self.buoy_ids) else f"buoy {k + 1}"
                out.append(self._target(name, BUOY, np.array([d.x_m, d.y_m, 0.0, 0.0]), 0.0, t_s - seen_s, 0.0,
                                        own, k))
        out.sort(key=lambda t: math.hypot(t.x_m - ox, t.y_m - oy))
        return out

    @staticmethod
    def _target(track_id, status, x, age_s, since_s, sigma_m, own, buoy_index, velocity_sigma_mps=0.0) -> TargetTrack:
        rng = math.hypot(x[0] - own[0], x[1] - own[1])
        bearing = math.atan2(x[1] - own[1], x[0] - own[0])
        cpa, tcpa = relative_cpa(float(x[0]), float(x[1]), float(x[2]), float(x[3]), own)
        return TargetTrack(track_id, status, float(x[0]), float(x[1]), float(x[2]), float(x[3]), rng, bearing,
                           cpa, tcpa, age_s, since_s, sigma_m, buoy_index, velocity_sigma_mps)
