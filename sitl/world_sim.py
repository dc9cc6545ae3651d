"""``usv-sim-world``: the simulated world around a MAVLink boat — buoys, obstacle vessels, radar.

It reads the own ship's pose over MAVLink from any vehicle (the mock autopilot or ArduRover
SITL), moves the scenario's obstacle vessels, fires its scripted encounters, ray-casts the
radar (:func:`sitl.radar.cast_radar`) and publishes ROS 2 LaserScans over Zenoh
(:func:`runtime.laserscan.encode_laserscan`, DESIGN.md "Radar scans over Zenoh").

Two parts:

* :class:`World`, the pure core: obstacle states, triggers, ``advance(t_s, own) -> events``,
  ``scan(own) -> ranges`` and the record (tracks, trigger times, closest approaches). No
  sockets, no clocks: tests drive it by hand.
* :class:`WorldSim` and :func:`main`, the shell: the MAVLink link (a second GCS-class peer,
  system 254, that never sends RC), the Zenoh publisher, the vehicle clock, the signals.

Time (DESIGN.md "Time"): the world runs on the **vehicle's clock** (``time_boot_ms``). A scan
is due at every multiple of ``1/rate_hz`` seconds of vehicle time; it is computed for exactly
that instant (obstacles advanced to it, the own ship's newest pose carried to it with its
velocity and yaw rate, at most :data:`MAX_POSE_EXTRAPOLATION_S`) and stamped with it. A
sped-up simulation therefore gets 10 scans per simulated second, like a real boat.

Faults:

=================================  ========================================================
vehicle heartbeat lost > 2 s       publishes nothing (never a stale pose), says so once,
                                   resumes when the heartbeat returns
position/attitude older than       that scan is skipped (a warning once until fresh again)
``MAX_POSE_EXTRAPOLATION_S``
vehicle clock jumps back (reboot)  warns; the world's own time keeps running forward
SIGINT / SIGTERM                   stops, writes the record, exits 0
=================================  ========================================================

Exit codes: 0 stopped (duration reached or a signal); 2 bad scenario file or arguments;
3 the vehicle never answered (no heartbeat or no usable position in time).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime import conventions as cv
from runtime.laserscan import encode_laserscan
from runtime.link import LinkConfig, LinkError, VehicleLink
from runtime.radar_input import DEFAULT_RADAR_KEY, open_session, to_jsonable
from sitl.radar_faults import RadarFaultModel, RadarFaults
from sitl.radar import cast_radar
from sitl.scenario import (
    MIN_ASSUMED_OWN_SPEED_MPS, ResolvedConstant, ResolvedEncounter, ResolvedScenario, Scenario,
    ScenarioError, load_scenario,
)
from sitl.world import collision_course_start, encounter_course

EXIT_OK, EXIT_BAD_INPUT, EXIT_VEHICLE = 0, 2, 3
SOURCE_SYSTEM = 254
"""A second GCS-class MAVLink peer (the runtime is 255): ArduPilot's RC-override rules concern
SYSID_MYGCS only, and this program never sends RC anyway."""
HEARTBEAT_LOST_S = 2.0
MAX_POSE_EXTRAPOLATION_S = 0.5
"""A scan is computed only from a position and an attitude at most this far (vehicle time)
from the scan's instant."""
MAX_CATCH_UP_S = 1.0
"""When the vehicle clock runs ahead by more than this (a pause, a returning link), the
missed scans are skipped rather than published in a burst."""
CLOSEST_APPROACH_REPORT_M = 2.0
"""A closest approach is announced once the obstacle is this much farther than at its closest."""
HOME_WAIT_S = 3.0
"""Wall seconds to wait for HOME_POSITION when no file names an origin."""


# =========================================================================== the pure core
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
    """``trigger`` (an encounter spawned), ``spawn_failed``, ``closest_approach``."""
    obstacle_id: str
    message: str


def _compass_deg(heading_enu_rad: float) -> float:
    """ENU heading → compass degrees in [0, 360) (clockwise from north), for people."""
    return math.degrees(float(cv.heading_enu_to_ned(heading_enu_rad))) % 360.0


def _closest_on_segment(rel0: np.ndarray, rel1: np.ndarray) -> tuple[float, float]:
    """(s in [0, 1], distance) minimising |rel0 + s·(rel1 − rel0)|: motion linear between ticks."""
    d = rel1 - rel0
    dd = float(d @ d)
    s = 0.0 if dd <= 0.0 else min(1.0, max(0.0, -float(rel0 @ d) / dd))
    return s, float(np.linalg.norm(rel0 + s * d))


def _segment_enters(p0: np.ndarray | None, p1: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    """Whether the own ship's path from ``p0`` to ``p1`` comes within ``radius`` of ``centre``."""
    if p0 is None:
        return float(np.linalg.norm(p1 - centre)) <= radius
    return _closest_on_segment(p0 - centre, p1 - centre)[1] <= radius


class _Closest:
    """Running closest approach of one object to the own ship, with linear interpolation between ticks."""

    def __init__(self, radius_m: float):
        self.radius_m = radius_m
        self.best: dict | None = None
        self.reported = False
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, own_xy, object_xy)

    def update(self, t: float, own_xy: np.ndarray, obj_xy: np.ndarray) -> float:
        if self._prev is None:
            s, centre = 0.0, float(np.linalg.norm(obj_xy - own_xy))
            t_c, own_c, obj_c = t, own_xy, obj_xy
        else:
            t0, own0, obj0 = self._prev
            s, centre = _closest_on_segment(obj0 - own0, obj_xy - own_xy)
            t_c, own_c, obj_c = t0 + s * (t - t0), own0 + s * (own_xy - own0), obj0 + s * (obj_xy - obj0)
        if self.best is None or centre < self.best["centre_m"]:
            self.best = {"t_s": float(t_c), "centre_m": centre, "surface_m": centre - self.radius_m,
                         "own_xy": [float(own_c[0]), float(own_c[1])],
                         "object_xy": [float(obj_c[0]), float(obj_c[1])]}
            self.reported = False
        self._prev = (t, own_xy.copy(), obj_xy.copy())
        return float(np.linalg.norm(obj_xy - own_xy))


class _Obstacle:
    def __init__(self, spec: ResolvedConstant | ResolvedEncounter, start_time_s: float):
        self.spec = spec
        self.id = spec.id
        self.radius_m = spec.radius_m
        self.track: list[tuple[float, float, float]] = []
        self.closest = _Closest(spec.radius_m)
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

    def move_to(self, t: float) -> None:
        if self.active:
            self.xy = self.xy0 + self.v * (t - self.t0)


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
        self.buoy_closest = [_Closest(scenario.buoy_radius_m) for _ in range(len(self.buoy_xy))]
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
            if isinstance(o.spec, ResolvedEncounter) and not o.fired and _segment_enters(
                    self._prev_own, own_xy, np.array(o.spec.trigger_xy), o.spec.trigger_radius_m):
                events.append(self._fire(o, t, own))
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

    # ------------------------------------------------------------ record
    def record(self) -> dict:
        """Everything a plot of the run needs (Figure 21), JSON-ready; see docs/scenario-file.md."""
        sc = self.scenario
        obstacles = []
        for o in self.obstacles:
            spec = o.spec
            item = {"id": o.id, "kind": "constant" if isinstance(spec, ResolvedConstant) else "encounter",
                    "radius_m": o.radius_m, "speed_mps": spec.speed_mps,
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


# =========================================================================== the shell
class Interrupted(BaseException):
    """SIGINT/SIGTERM; a BaseException so that no ``except Exception`` guard swallows it."""


class WorldSim:
    """The world simulator on an opened link and publisher (``publisher.put(bytes)``)."""

    def __init__(self, scenario: Scenario, link: VehicleLink, publisher, *, duration_s: float | None = None,
                 quiet: bool = False, out=print, err=None, clock=time.monotonic,
                 radar_faults: RadarFaults | None = None):
        self.scenario = scenario
        self.radar_faults = RadarFaultModel(radar_faults, scenario.radar.range_m) if radar_faults and radar_faults.any \
            else None
        self.link = link
        self.publisher = publisher
        self.duration_s = duration_s if duration_s is not None else scenario.duration_s
        self.quiet = quiet
        self.out = out
        self.err = err or (lambda text: print(text, file=sys.stderr, flush=True))
        self.clock = clock
        self.world: World | None = None
        self.resolved: ResolvedScenario | None = None
        self.origin: tuple[float, float] | None = None
        self.origin_source: str | None = None
        self.period_s = scenario.radar.period_s
        self.rate_hz = scenario.radar.rate_hz
        self.next_k: int | None = None
        self.published = 0
        self.skipped_stale = 0
        self.lost = False
        self.lost_since_wall: float | None = None
        self.outages: list[dict] = []
        self.stale_warned = False
        self.clock_offset_s = 0.0
        self.last_vehicle_s: float | None = None
        self.last_clock_change_wall: float | None = None
        self.clock_stall_warned = False
        self.stop_requested: str | None = None

    # ------------------------------------------------------------ output
    def say(self, t: float | None, text: str) -> None:
        if not self.quiet:
            stamp = f"{t:8.1f} s" if t is not None else "    --    "
            self.out(f"[{stamp}] {text}")

    def warn(self, t: float | None, text: str) -> None:
        stamp = f"{t:8.1f} s" if t is not None else "    --    "
        self.err(f"[{stamp}] warning: {text}")

    # ------------------------------------------------------------ start
    def start(self, connect_timeout_s: float = 60.0, position_timeout_s: float = 120.0) -> None:
        link = self.link
        link.wait_heartbeat(connect_timeout_s)
        self.say(None, f"vehicle system {link.target_system} found; waiting for a usable position")
        link.request_telemetry()
        link.wait_position(position_timeout_s)
        tel = link.telemetry
        origin, source = self.scenario.origin, self.scenario.origin_source
        if origin is None:
            deadline = self.clock() + HOME_WAIT_S
            last_request = self.clock()
            while tel.home is None and self.clock() < deadline:
                link.send_heartbeat()
                link.poll()
                if self.clock() - last_request > 1.0:
                    link.request_telemetry()
                    last_request = self.clock()
                time.sleep(0.01)
            if tel.home is not None:
                origin, source = tel.home, "vehicle home"
            else:
                origin, source = (tel.lat_deg, tel.lon_deg), "the boat's first position"
                self.warn(tel.boot_s, "no HOME_POSITION from the vehicle: the local origin is the boat's first "
                                      "position (as the runtime does without a home)")
        elif tel.home is not None and self.scenario.file_origin is not None and \
                (self.scenario.mission is None or self.scenario.mission.origin is None):
            dx, dy = cv.geodetic_to_enu(*tel.home, *origin)
            if math.hypot(dx, dy) > 1.0:
                self.warn(tel.boot_s, f"the scenario's origin is {math.hypot(dx, dy):.1f} m from the vehicle's "
                                      f"home; a runtime whose mission has no origin uses the home, so it will "
                                      f"see the buoys elsewhere")
        t0 = float(tel.boot_s)
        self.begin(origin, source, t0)
        rc = self.scenario.radar
        n_enc = sum(isinstance(o, ResolvedEncounter) for o in self.resolved.obstacles)
        self.say(t0, f"world from {self.scenario.source}: {len(self.resolved.buoy_ids)} buoys, "
                     f"{len(self.resolved.obstacles)} obstacles ({n_enc} triggered); origin "
                     f"{self.origin[0]:.7f}, {self.origin[1]:.7f} ({source}); {rc.beams}-beam scans to "
                     f"{rc.range_m:g} m at {rc.rate_hz:g} Hz of vehicle time")

    def begin(self, origin: tuple[float, float], source: str, t0: float) -> None:
        """Place the scenario around ``origin`` and start the world at vehicle time ``t0``
        (:meth:`start` does this once the vehicle is there)."""
        self.origin, self.origin_source = (float(origin[0]), float(origin[1])), source
        self.resolved = self.scenario.resolve(*self.origin)
        self.world = World(self.resolved, start_time_s=t0)
        self.next_k = math.ceil(t0 * self.rate_hz - 1e-9)
        self.last_vehicle_s, self.last_clock_change_wall = t0, self.clock()

    # ------------------------------------------------------------ one iteration
    def _pose_at(self, t: float) -> OwnPose | None:
        tel = self.link.telemetry
        if not tel.has_fix or tel.heading_rad is None or tel.position_boot_s is None or tel.attitude_boot_s is None:
            return None
        dtp, dta = t - tel.position_boot_s, t - tel.attitude_boot_s
        if abs(dtp) > MAX_POSE_EXTRAPOLATION_S or abs(dta) > MAX_POSE_EXTRAPOLATION_S:
            return None
        x, y = cv.geodetic_to_enu(tel.lat_deg, tel.lon_deg, *self.origin)
        return OwnPose(float(x) + tel.vx_mps * dtp, float(y) + tel.vy_mps * dtp,
                       float(cv.wrap_angle(tel.heading_rad + tel.yaw_rate_rps * dta)), tel.vx_mps, tel.vy_mps)

    def step(self) -> bool:
        """Poll the link and publish every scan that is due; False once the duration is reached."""
        link, world = self.link, self.world
        link.poll()
        link.send_heartbeat()
        wall = self.clock()
        vt = link.vehicle_time_s()

        # heartbeat watchdog: nothing is published while the vehicle is not known to be there
        age = link.heartbeat_age_s()
        if age > HEARTBEAT_LOST_S:
            if not self.lost:
                self.lost, self.lost_since_wall = True, wall - age
                self.outages.append({"lost_at_s": vt, "resumed_at_s": None, "wall_s": None})
                self.warn(vt, f"vehicle heartbeat lost for {age:.1f} s: publishing no scans until it returns")
            return True
        if self.lost:
            self.lost = False
            gap = wall - self.lost_since_wall
            self.outages[-1].update(resumed_at_s=vt, wall_s=gap)
            self.warn(vt, f"vehicle heartbeat back after {gap:.1f} s: publishing scans again")

        if vt is None:
            return True
        if vt != self.last_vehicle_s:
            if self.clock_stall_warned:
                self.say(vt, "vehicle clock running again")
            self.last_vehicle_s, self.last_clock_change_wall, self.clock_stall_warned = vt, wall, False
        elif not self.clock_stall_warned and wall - self.last_clock_change_wall > HEARTBEAT_LOST_S:
            self.clock_stall_warned = True
            self.warn(vt, f"no position or attitude from the vehicle for {wall - self.last_clock_change_wall:.1f} s "
                          f"(its clock stands still): no scans")

        t_next = self.next_k / self.rate_hz
        if vt < t_next - 1.0 - self.period_s:  # the vehicle clock went back: rebooted
            self.warn(vt, f"vehicle clock went back from {t_next - self.period_s:.1f} s to {vt:.1f} s (reboot?); "
                          f"the world's time keeps running forward")
            self.clock_offset_s = world.t_s - vt if world.t_s is not None else self.clock_offset_s
            self.next_k = math.ceil(vt * self.rate_hz - 1e-9)
            t_next = self.next_k / self.rate_hz
        if vt - t_next > MAX_CATCH_UP_S:
            self.next_k = math.floor(vt * self.rate_hz + 1e-9)
            t_next = self.next_k / self.rate_hz

        while t_next <= vt + 1e-9:
            self.next_k += 1
            self._tick(t_next)
            t_next = self.next_k / self.rate_hz
        world_time = (world.t_s if world.t_s is not None else world.start_time_s)
        return self.duration_s is None or world_time - world.start_time_s < self.duration_s - 1e-9

    def _tick(self, t_vehicle: float) -> None:
        world = self.world
        pose = self._pose_at(t_vehicle)
        if pose is None:
            self.skipped_stale += 1
            if not self.stale_warned:
                self.stale_warned = True
                self.warn(t_vehicle, "no position/attitude within "
                                     f"{MAX_POSE_EXTRAPOLATION_S:g} s of the scan time: skipping scans")
            return
        if self.stale_warned:
            self.stale_warned = False
            self.say(t_vehicle, "fresh pose again: scanning")
        t_world = t_vehicle + self.clock_offset_s
        if world.t_s is not None and t_world < world.t_s:
            return
        for event in world.advance(t_world, pose):
            self.say(event.t_s, event.message)
        rc = self.scenario.radar

        def encode(ranges, stamp):
            return encode_laserscan(ranges, 0.0, 2 * math.pi / len(ranges), 0.0, rc.range_m, stamp, rc.frame_id)

        if self.radar_faults is None:
            payload = encode(world.scan(pose), t_vehicle)
        else:
            n = self.radar_faults.beam_count(t_world - world.start_time_s, rc.beams)
            payload = self.radar_faults.apply(t_vehicle, world.scan(pose, n), encode)
        if payload is not None:
            self.publisher.put(payload)
            self.published += 1

    # ------------------------------------------------------------ run
    def run(self, idle_sleep_s: float = 0.002) -> None:
        while self.stop_requested is None and self.step():
            time.sleep(idle_sleep_s)
        if self.stop_requested is None:
            self.say(self.world.t_s, f"duration of {self.duration_s:g} s reached")
        else:
            self.say(self.world.t_s, f"stopped by {self.stop_requested}")
        for line in self.world.summary():
            self.say(self.world.t_s, line)
        self.say(self.world.t_s, f"{self.published} scans published")
        if self.radar_faults is not None:
            c = self.radar_faults.counts
            self.say(self.world.t_s, f"radar faults ({self.radar_faults.faults.describe()}): {c['dropped']} dropped, "
                                     f"{c['frozen']} frozen, {c['nan']} all-NaN, {c['spurious']} with false returns, "
                                     f"{c['bursts']} bursts")

    def record(self) -> dict:
        rec = self.world.record() if self.world is not None else {"scenario": self.scenario.source}
        rec.update(origin_source=self.origin_source, scans_published=self.published,
                   scans_skipped_stale=self.skipped_stale, link_outages=self.outages,
                   vehicle_system=self.link.target_system, stopped_by=self.stop_requested,
                   radar_faults=None if self.radar_faults is None else {
                       "settings": self.radar_faults.faults.describe(), **self.radar_faults.counts})
        return rec


def write_record(path: Path, record: dict) -> None:
    """Write the record as JSON, atomically (a temporary file renamed over ``path``)."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(to_jsonable(record), f, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)


# =========================================================================== CLI
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-sim-world",
                                 description="The simulated world (buoys, obstacle vessels, radar) around a MAVLink "
                                             "boat: publishes LaserScans over Zenoh on the vehicle's clock.",
                                 epilog=__doc__[__doc__.index("Exit codes"):],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", required=True, type=Path, help="scenario YAML (see docs/scenario-file.md)")
    ap.add_argument("--link", required=True, help="pymavlink connection string of the vehicle, e.g. "
                                                  "udpin:127.0.0.1:14551 or tcp:127.0.0.1:5762")
    ap.add_argument("--zenoh-connect", action="append", default=[], metavar="EP", help="e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--zenoh-listen", action="append", default=[], metavar="EP")
    ap.add_argument("--zenoh-config", type=Path, help="a standard Zenoh JSON5 config file")
    ap.add_argument("--radar-key", default=DEFAULT_RADAR_KEY, help="default %(default)s")
    ap.add_argument("--radar-faults", default="", metavar="SPEC",
                    help="inject radar faults, e.g. dropout=0.2,freeze=0.01+2,nan=0.01+1,spurious=0.01+1,beams=60+720 "
                         "(see sitl/radar_faults.py)")
    ap.add_argument("--record", type=Path, help="write tracks, trigger times and closest approaches here (JSON)")
    ap.add_argument("--duration", type=float, metavar="S",
                    help="stop after S seconds of vehicle time (default: the scenario's duration_s, else run until "
                         "SIGINT/SIGTERM)")
    ap.add_argument("--connect-timeout", type=float, default=60.0, help="seconds to wait for the vehicle")
    ap.add_argument("--position-timeout", type=float, default=120.0, help="seconds to wait for a usable position")
    ap.add_argument("--quiet", action="store_true", help="no progress lines (warnings still go to stderr)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"usv-sim-world: --duration: expected a positive number of seconds, got {args.duration}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        radar_faults = RadarFaults.parse(args.radar_faults)
    except ValueError as exc:
        print(f"usv-sim-world: --radar-faults: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        session = open_session(args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
    except Exception as exc:  # zenoh raises its own ZError for bad endpoints and config files
        print(f"usv-sim-world: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    link = publisher = None
    sim = None
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = {}
    starting = [True]

    def on_signal(signum, _frame):
        name = signal.Signals(signum).name
        if sim is not None:
            sim.stop_requested = name
        if starting[0]:
            raise Interrupted(name)

    try:
        if in_main_thread:
            for s in (signal.SIGINT, signal.SIGTERM):
                previous[s] = signal.signal(s, on_signal)
        publisher = session.declare_publisher(args.radar_key)
        telemetry_hz = max(10.0, 2.0 * scenario.radar.rate_hz)
        link = VehicleLink(args.link, LinkConfig(source_system=SOURCE_SYSTEM, telemetry_rate_hz=telemetry_hz))
        sim = WorldSim(scenario, link, publisher, duration_s=args.duration, quiet=args.quiet,
                       out=lambda text: print(text, flush=True), radar_faults=radar_faults)
        try:
            sim.start(args.connect_timeout, args.position_timeout)
        except LinkError as exc:
            print(f"usv-sim-world: {exc}", file=sys.stderr)
            return EXIT_VEHICLE
        except ScenarioError as exc:
            print(exc, file=sys.stderr)
            return EXIT_BAD_INPUT
        finally:
            starting[0] = False
        sim.say(None, f"publishing on {args.radar_key!r}")
        sim.run()
        return EXIT_OK
    except Interrupted as exc:
        print(f"usv-sim-world: interrupted by {exc} before the world started", file=sys.stderr)
        return EXIT_OK
    finally:
        if args.record is not None and sim is not None:
            try:
                write_record(args.record, sim.record())
                if not args.quiet:
                    print(f"record written to {args.record}", flush=True)
            except OSError as exc:
                print(f"usv-sim-world: cannot write the record {args.record}: {exc}", file=sys.stderr)
        for s, handler in previous.items():
            signal.signal(s, handler)
        if publisher is not None:
            try:
                publisher.undeclare()
            except Exception:
                pass
        if link is not None:
            link.close()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
