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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from runtime import constants as C
from runtime.control import ControlConfig, ControlStep, Outcome
from runtime.decide import BoatState, DecideConfig, MissionPlan, RadarScan
from sitl import vessel as V
from sitl.radar import beam_angles, cast_radar
from sitl.radar_faults import RadarFaultModel, RadarFaults
from sitl.world import buoys, collision_course_start, encounter_course, obstacle_vessels


@dataclass(frozen=True)
class Encounter:
    """An obstacle vessel spawned at ``t_s`` on a collision course for the own ship's heading
    then (``assumed_own_speed_mps``), ``distance_m`` away, holding course and speed."""

    t_s: float
    kind: str = "head_on"
    speed_mps: float = 1.0
    distance_m: float = 11.0
    assumed_own_speed_mps: float = 2.0


@dataclass
class Flight:
    """What a closed-loop mission did."""

    completed: bool
    mission_time_s: float
    closest_buoy_m: dict[str, float]
    """Surface to own-ship centre, per buoy (the embedded simulator's figure)."""
    closest_vessel_m: float | None
    """Surface to own-ship centre; None when no vessel was spawned."""
    keep_out_turns: int
    mirrored_avoidances: int
    events: list[tuple[float, str]] = field(default_factory=list)
    track: list[tuple[float, float, float, str]] = field(default_factory=list)
    """(t, x, y, module) per tick."""
    vessel_track: list[tuple[float, float]] = field(default_factory=list)


def fly(plan: MissionPlan, policies: dict, config: DecideConfig | None = None, *,
        encounter: Encounter | None = None, params: V.VesselParams | None = None,
        start_xy=(0.0, 0.0), start_heading_rad: float = math.pi / 2, n_beams: int = C.RADAR_BEAMS,
        radar_faults: RadarFaults | None = None, rudder_filter_s: float = 0.0,
        steering_lag_s: float = C.STEERING_LAG_S, identify_steering: bool = False,
        max_time_s: float = 400.0) -> Flight:
    """Fly ``plan`` from ``start_xy`` until the control step says the mission is complete or
    ``max_time_s`` (vehicle time) passes. ``policies``: :func:`runtime.policy.load_policies`.
    ``params``: the hull (default: ours, nominal, 1 m/s wind towards east as in §4.2).
    ``rudder_filter_s``, ``steering_lag_s``: as ``usv-runtime``'s ``--rudder-filter`` and
    ``--steering-lag``; ``identify_steering``: as ``usv-runtime`` with neither (nor a profile)."""
    params = params or V.VesselParams(wind_speed_mps=1.0, wind_direction_rad=0.0)
    state = V.make_state(x=start_xy[0], y=start_xy[1], psi=start_heading_rad, u=params.hull_speed_mps, n=1)
    step = ControlStep(plan, policies, config, ControlConfig(period_s=V.CONTROL_PERIOD_S,
                                                             rudder_filter_s=rudder_filter_s,
                                                             steering_lag_s=steering_lag_s,
                                                             identify_steering=identify_steering))
    static = buoys(np.asarray(plan.buoy_xy, float)[None])
    vessel = None
    closest_buoy = np.full(len(plan.buoy_ids), math.inf)
    closest_vessel = math.inf
    events, track, vessel_track, mirrored = [], [], [], 0
    faults = RadarFaultModel(radar_faults, C.RADAR_RANGE_M) if radar_faults is not None else None
    scan: RadarScan | None = None
    t, completed = 0.0, False
    while t < max_time_s:
        if encounter is not None and vessel is None and t >= encounter.t_s:
            vessel = _spawn(encounter, state)
        objects = static if vessel is None else static.concat(vessel)
        vx, vy = V.world_velocity(state, params)
        boat = BoatState(t, float(state[0, V.X]), float(state[0, V.Y]), float(state[0, V.PSI]),
                         float(vx[0]), float(vy[0]), float(state[0, V.R]))
        closest_buoy = np.minimum(closest_buoy, np.hypot(*(plan.buoy_xy - state[0, :2]).T) - C.BUOY_RADIUS_M)
        if vessel is not None:
            closest_vessel = min(closest_vessel, float(vessel.clearance_m(state[:, :2])[0]))
            vessel_track.append(tuple(map(float, vessel.centers_xy[0, 0])))
        scan = _newest_scan(scan, faults, t, state, objects, n_beams)
        was_avoiding = step.decide.state.avoiding
        act = step(t, boat, scan)
        events += [(t, e) for e in act.events]
        mirrored += int(step.decide.state.avoiding and not was_avoiding and step.decide.state.avoid_mirrored)
        if act.outcome is Outcome.COMPLETE:
            completed = True
            break
        track.append((t, boat.x_m, boat.y_m, act.module))
        state = V.step(state, params, act.rudder_rad, throttle=act.throttle)
        if vessel is not None:
            vessel = vessel.advanced(V.CONTROL_PERIOD_S)
        t += V.CONTROL_PERIOD_S
    return Flight(completed, t, dict(zip(plan.buoy_ids, map(float, closest_buoy))),
                  None if vessel is None else closest_vessel, step.decide.keep_out_turns, mirrored, events, track,
                  vessel_track)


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
