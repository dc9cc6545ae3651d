"""The decide-and-encode unit (paper §3.4): which policy flies the boat, and what it sees.

Each tick, in this order: mission progress (:mod:`runtime.decide.progress`), the masked
radar picture (:mod:`runtime.decide.detection`), the behaviours' bids in priority order
(:mod:`runtime.decide.behaviours`: the first bid steers), then the keep-out constraint over
whichever module won (:mod:`runtime.decide.keep_out`). No I/O: the control step
(:mod:`runtime.control`) runs the policy and shapes the rudder.
"""

from __future__ import annotations

import math
from dataclasses import replace

from runtime import observations as ob
from runtime.decide.behaviours import BEHAVIOURS, Situation
from runtime.decide.detection import watch_obstacles
from runtime.decide.keep_out import KeepOut
from runtime.decide.plan import HOLD, BoatState, DecideConfig, Decision, KeepOutTurn, MissionPlan, Proposal, RadarScan
from runtime.decide.progress import check_home, update_inspection, watch_departure
from runtime.decide.state import DecideState


class DecideAndEncode:
    def __init__(self, plan: MissionPlan, config: DecideConfig | None = None):
        self.plan, self.cfg = plan, config or DecideConfig()
        self.state = DecideState.start(plan, self.cfg.image_size_px, self.cfg.circle_sense)
        self.keep_out = KeepOut(plan, self.cfg)

    @property
    def keep_out_turns(self) -> int:
        return self.keep_out.turns

    def set_keep_out_lag(self, lag_s: float) -> None:
        """The steering lag the keep-out allows for, from here on (a newly identified boat)."""
        self.cfg = replace(self.cfg, keep_out_lag_s=lag_s)
        self.keep_out.cfg = self.cfg

    def update(self, boat: BoatState, scan: RadarScan | None) -> Decision:
        """One control tick: mission progress, the radar picture, the winning behaviour's
        encoded inputs, then the keep-out check over that module's course."""
        s, plan, cfg, events = self.state, self.plan, self.cfg, []
        update_inspection(s, plan, cfg, boat, events)
        if check_home(s, plan, boat, events):
            s.switch(boat.t_s, HOLD, "mission complete", events)
            return self._decision(HOLD, {}, False, math.inf, events, mission_complete=True)
        watch_departure(s, plan, cfg, boat, events)
        target = s.target_xy(plan)
        bearing, d = ob.goal_bearing(boat.x_m, boat.y_m, target[0], target[1])
        radar = watch_obstacles(s, plan, cfg, boat, scan, events)
        sit = Situation(plan, cfg, boat, radar, ob.course_over_ground(boat.vx_mps, boat.vy_mps, boat.heading_rad),
                        target, float(bearing), float(d))
        bid: Proposal = next(p for p in (b(s, sit, events) for b in BEHAVIOURS) if p is not None)
        s.switch(boat.t_s, bid.module, bid.reason, events)
        if bid.safety_stop is not None:
            return self._decision(HOLD, {}, False, math.inf, events, safety_stop=bid.safety_stop)
        turn = self.keep_out.check(boat, bid.module, events, radar.tracks)
        return self._decision(bid.module, bid.inputs, radar.obstacle, radar.min_range_m, events,
                              rudder_sign=bid.rudder_sign, keep_out=turn, tracks=radar.tracks,
                              avoid_track=s.avoid_track if s.avoiding else None)

    def keep_out_on_blind(self, boat: BoatState, events: list[str]) -> KeepOutTurn | None:
        """The keep-out alone, for a tick on which the radar is stale and no module steers."""
        return self.keep_out.check(boat, "blind", events)

    def _decision(self, module, inputs, obstacle, min_range, events, **kw) -> Decision:
        s = self.state
        return Decision(module, inputs, s.phase, s.buoy_index, s.orbit.theta_total_rad, obstacle, min_range,
                        tuple(events), **kw)

    # ------------------------------------------------------------- persistence
    def progress_state(self) -> dict:
        return self.state.progress()

    def restore(self, saved: dict) -> None:
        self.state.restore(saved, len(self.plan.buoy_ids))
        self.keep_out.reset()

    def forget_motion(self) -> None:
        """After a gap in what the runtime saw (lost link, autopilot restart): the arc flown
        meanwhile is not counted towards θ_total (nobody checked it was flown on the band),
        and the closing-speed history restarts (the tracks are kept: they coast, and are lost
        by their own rules)."""
        self.state.orbit.forget_bearing()
        self.state.min_ranges.clear()
