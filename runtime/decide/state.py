"""The decide unit's memory between ticks, in one place: mission progress, the departure and
re-approach manoeuvres, the mirrored-world flags and the avoidance manoeuvre."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from runtime import observations as ob
from runtime.decide.plan import CIRCLE, DONE, HOME, MissionPlan
from runtime.radar_image import RadarImageEncoder
from runtime.tracking import Tracker


@dataclass
class DecideState:
    encoder: RadarImageEncoder
    phase: str = CIRCLE
    buoy_index: int = 0
    orbit: ob.OrbitProgress = field(default_factory=ob.OrbitProgress)
    """θ_total of the buoy being inspected (eq. 11)."""
    entering: bool = True
    """Flying to the orbit's tangent entry (a buoy that asks for a sense) before circling."""
    # ---- re-approach
    reapproach_xy: np.ndarray | None = None
    """Where the goal policy flies before the circle policy tries this buoy again."""
    reapproaches: int = 0
    off_band_rad: float = 0.0
    off_band_bearing: float | None = None
    # ---- departure from an inspected buoy
    departing: int | None = None
    """Index of the buoy just inspected while the boat goes on round its orbit, because the
    next target lies beyond it; None otherwise."""
    departing_sign: float = 1.0
    """+1: the sense just flown round it is the circle policy's own; −1 mirrored."""
    departing_rad: float = 0.0
    departing_bearing: float | None = None
    last_inspected: int | None = None
    """The buoy inspected last, while the boat is still near it."""
    # ---- the circle policy's mirrored world (a requested orbit sense)
    mirrored: bool = False
    mirror_flips: int = 0
    preferred_sense: str | None = None
    """The sense the unmirrored circle policy flies: known from its evaluation, or once seen."""
    # ---- standing off an orbit that traffic crosses (runtime.decide.stand_off)
    stand_off_xy: np.ndarray | None = None
    """Where the boat waits while a tracked vessel crosses the orbit; None: not standing off."""
    stand_off_clear_since: float | None = None
    stand_offs: int = 0
    # ---- avoidance (§3.4)
    avoiding: bool = False
    reference: tuple[float, float, float] = (0.0, 0.0, math.pi / 2)
    """(x_ref, y_ref, θ_ref) locked when the manoeuvre started."""
    avoid_steps: int = 0
    avoid_mirrored: bool = False
    """The avoidance manoeuvre in progress is flown mirrored (a known buoy to starboard)."""
    min_ranges: deque = field(default_factory=deque)
    """(t, nearest masked range) of the last second of scans: the closing-speed history."""
    tracker: Tracker = field(default_factory=Tracker)
    """Radar target tracks (the ``tracks`` trigger)."""
    avoid_track: str | None = None
    """The track the avoidance in progress was started for (``untracked``: an untracked return)."""
    standing_on: set = field(default_factory=set)
    """Tracks for which the own ship has announced that it stands on (track id), or that it
    watches a track whose encounter is in doubt ((track id, "doubt"))."""
    untracked_scans: int = 0
    """Consecutive scans with an untracked return inside the imminent range, each within
    :attr:`DecideConfig.untracked_repeat_m` of one on the scan before (the same object)."""
    untracked_close_xy: tuple = ()
    """Where the last scan's untracked returns inside the imminent range lay (x, y)."""
    # ---- what the unit said
    module: str | None = None
    switches: list[tuple[float, str, str, str]] = field(default_factory=list)
    """(time, from module, to module, reason) of every module switch."""

    @classmethod
    def start(cls, plan: MissionPlan, image_size_px: int, circle_sense: str | None = None) -> "DecideState":
        """The state at the mission's start; ``circle_sense``: the circle policy's own sense, if
        known (:attr:`runtime.decide.DecideConfig.circle_sense`)."""
        s = cls(RadarImageEncoder(image_size_px), phase=CIRCLE if len(plan.buoy_ids) else HOME,
                preferred_sense=circle_sense, tracker=Tracker(buoy_ids=plan.buoy_ids, buoy_xy=plan.buoy_xy))
        s.mirrored = s.starts_mirrored(plan)
        return s

    def starts_mirrored(self, plan: MissionPlan) -> bool:
        """Should the circle policy's world be mirrored for the current buoy from its start: the
        buoy asks for a sense and the policy is known to prefer the other one."""
        wanted = plan.direction(self.buoy_index) if self.buoy_index < len(plan.buoy_ids) else "either"
        return self.preferred_sense is not None and wanted not in ("either", self.preferred_sense)

    def target_xy(self, plan: MissionPlan) -> np.ndarray:
        return plan.buoy_xy[self.buoy_index] if self.phase == CIRCLE else plan.home_xy

    def switch(self, t_s: float, module: str, reason: str, events: list[str]) -> None:
        if module != self.module:
            self.switches.append((t_s, self.module or "-", module, reason))
            events.append(f"{self.module or '-'} -> {module}: {reason}")
            self.module = module

    def lock_reference(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Start (or restart) an avoidance episode where the boat is (§3.4)."""
        self.reference = (x_m, y_m, heading_rad)
        self.avoid_steps = 0
        self.encoder.reset()

    # ---------------------------------------------------------- persistence
    def progress(self) -> dict:
        """What a restarted runtime needs to go on with the mission (JSON-ready; logged each tick).
        The avoidance state is not kept: a restarted runtime looks at the radar afresh."""
        return {"phase": self.phase, "buoy_index": self.buoy_index, "theta_total": self.orbit.theta_total_rad,
                "entering": self.entering, "mirrored": self.mirrored, "mirror_flips": self.mirror_flips,
                "preferred_sense": self.preferred_sense}

    def restore(self, saved: dict, n_buoys: int) -> None:
        """Continue from :meth:`progress` of an earlier run of the same plan. θ_total is kept;
        the orbit's bearing history is not, so the arc flown while no runtime watched is not
        counted — and if the boat has left the orbit band, eq. 11 restarts the count."""
        phase, k = saved["phase"], int(saved["buoy_index"])
        if phase not in (CIRCLE, HOME, DONE) or not 0 <= k <= n_buoys or (phase == CIRCLE and k == n_buoys):
            raise ValueError(f"progress {saved!r} does not fit a plan of {n_buoys} buoys")
        self.phase, self.buoy_index = phase, k
        self.orbit = ob.OrbitProgress()
        self.orbit.theta_total_rad = float(saved.get("theta_total") or 0.0) if phase == CIRCLE else 0.0
        self.entering = bool(saved.get("entering", True))
        self.mirrored = bool(saved.get("mirrored", False))
        self.mirror_flips = int(saved.get("mirror_flips", 0))
        self.preferred_sense = saved.get("preferred_sense")
        self.avoiding = False
        self.min_ranges.clear()
        self.module = None
