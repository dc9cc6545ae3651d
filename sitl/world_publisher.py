"""The world simulator's shell: the vehicle link, the vehicle clock, the radar scans published.

:class:`WorldSim` reads the own ship's pose over MAVLink from any vehicle (the mock
autopilot or ArduRover SITL) through :class:`runtime.link.VehicleLink` — a second GCS-class
peer that never sends RC —, places the scenario around the origin, advances the
:class:`~sitl.world_truth.World` and publishes each scan as a ROS 2 LaserScan
(:func:`runtime.laserscan.encode_laserscan`; the wire format is in ``docs/interfaces.md``),
optionally through the radar faults of :mod:`sitl.radar_faults`.

Time: the world runs on the **vehicle's clock** (``time_boot_ms``). A scan is due at every
multiple of ``1/rate_hz`` seconds of vehicle time; it is computed for exactly that instant
(obstacles advanced to it, the own ship's newest pose carried to it with its velocity and
yaw rate, at most :data:`MAX_POSE_EXTRAPOLATION_S`) and stamped with it. A sped-up
simulation therefore gets 10 scans per simulated second, like a real boat. While the
vehicle's heartbeat is lost nothing is published; a stale pose skips that scan; a vehicle
clock that goes back (a reboot) leaves the world's own time running forward.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from runtime import conventions as cv
from runtime.laserscan import encode_laserscan
from runtime.link import VehicleLink
from runtime.radar_input import to_jsonable
from sitl.radar_faults import RadarFaultModel, RadarFaults
from sitl.scenario_model import ResolvedEncounter, ResolvedScenario, Scenario
from sitl.world_truth import OwnPose, World

HEARTBEAT_LOST_S = 2.0
MAX_POSE_EXTRAPOLATION_S = 0.5
"""A scan is computed only from a position and an attitude at most this far (vehicle time)
from the scan's instant."""
MAX_CATCH_UP_S = 1.0
"""When the vehicle clock runs ahead by more than this (a pause, a returning link), the
missed scans are skipped rather than published in a burst."""
HOME_WAIT_S = 3.0
"""Wall seconds to wait for HOME_POSITION when no file names an origin."""


class WorldSim:
    """The world simulator on an opened link and publisher (``publisher.put(bytes)``)."""

    def __init__(self, scenario: Scenario, link: VehicleLink, publisher, *, duration_s: float | None = None,
                 quiet: bool = False, out=print, err=None, clock=time.monotonic,
                 radar_faults: RadarFaults | None = None, truth_publisher=None,
                 start_on_way_mps: float | None = None):
        self.scenario = scenario
        self.start_on_way_mps = start_on_way_mps
        """The world waits, its vessels at their start positions, until the boat first makes this
        speed over ground, and starts then; None: it runs from the vehicle's first position."""
        self.way_made = start_on_way_mps is None
        self.truth_publisher = truth_publisher
        """Where each scan's truth goes (``put(bytes)``, JSON :meth:`World.truth_sample`), or None."""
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
        pose = tel.pose_at(t, self.origin, MAX_POSE_EXTRAPOLATION_S)
        return None if pose is None else OwnPose(*pose, tel.vx_mps, tel.vy_mps)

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
                          f"the world's time keeps running forward; telemetry requested again")
            link.request_telemetry()   # a restarted autopilot has forgotten the message rates asked for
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
        pose = self._pose_at(t_vehicle)
        if not self.way_made and pose is not None and math.hypot(pose.vx_mps, pose.vy_mps) >= self.start_on_way_mps:
            self.way_made = True
            next_k = self.next_k
            self.begin(self.origin, self.origin_source, t_vehicle)
            self.next_k = next_k   # this scan is being published now
            self.say(t_vehicle, f"the boat makes way ({math.hypot(pose.vx_mps, pose.vy_mps):.1f} m/s): the world "
                                "starts")
        world = self.world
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
        if self.way_made:   # else the world waits for the boat, its vessels at their start positions
            for event in world.advance(t_world, pose):
                self.say(event.t_s, event.message)
        if self.truth_publisher is not None:
            self.truth_publisher.put(json.dumps(world.truth_sample(), separators=(",", ":")).encode())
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
                                     f"{c['bursts']} bursts, {c['clutter_spots']} sea-clutter spots")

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
