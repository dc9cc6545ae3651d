"""The simulated world's truth: obstacle vessels, triggers and buoys on the vehicle's clock.

:class:`World` is the pure core of ``usv-sim-world``: obstacle states, triggers,
``advance(t_s, own) -> events``, ``scan(own) -> ranges`` and the record (tracks, trigger
times, closest approaches). No sockets, no clocks: tests drive it by hand, and
:class:`sitl.world_publisher.WorldSim` drives it from the vehicle's telemetry.

Encounter geometry is :func:`sitl.world.encounter_course` and
:func:`sitl.world.collision_course_start`; the radar is :func:`sitl.radar.cast_radar`. A
vessel's ``behaviour`` towards the own ship is :func:`sitl.traffic.steer`, given the own
ship's true pose at each ``advance``: between two calls every vessel moves in a straight line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime import conventions as cv
from sitl.closest_approach import CLOSEST_APPROACH_REPORT_M, ClosestApproach, segment_enters
from sitl.radar import cast_radar
from sitl import traffic as tr
from sitl.scenario_model import MIN_ASSUMED_OWN_SPEED_MPS, ResolvedConstant, ResolvedEncounter, ResolvedScenario
from sitl.world import collision_course_start, encounter_course


@dataclass(frozen=True)
class OwnPose:
    """The own ship in the world frame: ENU metres, heading CCW from east, velocity over ground."""

    x_m: float
    y_m: float
    heading_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m], dtype=float)

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_mps, self.vy_mps)


@dataclass(frozen=True)
class WorldEvent:
    t_s: float
    kind: str
    """``trigger`` (an encounter spawned), ``spawn_failed``, ``closest_approach``, ``give_way``
    (a vessel starts a give-way manoeuvre), ``resume`` (past and clear, it resumes its course)."""
    obstacle_id: str
    message: str


def _compass_deg(heading_enu_rad: float) -> float:
    """ENU heading → compass degrees in [0, 360) (clockwise from north), for people."""
    return math.degrees(float(cv.heading_enu_to_ned(heading_enu_rad))) % 360.0


class _Obstacle:
    def __init__(self, spec: ResolvedConstant | ResolvedEncounter, start_time_s: float):
        self.spec = spec
        self.id = spec.id
        self.radius_m = spec.radius_m
        self.track: list[tuple[float, float, float]] = []
        self.closest = ClosestApproach(spec.radius_m)
        self.trigger: dict | None = None
        if isinstance(spec, ResolvedConstant):
            self.active = True
            self.t0 = start_time_s
            self.xy0 = np.array(spec.start_xy, dtype=float)
            self.v = np.array(spec.velocity_xy, dtype=float)
            self.course_rad, self.speed_mps = spec.course_rad, spec.speed_mps
        else:
            self.active = False
            self.t0 = math.nan
            self.xy0 = np.zeros(2)
            self.v = np.zeros(2)
            self.course_rad, self.speed_mps = math.nan, spec.speed_mps
        self.fired = False
        self.xy = self.xy0.copy()
        self.behaviour = tr.behaviour(spec.behaviour)
        self._behaviour_arrays = tr.BehaviourArrays.of([[self.behaviour]])
        self.steering: tr.TrafficState | None = None

    def move_to(self, t: float) -> None:
        if self.active:
            self.xy = self.xy0 + self.v * (t - self.t0)

    def steer(self, t: float, dt_s: float, own: OwnPose) -> WorldEvent | None:
        """Its velocity from ``t`` on (:func:`sitl.traffic.steer`); a ``hold`` or ``ignore``
        vessel is never touched. Re-anchors the straight motion where the velocity changes."""
        if not (self.active and self.behaviour.gives_way):
            return None
        if self.steering is None:
            self.steering = tr.TrafficState.of(self.v[None, None])
        was = bool(self.steering.manoeuvring[0, 0])
        self.steering = tr.steer(self.steering, self._behaviour_arrays, self.xy[None, None], own.xy[None],
                                 np.array([[own.vx_mps, own.vy_mps]]), dt_s)
        v = self.steering.velocity_xy[0, 0]
        if not np.array_equal(v, self.v):
            self.xy0, self.t0, self.v = self.xy.copy(), t, v.copy()
        now = bool(self.steering.manoeuvring[0, 0])
        if now == was:
            return None
        if now:
            turn = math.degrees(float(cv.wrap_angle(self.steering.nominal_course_rad[0, 0]
                                                    - self.steering.target_course_rad[0, 0])))
            return WorldEvent(t, "give_way", self.id, f"{self.id}: gives way ({self.behaviour.name}), {turn:.0f}° to "
                                                      f"starboard at {self.steering.target_speed_mps[0, 0]:.2f} m/s")
        return WorldEvent(t, "resume", self.id, f"{self.id}: past and clear, resumes course "
                                                f"{_compass_deg(self.steering.nominal_course_rad[0, 0]):.0f}°")


class World:
    """Buoys and obstacle vessels around the own ship, on one clock (seconds, the vehicle's).

    ``advance(t_s, own)`` moves every obstacle to ``t_s`` (constant velocity from where and when
    it started), fires the triggers the own ship's path since the previous call entered (the
    encounter is placed from the own ship's pose at ``t_s``), appends to the tracks and updates
    the closest approaches; it returns what happened. ``scan(own)`` ray-casts every buoy (the
    runtime masks its own target) and every active obstacle from ``own``.
    """

    def __init__(self, scenario: ResolvedScenario, start_time_s: float = 0.0):
        self.scenario = scenario
        self.radar = scenario.radar
        self.start_time_s = float(start_time_s)
        self.t_s: float | None = None
        self.obstacles = [_Obstacle(o, self.start_time_s) for o in scenario.obstacles]
        self.buoy_xy = np.asarray(scenario.buoy_xy, dtype=float).reshape(-1, 2)
        self.buoy_closest = [ClosestApproach(scenario.buoy_radius_m) for _ in range(len(self.buoy_xy))]
        self.own_track: list[tuple[float, float, float, float]] = []
        self.events: list[WorldEvent] = []
        self._prev_own: np.ndarray | None = None
        self._obstacle_index = {o.id: o for o in self.obstacles}

    # ------------------------------------------------------------ state
    def obstacle(self, obstacle_id: str) -> _Obstacle:
        return self._obstacle_index[obstacle_id]

    def circles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centres (M, 2), radii (M,), active (M,)): buoys first, then obstacles in file order."""
        n_b, n_o = len(self.buoy_xy), len(self.obstacles)
        centres = np.zeros((n_b + n_o, 2))
        radii = np.zeros(n_b + n_o)
        active = np.zeros(n_b + n_o, dtype=bool)
        centres[:n_b], radii[:n_b], active[:n_b] = self.buoy_xy, self.scenario.buoy_radius_m, True
        for j, o in enumerate(self.obstacles):
            centres[n_b + j], radii[n_b + j], active[n_b + j] = o.xy, o.radius_m, o.active
        return centres, radii, active

    # ------------------------------------------------------------ time
    def advance(self, t_s: float, own: OwnPose) -> list[WorldEvent]:
        t = float(t_s)
        if self.t_s is not None and t < self.t_s:
            raise ValueError(f"world time goes forward only: {t} s after {self.t_s} s")
        own_xy = own.xy
        events: list[WorldEvent] = []
        for o in self.obstacles:
            o.move_to(t)
        for o in self.obstacles:
            if isinstance(o.spec, ResolvedEncounter) and not o.fired and segment_enters(
                    self._prev_own, own_xy, np.array(o.spec.trigger_xy), o.spec.trigger_radius_m):
                events.append(self._fire(o, t, own))
        for o in self.obstacles:
            if (event := o.steer(t, 0.0 if self.t_s is None else t - self.t_s, own)) is not None:
                events.append(event)
        self.own_track.append((t, own.x_m, own.y_m, own.heading_rad))
        for o in self.obstacles:
            if not o.active:
                continue
            o.track.append((t, float(o.xy[0]), float(o.xy[1])))
            dist = o.closest.update(t, own_xy, o.xy)
            best = o.closest.best
            if not o.closest.reported and dist > best["centre_m"] + CLOSEST_APPROACH_REPORT_M:
                o.closest.reported = True
                events.append(WorldEvent(best["t_s"], "closest_approach", o.id,
                                         f"{o.id}: closest approach {best['surface_m']:.2f} m from the own ship to "
                                         f"its surface ({best['centre_m']:.2f} m centre to centre) at "
                                         f"t = {best['t_s']:.1f} s"))
        for c, b in zip(self.buoy_closest, self.buoy_xy):
            c.update(t, own_xy, b)
        self._prev_own = own_xy
        self.t_s = t
        self.events.extend(events)
        return events

    def _fire(self, o: _Obstacle, t: float, own: OwnPose) -> WorldEvent:
        spec: ResolvedEncounter = o.spec
        o.fired = True
        own_speed = spec.assumed_own_speed_mps
        if own_speed is None:
            own_speed = max(own.speed_mps, MIN_ASSUMED_OWN_SPEED_MPS)
        course = float(cv.wrap_angle(encounter_course(spec.encounter, own.heading_rad, spec.course_offset_rad)))
        o.trigger = {"t_s": t, "own_xy": [own.x_m, own.y_m], "own_heading_rad": own.heading_rad,
                     "own_speed_assumed_mps": own_speed}
        try:
            start = collision_course_start((own.x_m, own.y_m), own.heading_rad, own_speed, course,
                                           spec.speed_mps, spec.distance_m, spec.miss_m)
        except ValueError as exc:
            o.trigger["spawned"] = False
            return WorldEvent(t, "spawn_failed", o.id, f"{o.id}: {spec.encounter} trigger fired but no obstacle "
                                                       f"was spawned: {exc}")
        o.active, o.t0, o.xy0 = True, t, np.asarray(start, dtype=float)
        o.course_rad = course
        o.v = spec.speed_mps * np.array([math.cos(course), math.sin(course)])
        o.xy = o.xy0.copy()
        o.trigger.update(spawned=True, spawn_xy=[float(start[0]), float(start[1])], course_rad=course)
        return WorldEvent(t, "trigger", o.id,
                          f"{o.id}: {spec.encounter} triggered with the own ship at ({own.x_m:.1f}, {own.y_m:.1f}) m "
                          f"heading {_compass_deg(own.heading_rad):.0f}°; spawned at ({start[0]:.1f}, {start[1]:.1f}) m, "
                          f"{spec.distance_m:g} m away, course {_compass_deg(course):.0f}° at {spec.speed_mps:g} m/s "
                          f"(own speed assumed {own_speed:.2f} m/s)")

    # ------------------------------------------------------------ radar
    def scan(self, own: OwnPose, n_beams: int | None = None) -> np.ndarray:
        """Ranges (beams,) along body angles i·2π/beams CCW from the bow; no return reads range_m."""
        centres, radii, active = self.circles()
        return cast_radar(own.xy, own.heading_rad, centres, radii, n_beams or self.radar.beams, self.radar.range_m,
                          active)[0]

    def truth_sample(self) -> dict:
        """The vessels now, as ``usv-sim-world`` publishes them each scan on its truth key
        (docs/scenario-file.md): ``{"t", "obstacles": [{"id", "x", "y", "radius_m"}]}``, local ENU,
        the vessels that are out (an encounter before its trigger is not)."""
        return {"t": self.t_s, "obstacles": [{"id": o.id, "x": float(o.xy[0]), "y": float(o.xy[1]),
                                              "radius_m": o.radius_m} for o in self.obstacles if o.active]}

    # ------------------------------------------------------------ record
    def record(self) -> dict:
        """Everything a plot of the run needs (Figure 21), JSON-ready; see docs/scenario-file.md."""
        sc = self.scenario
        obstacles = []
        for o in self.obstacles:
            spec = o.spec
            item = {"id": o.id, "kind": "constant" if isinstance(spec, ResolvedConstant) else "encounter",
                    "behaviour": o.behaviour.name, "radius_m": o.radius_m, "speed_mps": spec.speed_mps,
                    "course_deg": None if not math.isfinite(o.course_rad) else _compass_deg(o.course_rad),
                    "start_time_s": None if not math.isfinite(o.t0) else o.t0,
                    "track": [list(p) for p in o.track], "closest_approach": o.closest.best}
            if isinstance(spec, ResolvedEncounter):
                item["encounter"] = spec.encounter
                item["trigger"] = {"x": spec.trigger_xy[0], "y": spec.trigger_xy[1],
                                   "radius_m": spec.trigger_radius_m,
                                   "fired_at_s": None if o.trigger is None else o.trigger["t_s"],
                                   **({} if o.trigger is None else {k: v for k, v in o.trigger.items() if k != "t_s"})}
            obstacles.append(item)
        return {
            "scenario": sc.source, "mission": sc.mission_path,
            "origin": None if sc.origin is None else list(sc.origin),
            "radar": {"beams": sc.radar.beams, "range_m": sc.radar.range_m, "rate_hz": sc.radar.rate_hz,
                      "frame_id": sc.radar.frame_id},
            "wind": {"speed_mps": sc.wind.speed_mps, "towards_deg": sc.wind.towards_deg},
            "start_time_s": self.start_time_s, "end_time_s": self.t_s,
            "buoys": [{"id": bid, "x": float(xy[0]), "y": float(xy[1]), "radius_m": sc.buoy_radius_m,
                       "closest_approach": c.best}
                      for bid, xy, c in zip(sc.buoy_ids, self.buoy_xy, self.buoy_closest)],
            "own_track": [list(p) for p in self.own_track],
            "obstacles": obstacles,
            "events": [{"t_s": e.t_s, "kind": e.kind, "id": e.obstacle_id, "message": e.message} for e in self.events],
        }

    def summary(self) -> list[str]:
        """One line per obstacle and buoy: trigger and closest approach."""
        out = []
        for o in self.obstacles:
            if isinstance(o.spec, ResolvedEncounter) and not o.fired:
                out.append(f"{o.id}: {o.spec.encounter} trigger at ({o.spec.trigger_xy[0]:g}, "
                           f"{o.spec.trigger_xy[1]:g}) m never fired")
                continue
            b = o.closest.best
            if b is None:
                out.append(f"{o.id}: never active")
            else:
                out.append(f"{o.id}: closest approach {b['surface_m']:.2f} m to its surface "
                           f"({b['centre_m']:.2f} m centre to centre) at t = {b['t_s']:.1f} s")
        for bid, c in zip(self.scenario.buoy_ids, self.buoy_closest):
            if c.best is not None:
                out.append(f"buoy {bid}: closest approach {c.best['surface_m']:.2f} m to its surface at "
                           f"t = {c.best['t_s']:.1f} s")
        return out
