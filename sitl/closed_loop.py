"""A mission flown in one process: the runtime's control step and ONNX policies against our
vessel model and the ray-cast radar, with no sockets and no clock (deterministic).

Each control period (:data:`sitl.vessel.CONTROL_PERIOD_S`) the radar is cast from the true
pose, :class:`runtime.control.ControlStep` — the same step ``usv-runtime`` runs — turns pose
and scan into a rudder and a throttle demand, and the hull is stepped with them. Used by
``bench/bench_keepout.py`` to sweep encounters across an orbit, and by tests of the decide
unit's behaviour in a whole mission. The over-the-sockets chain is what ``usv-runtime``'s
embedded simulator and the SITL tests prove; this loop trades that for speed and
repeatability.

Radar faults (``radar_faults``, :class:`sitl.radar_faults.RadarFaults`, the world
simulator's model) are drawn per scan at 10 Hz, two scans per tick; the tick gets the
newest scan that arrived, as the runtime does, and a scan with every beam NaN is refused
as the runtime's radar input refuses it (malformed). The control step's stale-radar rule
does the rest.

Traffic: ``encounter=`` spawns one vessel at a time on a collision course (the keep-out
bench's sweep); ``traffic=`` takes any number of the scenario file's vessels
(:class:`sitl.scenario_model.ResolvedConstant` and ``ResolvedEncounter``, each with its
``behaviour``, e.g. :func:`sitl.scenario_library.case_traffic`) and runs them through the
world simulator's own core, :class:`sitl.world_truth.World`, advanced each tick with the
own ship's true pose: the same triggers, motion (:func:`sitl.traffic.steer`), tracks and
closest approaches as ``usv-sim-world`` on the socket chain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from runtime import constants as C
from runtime.control import ControlConfig, ControlStep, Outcome
from runtime.decide import BoatState, DecideConfig, MissionPlan, RadarScan
from sitl import vessel as V
from sitl.radar import beam_angles, cast_radar
from sitl import traffic as tr
from sitl.radar_faults import RadarFaultModel, RadarFaults
from sitl.scenario_model import RadarConfig, ResolvedConstant, ResolvedEncounter, ResolvedScenario, Wind
from sitl.world import Circles, buoys, collision_course_start, encounter_course, obstacle_vessels
from sitl.world_truth import OwnPose, World


@dataclass(frozen=True)
class Encounter:
    """An obstacle vessel spawned at ``t_s`` on a collision course for the own ship's heading
    then (``assumed_own_speed_mps``), ``distance_m`` away, then moving by ``behaviour``
    (:data:`sitl.traffic.BEHAVIOURS`; ``hold``: course and speed)."""

    t_s: float
    kind: str = "head_on"
    speed_mps: float = 1.0
    distance_m: float = 11.0
    assumed_own_speed_mps: float = 2.0
    behaviour: str = "hold"


@dataclass
class Flight:
    """What a closed-loop mission did."""

    completed: bool
    mission_time_s: float
    closest_buoy_m: dict[str, float]
    """Surface to own-ship centre, per buoy (the embedded simulator's figure)."""
    closest_vessel_m: float | None
    """Surface to own-ship centre, the least over every vessel; None when none was spawned."""
    keep_out_turns: int
    mirrored_avoidances: int
    events: list[tuple[float, str]] = field(default_factory=list)
    track: list[tuple[float, float, float, str]] = field(default_factory=list)
    """(t, x, y, module) per tick."""
    vessel_track: list[tuple[float, float]] = field(default_factory=list)
    """The ``encounter=`` vessel's centre per tick."""
    closest_by_vessel_m: dict[str, float | None] = field(default_factory=dict)
    """``traffic=``: per vessel id, surface to own-ship centre (between ticks too, as the world
    simulator's record); None for a vessel never spawned."""
    vessel_tracks: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    """``traffic=``: per vessel id, (t, x, y) per tick while it is active."""
    traffic_events: list[tuple[float, str]] = field(default_factory=list)
    """``traffic=``: the world's events (triggers, give-way manoeuvres, resumes, closest approaches)."""
    traffic_record: dict | None = None
    """``traffic=``: :meth:`sitl.world_truth.World.record`, the JSON ``usv-sim-world --record`` writes."""


def fly(plan: MissionPlan, policies: dict, config: DecideConfig | None = None, *,
        encounter: Encounter | None = None, traffic: Sequence[ResolvedConstant | ResolvedEncounter] = (),
        params: V.VesselParams | None = None, start_xy=(0.0, 0.0), start_heading_rad: float = math.pi / 2,
        n_beams: int = C.RADAR_BEAMS, radar_faults: RadarFaults | None = None, rudder_filter_s: float = 0.0,
        steering_lag_s: float = C.STEERING_LAG_S, identify_steering: bool = False,
        max_time_s: float = 400.0, observe=None) -> Flight:
    """Fly ``plan`` from ``start_xy`` until the control step says the mission is complete or
    ``max_time_s`` (vehicle time) passes. ``policies``: :func:`runtime.policy.load_policies`.
    ``encounter``, ``traffic``: the vessels met (module docstring; both may be given).
    ``params``: the hull (default: ours, nominal, 1 m/s wind towards east as in §4.2).
    ``rudder_filter_s``, ``steering_lag_s``: as ``usv-runtime``'s ``--rudder-filter`` and
    ``--steering-lag``; ``identify_steering``: as ``usv-runtime`` with neither (nor a profile).
    ``observe(t_s, boat, actuation)``: called every tick (a benchmark's window on the step)."""
    params = params or V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0)
    state = V.make_state(x=start_xy[0], y=start_xy[1], psi=start_heading_rad, u=params.hull_speed_mps, n=1)
    step = ControlStep(plan, policies, config, ControlConfig(period_s=V.CONTROL_PERIOD_S,
                                                             rudder_filter_s=rudder_filter_s,
                                                             steering_lag_s=steering_lag_s,
                                                             identify_steering=identify_steering))
    static = buoys(np.asarray(plan.buoy_xy, float)[None])
    vessels = _Traffic(plan, encounter, traffic, n_beams)
    closest_buoy = np.full(len(plan.buoy_ids), math.inf)
    events, track, mirrored = [], [], 0
    faults = RadarFaultModel(radar_faults, C.RADAR_RANGE_M) if radar_faults is not None else None
    scan: RadarScan | None = None
    t, completed = 0.0, False
    while t < max_time_s:
        vx, vy = V.world_velocity(state, params)
        boat = BoatState(t, float(state[0, V.X]), float(state[0, V.Y]), float(state[0, V.PSI]),
                         float(vx[0]), float(vy[0]), float(state[0, V.R]))
        moving = vessels.at(t, state, boat)
        objects = static if moving is None else static.concat(moving)
        closest_buoy = np.minimum(closest_buoy, np.hypot(*(plan.buoy_xy - state[0, :2]).T) - C.BUOY_RADIUS_M)
        scan = _newest_scan(scan, faults, t, state, objects, n_beams)
        was_avoiding = step.decide.state.avoiding
        act = step(t, boat, scan)
        if observe is not None:
            observe(t, boat, act)
        events += [(t, e) for e in act.events]
        mirrored += int(step.decide.state.avoiding and not was_avoiding and step.decide.state.avoid_mirrored)
        if act.outcome is Outcome.COMPLETE:
            completed = True
            break
        track.append((t, boat.x_m, boat.y_m, act.module))
        state = V.step(state, params, act.rudder_rad, throttle=act.throttle)
        vessels.advance(V.CONTROL_PERIOD_S)
        t += V.CONTROL_PERIOD_S
    return Flight(completed, t, dict(zip(plan.buoy_ids, map(float, closest_buoy))), vessels.closest_m(),
                  step.decide.keep_out_turns, mirrored, events, track, vessels.track, **vessels.report())


class _Traffic:
    """The vessels of one flight: the ``encounter=`` vessel (spawned at its time, stepped here)
    and the ``traffic=`` vessels (a :class:`sitl.world_truth.World` over the plan's buoys)."""

    def __init__(self, plan: MissionPlan, encounter: Encounter | None, traffic, n_beams: int):
        self.encounter, self.vessel, self.steering = encounter, None, None
        self.behaviour = None if encounter is None else tr.BehaviourArrays.of([[encounter.behaviour]])
        self.closest, self.track = math.inf, []
        self.world = None
        if traffic:
            self.world = World(ResolvedScenario(tuple(plan.buoy_ids), np.asarray(plan.buoy_xy, float),
                                                C.BUOY_RADIUS_M, tuple(traffic), RadarConfig(beams=n_beams), Wind(),
                                                None, None, "<closed loop>"))

    def at(self, t: float, state, boat: BoatState) -> Circles | None:
        """Every vessel at tick ``t`` (spawned, recorded, its velocity for the next period set),
        as circles for the radar; None when there is none yet."""
        parts = []
        if self.encounter is not None and self.vessel is None and t >= self.encounter.t_s:
            self.vessel = _spawn(self.encounter, state)
        if self.vessel is not None:
            self.closest = min(self.closest, float(self.vessel.clearance_m(state[:, :2])[0]))
            self.track.append(tuple(map(float, self.vessel.centers_xy[0, 0])))
            if self.behaviour.gives_way.any():
                v = self.vessel
                self.steering = self.steering or tr.TrafficState.of(v.velocities_xy)
                self.steering = tr.steer(self.steering, self.behaviour, v.centers_xy, state[:, :2],
                                         np.array([[boat.vx_mps, boat.vy_mps]]), V.CONTROL_PERIOD_S)
                self.vessel = Circles(v.centers_xy, self.steering.velocity_xy, v.radii_m, v.active)
            parts.append(self.vessel)
        if self.world is not None:
            self.world.advance(t, OwnPose(boat.x_m, boat.y_m, boat.heading_rad, boat.vx_mps, boat.vy_mps))
            centres, radii, active = self.world.circles()
            n = len(self.world.buoy_xy)
            parts.append(Circles(centres[None, n:], np.zeros_like(centres[None, n:]), radii[None, n:],
                                 active[None, n:]))
        return None if not parts else parts[0] if len(parts) == 1 else parts[0].concat(parts[1])

    def advance(self, dt_s: float) -> None:
        """The ``encounter=`` vessel over one control period (the world moves itself in :meth:`at`)."""
        if self.vessel is not None:
            self.vessel = self.vessel.advanced(dt_s)

    def closest_m(self) -> float | None:
        found = ([self.closest] if self.vessel is not None else []) + [
            m for m in self.report().get("closest_by_vessel_m", {}).values() if m is not None]
        return min(found) if found else None

    def report(self) -> dict:
        """The :class:`Flight` fields of the ``traffic=`` vessels."""
        if self.world is None:
            return {}
        return {"closest_by_vessel_m": {o.id: None if o.closest.best is None else o.closest.best["surface_m"]
                                        for o in self.world.obstacles},
                "vessel_tracks": {o.id: list(o.track) for o in self.world.obstacles},
                "traffic_events": [(e.t_s, e.message) for e in self.world.events],
                "traffic_record": self.world.record()}


def _spawn(encounter: Encounter, state):
    """The encounter's vessel, on a collision course for the own ship's heading now."""
    heading = float(state[0, V.PSI])
    course = encounter_course(encounter.kind, heading)
    centre = collision_course_start(state[0, :2], heading, encounter.assumed_own_speed_mps, course,
                                    encounter.speed_mps, encounter.distance_m)
    return obstacle_vessels(centre[None, None], np.array([[course]]), np.array([[encounter.speed_mps]]))


def _newest_scan(previous: RadarScan | None, faults: RadarFaultModel | None, t_s: float, state, objects,
                 n_beams: int) -> RadarScan | None:
    """The newest scan the runtime holds at tick ``t_s``: cast from the true pose, through the
    fault model when there is one (two 10 Hz scans per tick; the hull moves little in 0.1 s,
    so both are cast here). A lost scan leaves the previous one; an all-NaN one is refused."""
    beams = n_beams if faults is None else faults.beam_count(t_s, n_beams)
    angles = beam_angles(beams)
    ranges = cast_radar(state[:, :2], state[:, V.PSI], objects.centers_xy, objects.radii_m,
                        n_beams=beams, active=objects.active)[0]
    pose = (float(state[0, V.X]), float(state[0, V.Y]), float(state[0, V.PSI]))
    if faults is None:
        return RadarScan(t_s, ranges, angles, pose=pose)
    scan = previous
    for stamp in (t_s - 0.1, t_s):
        got = faults.apply(stamp, ranges, lambda r, s: RadarScan(s, r, angles, pose=pose))
        if got is not None and np.isfinite(got.ranges_m).any():
            scan = got
    return scan
