"""One control step: what the boat does this tick, given its pose, the newest radar scan and
the time. Every loop that flies a mission calls it — the socket runner
(:mod:`runtime.runner`) and the in-process loop (:mod:`sitl.closed_loop`) — and repeats
none of its rules.

=================================  =========================================================
rule                               what the step does
=================================  =========================================================
no valid position                  safety stop: rudder amidships, throttle neutral
a position jump                    a reported position the boat could not have reached (a GPS
                                   glitch, an EKF reset): a safety stop, coasting; HOLD asked
                                   for once it persists (:mod:`runtime.position_check`)
radar stale > ``radar_stale_s``    *blind*, a safety stop: throttle neutral, rudder amidships
                                   unless the keep-out turns the boat off a known buoy
decide-and-encode                  the module that steers and its inputs
                                   (:class:`runtime.decide.DecideAndEncode`)
keep-out                           a course into a known buoy: full rudder away, whatever
                                   module steers (the policy is not run)
non-finite policy output           rudder amidships for that tick, a fault reported
rudder filter                      first-order low-pass of the rudder
                                   (:class:`runtime.actuation.RudderFilter`); a stop's
                                   rudder amidships bypasses it
steering identification            without a vehicle profile: K and T fitted from the ticks
                                   flown (:mod:`runtime.identify`), then the rudder filter
                                   and the keep-out's lag set from them (:mod:`runtime.vehicle`)
mission complete                   its own outcome; no safety stop can reach it
=================================  =========================================================

The throttle is a demand as a fraction of the cruise throttle: 1 cruise, 0 neutral; the
shell maps it onto the vehicle (RC PWM, or the hull model's throttle).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from runtime import constants as C
from runtime.actuation import RudderFilter
from runtime.decide import HOLD, BoatState, DecideAndEncode, DecideConfig, Decision, MissionPlan, RadarScan
from runtime.identify import NomotoFit, SteeringIdentifier
from runtime.position_check import PositionCheck
from runtime.vehicle import INTERIM_RUDDER_FILTER_S

RADAR_STALE_S = 1.0
"""Mission-clock seconds after its stamp that a scan stops counting as the radar's picture."""


class Outcome(enum.Enum):
    RUNNING = "running"
    COMPLETE = "mission complete"
    SAFETY_STOP = "safety stop"


@dataclass(frozen=True)
class ControlConfig:
    period_s: float = 0.2
    """The policies' control period (their metadata)."""
    rudder_filter_s: float = 0.0
    """Time constant of the rudder low-pass (0: none)."""
    steering_lag_s: float = C.STEERING_LAG_S
    """The boat's steering lag; the keep-out allows for it plus the rudder filter."""
    radar_stale_s: float = RADAR_STALE_S
    radar_required: bool = True
    """False only for a loop with no radar at all: a missing scan is then not blindness."""
    identify_steering: bool = False
    """Fit the boat's steering response from the ticks flown and then set the rudder filter and
    the steering lag from it (no vehicle profile and neither set by hand). Until then the
    rudder filter is :data:`runtime.vehicle.INTERIM_RUDDER_FILTER_S` (``rudder_filter_s`` is
    not used)."""


    @property
    def keep_out_lag_s(self) -> float:
        return self.steering_lag_s + self.rudder_filter_s


@dataclass(frozen=True)
class Actuation:
    """The step's output for one tick."""

    outcome: Outcome
    module: str
    """``circle``, ``goal``, ``avoid``; ``blind`` (radar stale), ``no position``, or ``hold``."""
    rudder_rad: float
    """Filtered rudder to send, + turns the bow to port."""
    throttle: float
    """Fraction of the cruise throttle (1 cruise, 0 neutral)."""
    events: tuple[str, ...] = ()
    decision: Decision | None = None
    """The decide unit's output (None on a blind or no-position tick)."""
    keep_out_buoy: int | None = None
    keep_out_track: str | None = None
    """The vessel track the keep-out turns away from, or None."""
    stop_reason: str | None = None
    fault: str | None = None
    """A fault of this tick (a policy's non-finite output), or None."""
    request_hold: bool = False
    """The shell should put the vehicle in HOLD and wait for the operator (a position jump that persists)."""


class ControlStep:
    """The per-tick rules of every mission loop; ``policies`` map module names to objects with
    ``run(inputs) -> array`` (:func:`runtime.policy.load_policies`)."""

    def __init__(self, plan: MissionPlan, policies: dict, decide_config: DecideConfig | None = None,
                 config: ControlConfig | None = None):
        self.cfg = config or ControlConfig()
        if self.cfg.identify_steering:
            self.cfg = replace(self.cfg, rudder_filter_s=INTERIM_RUDDER_FILTER_S)
        decide_config = decide_config or DecideConfig(
            image_size_px=policies["avoid"].image_size_px if "avoid" in policies else DecideConfig.image_size_px)
        circle_sense = decide_config.circle_sense or getattr(policies.get("circle"), "orbit_sense", None)
        self.decide = DecideAndEncode(plan, replace(decide_config, keep_out_lag_s=self.cfg.keep_out_lag_s,
                                                    circle_sense=circle_sense))
        self.policies = policies
        self.rudder_filter = RudderFilter(self.cfg.rudder_filter_s, self.cfg.period_s)
        self.blind = False
        self.closest_return_m = math.inf
        """The nearest masked radar return any tick saw (a mission figure)."""
        self.identifier = SteeringIdentifier(self.cfg.period_s) if self.cfg.identify_steering else None
        """The steering identification while it runs (its ``dead_zone`` is the shell's to set)."""
        self.identified: NomotoFit | None = None
        self.position_check = PositionCheck()
        """Whether each reported position is one the boat could have reached (:mod:`runtime.position_check`)."""

    def __call__(self, t_s: float, boat: BoatState | None, scan: RadarScan | None) -> Actuation:
        if boat is None:
            return Actuation(Outcome.SAFETY_STOP, "no position", self._amidships(), 0.0, stop_reason="no valid position")
        checked = self.position_check.update(t_s, boat.x_m, boat.y_m, boat.vx_mps, boat.vy_mps)
        said = (checked.event,) if checked.event else ()
        if not checked.trusted:
            return Actuation(Outcome.SAFETY_STOP, "position jump", self._amidships(), 0.0, said,
                             stop_reason="position jump", request_hold=checked.hold)
        act = self._act(t_s, boat, scan)
        if said:
            act = replace(act, events=said + act.events)
        if self.identifier is not None:
            identified = self._identify(t_s, boat, act)
            if identified is not None:
                act = replace(act, events=act.events + (identified,))
        return act

    def _act(self, t_s: float, boat: BoatState, scan: RadarScan | None) -> Actuation:
        events: list[str] = []
        if self.cfg.radar_required and (scan is None or t_s - scan.stamp_s > self.cfg.radar_stale_s):
            return self._blind(boat, events)
        if self.blind:
            self.blind = False
            events.append("radar back: resuming")
        decision = self.decide.update(boat, scan)
        events += decision.events
        if decision.mission_complete:
            return Actuation(Outcome.COMPLETE, HOLD, 0.0, 0.0, tuple(events), decision)
        if decision.safety_stop is not None:
            return Actuation(Outcome.SAFETY_STOP, HOLD, self._amidships(), 0.0, tuple(events), decision,
                             stop_reason=decision.safety_stop)
        self.closest_return_m = min(self.closest_return_m, decision.min_range_m)
        rudder, fault = self._module_rudder(decision)
        if fault is not None:
            events.append(f"fault: non-finite {decision.module} output, rudder amidships")
        return Actuation(Outcome.RUNNING, decision.module, self.rudder_filter(rudder), 1.0, tuple(events), decision,
                         keep_out_buoy=decision.keep_out_buoy, fault=fault,
                         keep_out_track=None if decision.keep_out is None else decision.keep_out.track_id)

    def _identify(self, t_s: float, boat: BoatState, act: Actuation) -> str | None:
        """Feed the identifier; once it has an estimate, take the steering settings from it
        (the event that says so is returned)."""
        steering = act.outcome is Outcome.RUNNING
        self.identifier.add(t_s, boat.yaw_rate_rps, math.hypot(boat.vx_mps, boat.vy_mps),
                            act.rudder_rad if steering else None)
        fit = self.identifier.estimate()
        if fit is None:
            return None
        self.identifier, self.identified = None, fit
        profile = fit.profile()
        self.set_steering(profile.rudder_filter_s, profile.steering_lag_s)
        return (f"steering identified from {fit.samples} ticks: K {fit.rudder_gain_per_m:.2f} /(m·rad), "
                f"T {fit.yaw_time_constant_s:.2f} s (R² {fit.r_squared:.2f}): rudder filter "
                f"{profile.rudder_filter_s:.2f} s, keep-out lag {self.cfg.keep_out_lag_s:.2f} s")

    def set_steering(self, rudder_filter_s: float, steering_lag_s: float) -> None:
        """New steering shaping from here on: the filter keeps its present output."""
        self.cfg = replace(self.cfg, rudder_filter_s=rudder_filter_s, steering_lag_s=steering_lag_s)
        self.rudder_filter = RudderFilter(rudder_filter_s, self.cfg.period_s, initial_rad=self.rudder_filter.state)
        self.decide.set_keep_out_lag(self.cfg.keep_out_lag_s)

    def _module_rudder(self, decision: Decision) -> tuple[float, str | None]:
        """The keep-out's rudder where it overrules the module, else the policy's (sign-corrected);
        amidships, with a fault, when the policy's output is not a number."""
        if decision.keep_out is not None:
            return decision.keep_out.rudder_rad, None
        rudder = decision.rudder_sign * float(self.policies[decision.module].run(decision.inputs).reshape(-1)[0])
        if not math.isfinite(rudder):
            return 0.0, f"{decision.module} policy returned {rudder}"
        return rudder, None

    def _amidships(self) -> float:
        """A stop's rudder: amidships at once, not through the filter."""
        self.rudder_filter.reset(0.0)
        return 0.0

    def _blind(self, boat: BoatState, events: list[str]) -> Actuation:
        """Radar stale: coast to a stop, turning off a known buoy if the course runs into one."""
        if not self.blind:
            self.blind = True
            events.append(f"radar stale for more than {self.cfg.radar_stale_s:g} s: blind, stopping (throttle "
                          "neutral, rudder amidships unless the keep-out turns off a buoy)")
        turn = self.decide.keep_out_on_blind(boat, events)
        rudder = self.rudder_filter(turn.rudder_rad) if turn is not None else self._amidships()
        return Actuation(Outcome.SAFETY_STOP, "blind", rudder, 0.0, tuple(events),
                         keep_out_buoy=None if turn is None else turn.buoy_index, stop_reason="radar stale")
