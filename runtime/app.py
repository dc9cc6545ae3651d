"""``usv-runtime``: fly a buoy-inspection mission on a MAVLink boat.

The imperative shell around the decide-and-encode unit: mission file → checked ONNX
policies → Zenoh radar subscription → MAVLink vehicle (heartbeat, position, MANUAL,
optional arming) → a control loop paced by the vehicle's clock at the policies'
control period → RC overrides → HOLD at the end.

Safety behaviour (each is logged and published on the status key):

=================================  =========================================================
situation                          what the runtime does
=================================  =========================================================
vehicle link silent > 2 s          stops sending overrides (ArduRover releases them after
(no message of any kind; vehicle   RC_OVERRIDE_TIME and its own failsafe acts), keeps the
time, at least 0.5 s wall)         mission state; when messages return it re-requests
                                   telemetry, re-confirms MANUAL (and re-arms with
                                   ``--arm``) and goes on; exit code 4 after
                                   ``--link-lost-timeout``
autopilot restarted (its clock     as above, and the mission clock carries on from where it
went back by > 1 s)                was (time_boot_ms restarts at 0 after a reboot)
radar stale > 1 s (vehicle time)   *blind*: throttle to neutral and rudder amidships (the
                                   boat coasts to a stop) until scans are fresh again; the
                                   keep-out still turns it off a known buoy
no valid position                  waits with throttle neutral, does not steer
non-finite policy output           rudder amidships for that tick, a fault logged
SIGINT / SIGTERM                   releases the overrides, requests HOLD, exits 130 / 143
mission complete                   releases the overrides, requests HOLD, exits 0
runtime killed, restarted with     reads its ``--log``: same origin and home, buoys already
``--resume``                       inspected skipped, θ_total of the current buoy kept
=================================  =========================================================

Exit codes: 0 mission completed; 2 bad mission file, policy files or signing key file; 3 vehicle refused
(no heartbeat, no position, mode or arming refused); 4 vehicle link lost; 130/143
interrupted.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import signal
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

from runtime import conventions as cv
from runtime.actuation import RudderFilter
from runtime.decide import BoatState, DecideAndEncode, DecideConfig, MissionPlan, RadarScan
from runtime.link import ARDUROVER_MODES, LinkConfig, LinkError, VehicleLink
from runtime.mission import MissionError, load_mission
from runtime.policy import PolicyFileError, control_period_s, default_models_dir, load_policies

EXIT_OK, EXIT_BAD_INPUT, EXIT_VEHICLE, EXIT_LINK_LOST = 0, 2, 3, 4
LINK_LOST_S = 2.0
"""Vehicle seconds without any message from the vehicle before it counts as lost."""
LINK_LOST_MIN_WALL_S = 0.5
"""… and never less than this many wall seconds (a simulator at --speedup 5 must not call a
0.4 s hiccup of a loaded computer a lost link)."""
RADAR_STALE_S = 1.0
SCAN_STAMP_WINDOW_S = 30.0
SCAN_STAMP_AHEAD_S = 1.0
"""A scan stamped between 30 s before and 1 s after the vehicle clock's now is taken to be on
the vehicle clock, and its age is measured from its stamp (a ROS/Unix-time stamp is ~1.7e9 s:
never in that window; such scans are aged by arrival × the measured clock rate)."""


class ResumeError(ValueError):
    """The log given to --resume cannot be continued (missing, another mission, no start)."""


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def resume_state_from_records(records, mission_sha256: str, source: str = "the log") -> dict:
    """The state to continue from, out of a runtime log's records (oldest first): the last
    ``mission_start`` record (origin, home) and the ``progress`` of the last tick after it.
    Returns ``{"complete": True}`` when that run ended with the mission complete."""
    start_i = None
    for i, r in enumerate(records):
        if isinstance(r, dict) and isinstance(r.get("mission_start"), dict):
            start_i = i
    if start_i is None:
        raise ResumeError(f"{source} holds no mission start record: nothing to resume")
    start = records[start_i]["mission_start"]
    if start.get("mission_sha256") != mission_sha256:
        raise ResumeError(f"{source} is the log of another mission file (sha256 {str(start.get('mission_sha256'))[:12]}…, "
                          f"this one is {mission_sha256[:12]}…): refusing to resume it")
    progress, t_last = None, None
    for r in records[start_i + 1:]:
        if not isinstance(r, dict):
            continue
        if isinstance(r.get("progress"), dict):
            progress, t_last = r["progress"], r.get("t")
        if r.get("exit_code") == EXIT_OK:
            return {"complete": True}
    try:
        origin = (float(start["origin"][0]), float(start["origin"][1]))
        home_xy = (float(start["home_xy"][0]), float(start["home_xy"][1]))
    except (KeyError, TypeError, ValueError, IndexError):
        raise ResumeError(f"{source}: the mission start record lacks a valid origin and home") from None
    return {"complete": False, "origin": origin, "home_xy": home_xy, "progress": progress, "t": t_last}


def read_resume_state(log_path: Path, mission_sha256: str) -> dict:
    """:func:`resume_state_from_records` of a JSON-lines log file; a line cut short by a kill is skipped."""
    try:
        text = Path(log_path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise ResumeError(f"cannot read the log {log_path} to resume from: {e.strerror or e}") from None
    records = []
    for line in text.splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return resume_state_from_records(records, mission_sha256, source=str(log_path))


class Interrupted(BaseException):
    """SIGINT/SIGTERM as an exception. A BaseException, like KeyboardInterrupt, so that the
    ``except Exception`` guards around frame decoding never swallow a stop request."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class ClockRate:
    """Vehicle-clock seconds per wall second, from recent (wall, vehicle) pairs (1.0 until known)."""

    def __init__(self, window_s: float = 3.0):
        self.samples: deque[tuple[float, float]] = deque()
        self.window_s = window_s

    def add(self, wall_s: float, vehicle_s: float) -> None:
        if self.samples and vehicle_s < self.samples[-1][1] - 1.0:
            self.samples.clear()  # vehicle rebooted
        elif self.samples and vehicle_s <= self.samples[-1][1]:
            return                # a late packet: the clock did not go back
        self.samples.append((wall_s, vehicle_s))
        while len(self.samples) > 2 and wall_s - self.samples[0][0] > self.window_s:
            self.samples.popleft()

    @property
    def rate(self) -> float:
        if len(self.samples) < 2 or self.samples[-1][0] - self.samples[0][0] < 0.5:
            return 1.0
        (w0, v0), (w1, v1) = self.samples[0], self.samples[-1]
        return max((v1 - v0) / (w1 - w0), 1e-3)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-runtime", description="Fly a buoy-inspection mission on a MAVLink boat.",
                                 epilog=__doc__[__doc__.index("Exit codes"):], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", required=True, type=Path, help="mission YAML (see docs/mission-file.md)")
    ap.add_argument("--link", help="pymavlink connection string (udp:, udpin:, udpout:, tcp:, serial device); "
                                   "none: the embedded simulator")
    ap.add_argument("--arm", action="store_true", help="arm the vehicle after switching to MANUAL")
    ap.add_argument("--zenoh-connect", action="append", default=[], metavar="EP", help="e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--zenoh-listen", action="append", default=[], metavar="EP")
    ap.add_argument("--zenoh-config", type=Path, help="a standard Zenoh JSON5 config file")
    ap.add_argument("--radar-key", default="usv/radar/scan")
    ap.add_argument("--status-key", default="usv/runtime/status")
    ap.add_argument("--models", type=Path, help="policy folder (default: the shipped models/)")
    ap.add_argument("--log", type=Path, help="JSON-lines log of every tick and event (appended to)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the interrupted mission recorded in --log (same mission file): same origin "
                         "and home, buoys already inspected skipped, the current buoy's θ_total kept")
    ap.add_argument("--source-system", type=int, default=255, help="our MAVLink system id (SYSID_MYGCS)")
    ap.add_argument("--target-system", type=int, help="only accept this vehicle system id (default: first heard)")
    ap.add_argument("--signing-key", type=Path, metavar="FILE",
                    help="MAVLink 2 signing: sign everything sent, ignore vehicle packets not signed with this key. "
                         "FILE holds 64 hex digits or a passphrase (key = SHA-256 of it, as MAVProxy's "
                         "'signing setup'); see docs/security.md")
    ap.add_argument("--steering-channel", type=int, default=1)
    ap.add_argument("--throttle-channel", type=int, default=3)
    ap.add_argument("--pwm", help="RC PWM min,trim,max in µs for both channels (default: the vehicle's "
                                  "RCn_MIN/TRIM/MAX, else 1000,1500,2000)")
    ap.add_argument("--cruise-throttle", type=float, default=LinkConfig.cruise_throttle,
                    help="normalised throttle during the mission (default %(default)s → 1550 µs, ≈ 2 m/s on "
                         "ArduPilot's SITL motorboat)")
    ap.add_argument("--rudder-filter", type=float, metavar="TAU_S",
                    help="first-order low-pass on the rudder command, seconds (default 0 = none; 0.6 for a hull "
                         "that turns without lag, such as ArduPilot's SITL motorboat: see runtime/actuation.py)")
    ap.add_argument("--steering-lag", type=float, metavar="S",
                    help="the boat's steering lag in seconds, which the keep-out allows for when it turns the boat "
                         "off a known buoy (docs/runtime.md); --rudder-filter is added to it (default 0.8, our "
                         "hull's yaw time constant; 0 with the embedded --hull ardurover, which turns without lag)")
    ap.add_argument("--override-timeout", type=float, metavar="S",
                    help="set the vehicle's RC_OVERRIDE_TIME to S seconds at start-up (how long a link cut carries "
                         "the last rudder; ArduRover's default 3 s; the value stays stored on the vehicle). "
                         "Default: leave it, and warn above 1 s")
    ap.add_argument("--radar-timeout", type=float, default=30.0, help="seconds to wait for the first radar scan")
    ap.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for the vehicle")
    ap.add_argument("--position-timeout", type=float, default=120.0, help="seconds to wait for a usable position")
    ap.add_argument("--arm-timeout", type=float, default=90.0, help="seconds to retry arming")
    ap.add_argument("--link-lost-timeout", type=float, default=60.0, help="give up after the link is lost this long")
    ap.add_argument("--max-mission-time", type=float, default=1800.0, help="vehicle seconds before giving up")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    sim = ap.add_argument_group("embedded simulator (no --link)")
    sim.add_argument("--scenario", type=Path, help="world scenario (default: the scenario next to the mission "
                                                   "that flies it, else the mission's buoys and no traffic)")
    sim.add_argument("--speedup", type=float, help="simulation clock speed-up (default 5)")
    sim.add_argument("--hull", choices=("ours", "ardurover"), help="mock autopilot hull preset (default ours)")
    sim.add_argument("--out-dir", type=Path, help="folder for the mission PNG, log and figures (default out/)")
    sim.add_argument("--link-faults", metavar="SPEC", default="",
                     help="put the fault-injecting proxy on the MAVLink link, e.g. drop=0.1,delay_ms=100,jitter_ms=50,"
                          "cut=60+5 (vehicle seconds; see sitl/fault_proxy.py)")
    sim.add_argument("--radar-faults", metavar="SPEC", default="",
                     help="radar faults in the world simulator, e.g. dropout=0.2,nan=0.01+1 (see sitl/radar_faults.py)")
    return ap


class MissionRunner:
    """Runs one mission on an opened link; the loop's pure decisions live in DecideAndEncode."""

    def __init__(self, args, mission, policies, link: VehicleLink, radar=None, status=None, log=None,
                 out=print):
        self.args, self.mission, self.policies = args, mission, policies
        self.link, self.radar, self.status, self.log_file = link, radar, status, log
        self.out = out
        self.period_s = control_period_s(policies)
        self.rudder_filter = RudderFilter(args.rudder_filter or 0.0, self.period_s)
        self.clock_rate = ClockRate()
        self.faults: list[str] = []
        self.track: list[tuple[float, float, float, str]] = []
        self.summary: dict = {}
        self.plan = None
        self._last_progress = -math.inf
        self._poses: deque[BoatState] = deque(maxlen=200)   # every telemetry update: ~2 s at 100 Hz
        self._last_pose_boot_s: float | None = None
        self._last_scan_wall = -math.inf
        self.scan_age_wall_ms = None
        self.scan_stamp_s: float | None = None
        """The LaserScan header stamp of the scan the last tick used."""
        self.resume_state: dict | None = None
        self.mission_sha256: str | None = None
        self.decide: DecideAndEncode | None = None
        self.vt_offset_s = 0.0
        """Mission clock − vehicle clock: 0 until the autopilot restarts, then what carries the clock on."""
        self._last_vt: float | None = None
        self._reboots_seen = 0

    # ------------------------------------------------------------ helpers
    def log(self, record: dict) -> None:
        if self.log_file is not None:
            self.log_file.write(json.dumps(record, default=_json_default) + "\n")
            self.log_file.flush()

    def event(self, t: float | None, text: str) -> None:
        self.log({"t": t, "event": text})
        if not self.args.quiet:
            stamp = f"{t:7.1f} s" if t is not None else "   --   "
            self.out(f"[{stamp}] {text}")

    def mission_time_s(self) -> float | None:
        """The mission clock now: the vehicle clock, carried on across autopilot restarts."""
        boot = self.link.telemetry.boot_s
        return None if boot is None else boot + self.vt_offset_s

    def _boat_state(self, origin) -> BoatState | None:
        tel = self.link.telemetry
        if not tel.has_fix or tel.heading_rad is None or tel.boot_s is None:
            return None
        x, y = cv.geodetic_to_enu(tel.lat_deg, tel.lon_deg, *origin)
        # position and attitude come in separate messages, one of which may have been lost:
        # each is carried to the newest message's time by its own rates (0.5 s at most)
        dt_pos = min(max(tel.boot_s - (tel.position_boot_s if tel.position_boot_s is not None else tel.boot_s), 0.0), 0.5)
        dt_att = min(max(tel.boot_s - (tel.attitude_boot_s if tel.attitude_boot_s is not None else tel.boot_s), 0.0), 0.5)
        return BoatState(tel.boot_s + self.vt_offset_s, float(x) + tel.vx_mps * dt_pos, float(y) + tel.vy_mps * dt_pos,
                         float(cv.wrap_angle(tel.heading_rad + tel.yaw_rate_rps * dt_att)), tel.vx_mps, tel.vy_mps,
                         tel.yaw_rate_rps)

    def _scan(self, now_vehicle_s: float) -> RadarScan | None:
        if self.radar is None:
            return None
        latest = self.radar.latest()
        if latest is None:
            return None
        scan, received_wall = latest
        self._last_scan_wall = received_wall
        age_s = (time.monotonic() - received_wall) * self.clock_rate.rate
        stamp = now_vehicle_s - age_s
        # A radar stamped on the vehicle clock (the world simulator; a driver fed SYSTEM_TIME)
        # is timed by its stamp: arrival time is late by the telemetry's own link delay, and
        # the pose looked up for masking would lag the scan. Any other clock (ROS/Unix time):
        # timed by arrival.
        on_vehicle_clock = scan.stamp_s + self.vt_offset_s
        if -SCAN_STAMP_AHEAD_S < now_vehicle_s - on_vehicle_clock < SCAN_STAMP_WINDOW_S:
            stamp, age_s = on_vehicle_clock, now_vehicle_s - on_vehicle_clock
        if age_s > RADAR_STALE_S:
            return None
        self.scan_stamp_s = scan.stamp_s
        self.scan_age_wall_ms = (time.monotonic() - received_wall) * 1e3
        return RadarScan(stamp, scan.ranges_m, scan.angles_rad, scan.range_max_m, self._pose_at(stamp))

    def _pose_at(self, t_s: float):
        """The boat's (x, y, heading) at vehicle time ``t_s``: the nearest recent pose, moved on
        (or back) by its velocity and yaw rate to ``t_s`` (at most 0.5 s)."""
        if not self._poses:
            return None
        best = min(self._poses, key=lambda b: abs(b.t_s - t_s))
        dt = max(-0.5, min(0.5, t_s - best.t_s))
        return (best.x_m + best.vx_mps * dt, best.y_m + best.vy_mps * dt,
                best.heading_rad + best.yaw_rate_rps * dt)

    # ------------------------------------------------------------ the mission
    def start(self) -> tuple:
        link, a = self.link, self.args
        link.wait_heartbeat(a.connect_timeout)
        self.event(None, f"vehicle system {link.target_system} found (mode {link.telemetry.mode})")
        link.request_telemetry()
        link.wait_position(a.position_timeout)
        if self.mission.origin is None:  # the vehicle's home anchors the frame, as the world simulator's does
            link.wait_for(lambda: link.telemetry.home is not None, 3.0, resend=link.request_telemetry, resend_every_s=1.0)
        tel = link.telemetry
        resume = self.resume_state
        if resume is not None:   # the frame and home of the interrupted run, not where the boat is now
            origin = resume["origin"]
            x0, y0 = resume["home_xy"]
        else:
            origin = self.mission.origin or tel.home or (tel.lat_deg, tel.lon_deg)
            x0, y0 = cv.geodetic_to_enu(tel.lat_deg, tel.lon_deg, *origin)
        resolved = self.mission.resolve(origin[0], origin[1], boat_xy=(float(x0), float(y0)))
        plan = MissionPlan.from_resolved(resolved)
        image_size = self.policies["avoid"].image_size_px if "avoid" in self.policies else DecideConfig.image_size_px
        decide = DecideAndEncode(plan, DecideConfig(image_size_px=image_size,
                                                    keep_out_lag_s=steering_lag_s(self.args)))
        self.plan, self.decide = plan, decide
        self.event(tel.boot_s, f"mission {resolved.source}: {len(plan.buoy_ids)} buoys, home at "
                               f"({plan.home_xy[0]:.1f}, {plan.home_xy[1]:.1f}) m, origin {origin[0]:.6f}, {origin[1]:.6f}")
        if resume is not None and resume.get("progress"):
            try:
                decide.restore(resume["progress"])
            except (ValueError, KeyError, TypeError) as e:
                raise MissionError(f"cannot resume: {e}") from None
            p = resume["progress"]
            where = (f"buoy {plan.buoy_ids[decide.buoy_index]} ({decide.buoy_index + 1} of {len(plan.buoy_ids)}), "
                     f"θ_total {decide.orbit.theta_total_rad:+.2f} rad kept" if decide.phase == "circle"
                     else "the return home" if decide.phase == "home" else "the end")
            self.event(tel.boot_s, f"resuming the interrupted mission at {where} (its last tick at t = {resume.get('t')} s)")
        elif resume is not None:
            self.event(tel.boot_s, "resuming: the interrupted run had not started flying; starting with the same "
                                   "origin and home")
        self.log({"t": tel.boot_s, "mission_start": {
            "mission": str(self.args.mission), "mission_sha256": self.mission_sha256, "origin": list(origin),
            "home_xy": [float(v) for v in plan.home_xy], "buoy_ids": list(plan.buoy_ids),
            "buoy_xy": np.asarray(plan.buoy_xy, float).tolist(), "resumed": resume is not None}})
        if self.radar is not None:  # no steering before the radar is seen to work
            self.event(tel.boot_s, f"waiting for radar scans on {self.args.radar_key!r}")
            if not link.wait_for(lambda: self.radar.latest() is not None, a.radar_timeout):
                raise LinkError(f"no radar scan on {self.args.radar_key!r} within {a.radar_timeout:.0f} s "
                                f"(received {self.radar.received}, malformed {self.radar.malformed})")
            self.event(link.telemetry.boot_s, "radar scans arriving")
        if a.pwm is None:
            for note in link.read_rc_ranges():
                self.event(link.telemetry.boot_s, note)
        if a.override_timeout is not None:
            self.event(link.telemetry.boot_s, link.set_override_timeout(a.override_timeout))
        self.event(link.telemetry.boot_s, link.check_override_timeout())
        link.set_mode(ARDUROVER_MODES["MANUAL"])
        self.event(link.telemetry.boot_s, "MANUAL confirmed")
        if a.arm:
            link.arm(a.arm_timeout)
            self.event(link.telemetry.boot_s, "armed")
        return decide, origin, plan

    def run(self) -> int:
        decide, origin, plan = self.start()
        link, cfg = self.link, self.link.cfg
        next_tick = -math.inf
        window_open_wall = None
        lost_since = None
        blind = False
        t_start = None
        min_range_seen = math.inf
        recover = False
        while True:
            link.poll()
            link.send_heartbeat()
            now_wall = time.monotonic()
            tel = link.telemetry
            if tel.reboots != self._reboots_seen:
                # time_boot_ms restarted: the mission clock carries on from the last tick
                self._reboots_seen = tel.reboots
                last = self._last_vt if self._last_vt is not None else 0.0
                self.vt_offset_s = last + self.period_s - tel.boot_s
                self._poses.clear()
                next_tick, window_open_wall, recover = -math.inf, None, True
                self.event(last, f"autopilot restarted (its clock went back to {tel.boot_s:.1f} s): the mission "
                                 f"clock carries on from {last:.1f} s")
            if tel.boot_s is not None and tel.boot_s != self._last_pose_boot_s:
                # a new timed message: a clock-rate sample (at its arrival) and a pose for the
                # history the radar masking looks up. Nothing while the vehicle is silent, so
                # a frozen autopilot does not read as a stopped clock.
                self._last_pose_boot_s = tel.boot_s
                self.clock_rate.add(tel.boot_wall_s, tel.boot_s)
                pose = self._boat_state(origin)
                if pose is not None:
                    self._poses.append(pose)

            # link watchdog: stop commanding, keep the mission, wait for the vehicle
            silent_s = link.link_age_s()
            if silent_s > LINK_LOST_MIN_WALL_S and silent_s * self.clock_rate.rate > LINK_LOST_S:
                if lost_since is None:
                    lost_since = now_wall - silent_s
                    self.event(self._last_vt, f"vehicle link lost (no message for {silent_s:.1f} s): overrides "
                                              "stopped, mission kept, waiting for the vehicle")
                if now_wall - lost_since > self.args.link_lost_timeout:
                    self.event(self._last_vt, "vehicle link lost for good: giving up")
                    return EXIT_LINK_LOST
                time.sleep(0.01)
                continue
            if lost_since is not None:
                self.event(self._last_vt, f"vehicle link back after {now_wall - lost_since:.1f} s")
                lost_since, recover = None, True
            if recover:
                if not self._recover_vehicle():
                    continue
                decide.forget_motion()
                recover, next_tick, window_open_wall = False, -math.inf, None

            # pacing: one tick per control period of the vehicle clock (extrapolated between
            # telemetry messages). Within a quarter period either side of the due time a tick
            # waits for a scan newer than the last one used, so the override follows the scan
            # within milliseconds; the schedule drifts towards the scans' phase so that, with
            # a steady radar, every tick finds a fresh scan at once.
            vt = link.vehicle_time_s(self.clock_rate.rate, max_extrapolation_s=self.period_s)
            if vt is not None:
                vt += self.vt_offset_s   # the mission clock
            if vt is None or vt < next_tick - 0.25 * self.period_s:
                time.sleep(0.0005)
                continue
            if window_open_wall is None:
                window_open_wall = now_wall
            if self.radar is not None:
                latest = self.radar.latest()
                # fresh: arrived since this tick's window opened (and not used yet)
                fresh = latest is not None and latest[1] >= window_open_wall and latest[1] > self._last_scan_wall
                if not fresh and vt < next_tick + 0.25 * self.period_s:
                    time.sleep(0.0005)
                    continue
            elif vt < next_tick:
                time.sleep(0.0005)
                continue
            lag = vt - next_tick
            next_tick = next_tick + self.period_s + 0.5 * lag if abs(lag) < self.period_s else vt + self.period_s
            self._last_vt = vt
            window_open_wall = None
            t_start = vt if t_start is None else t_start
            if vt - t_start > self.args.max_mission_time:
                self.event(vt, f"mission not complete after {self.args.max_mission_time:.0f} s: giving up")
                return EXIT_LINK_LOST

            boat = self._boat_state(origin)
            if boat is None:
                link.send_rc(0.0, 0.0)
                continue
            scan = self._scan(vt)
            if self.radar is not None and scan is None:
                if not blind:
                    blind = True
                    self.event(vt, "radar stale for more than 1 s: blind, stopping (throttle neutral, rudder amidships "
                                   "unless the keep-out turns off a buoy)")
                keep_out_events: list[str] = []   # the keep-out needs no radar: still turns off a known buoy
                away, away_from = decide.keep_out(boat, "blind", keep_out_events)
                for e in keep_out_events:
                    self.event(vt, e)
                rudder = self.rudder_filter(away if away is not None else 0.0)
                steer_pwm, thr_pwm = link.send_rc(float(cv.rudder_to_steering(rudder)), 0.0)
                self._publish(vt, boat, None, rudder, steer_pwm, thr_pwm, blind=True, keep_out_buoy=away_from)
                continue
            if blind:
                blind = False
                self.event(vt, "radar back: resuming")

            cmd = decide.update(boat, scan)
            for e in cmd.events:
                self.event(vt, e)
            if cmd.module == "stop":
                self.summary = {"mission_time_s": vt - t_start, "switches": decide.switches, "faults": self.faults,
                                "keep_out_turns": decide.keep_out_turns,
                                "closest_return_m": min_range_seen}
                return EXIT_OK
            min_range_seen = min(min_range_seen, cmd.min_range_m)
            if cmd.rudder_override is not None:      # the keep-out turn away from a known buoy
                rudder = cmd.rudder_override
            else:
                rudder = cmd.rudder_sign * float(self.policies[cmd.module].run(cmd.inputs).reshape(-1)[0])
            if not math.isfinite(rudder):
                self.faults.append(f"{vt:.1f} s: {cmd.module} policy returned {rudder}")
                self.event(vt, f"fault: non-finite {cmd.module} output, rudder amidships")
                rudder = 0.0
            rudder = self.rudder_filter(rudder)
            steer_pwm, thr_pwm = link.send_rc(float(cv.rudder_to_steering(rudder)), cfg.cruise_throttle)
            self.track.append((boat.x_m, boat.y_m, vt, cmd.module))
            self._publish(vt, boat, cmd, rudder, steer_pwm, thr_pwm)
            if not self.args.quiet and vt - self._last_progress >= 10.0:
                self._last_progress = vt
                target = (f"buoy {plan.buoy_ids[cmd.buoy_index]} θ_total {math.degrees(cmd.theta_total_rad):+4.0f}°"
                          if cmd.phase == "circle" else cmd.phase)
                near = f"{cmd.min_range_m:4.1f} m" if math.isfinite(cmd.min_range_m) else "clear"
                self.out(f"[{vt:7.1f} s] {cmd.module:6s} {target:28s} at ({boat.x_m:6.1f}, {boat.y_m:6.1f}) m  radar {near}")

    def _recover_vehicle(self) -> bool:
        """After a lost link or an autopilot restart: telemetry requested again (a rebooted
        autopilot forgets SET_MESSAGE_INTERVAL), MANUAL confirmed, re-armed with --arm."""
        link, t = self.link, self._last_vt
        link.request_telemetry()
        try:
            link.set_mode(ARDUROVER_MODES["MANUAL"], timeout_s=5.0)
            self.event(t, "MANUAL re-confirmed")
            if self.args.arm and not link.telemetry.armed:
                self.event(t, "vehicle disarmed (restarted?): re-arming")
                link.arm(self.args.arm_timeout)
                self.event(t, "re-armed")
            elif not link.telemetry.armed:
                self.event(t, "vehicle is disarmed: arm it to go on (or run with --arm)")
        except LinkError as e:
            self.event(t, f"could not recover the vehicle yet: {e}")
            return False
        return True

    def _publish(self, vt, boat, cmd, rudder, steer_pwm, thr_pwm, blind=False, keep_out_buoy=None) -> None:
        keep_out_buoy = cmd.keep_out_buoy if cmd is not None else keep_out_buoy
        record = {"t": vt, "x": boat.x_m, "y": boat.y_m, "heading": boat.heading_rad,
                  "phase": cmd.phase if cmd else None, "module": cmd.module if cmd else "blind",
                  "buoy_index": cmd.buoy_index if cmd else None,
                  "theta_total": cmd.theta_total_rad if cmd else None, "rudder": rudder,
                  "keep_out": self.decide.plan.buoy_ids[keep_out_buoy] if keep_out_buoy is not None else None,
                  "steering_pwm": steer_pwm, "throttle_pwm": thr_pwm,
                  "obstacle": cmd.obstacle if cmd else None,
                  "min_range": cmd.min_range_m if cmd and math.isfinite(cmd.min_range_m) else None,
                  "scan_age_ms": self.scan_age_wall_ms, "scan_stamp": None if blind else self.scan_stamp_s,
                  "progress": self.decide.progress_state() if self.decide is not None else None,
                  "link": {"heartbeat_age_s": self.link.heartbeat_age_s(), "mode": self.link.telemetry.mode,
                           "armed": self.link.telemetry.armed, "radar_blind": blind}}
        self.log(record)
        if self.status is not None:
            self.status.publish(record)

    def shutdown(self) -> None:
        """Release the overrides and ask for HOLD (best effort, bounded)."""
        try:
            self.link.release_rc()
            self.link.set_mode(ARDUROVER_MODES["HOLD"], timeout_s=3.0)
            self.event(self.mission_time_s(), "overrides released, HOLD confirmed")
        except Exception as e:  # the link may be gone: nothing more can be done for the boat
            self.event(self.mission_time_s(), f"shutdown: {e}")


def steering_lag_s(args) -> float:
    """The lag the keep-out allows for: ``--steering-lag`` (default :attr:`DecideConfig.keep_out_lag_s`,
    0.8 s) plus ``--rudder-filter``."""
    lag = DecideConfig.keep_out_lag_s if getattr(args, "steering_lag", None) is None else float(args.steering_lag)
    return lag + float(getattr(args, "rudder_filter", None) or 0.0)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        mission = load_mission(args.mission)
    except MissionError as e:
        print(f"usv-runtime: invalid mission, nothing sent to the vehicle:\n{e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.steering_lag is not None and not 0 <= args.steering_lag <= 10:
        print(f"usv-runtime: --steering-lag expects seconds in [0, 10], got {args.steering_lag:g}; "
              "nothing sent to the vehicle", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.override_timeout is not None and not 0 < args.override_timeout <= 60:
        print(f"usv-runtime: --override-timeout expects seconds in (0, 60], got {args.override_timeout:g}; "
              "nothing sent to the vehicle", file=sys.stderr)
        return EXIT_BAD_INPUT
    pwm = None
    if args.pwm is not None:
        try:
            pwm = tuple(int(v) for v in args.pwm.split(","))
            if len(pwm) != 3 or not pwm[0] < pwm[1] < pwm[2]:
                raise ValueError
        except ValueError:
            print(f"usv-runtime: --pwm expects min,trim,max with min < trim < max, got {args.pwm!r}", file=sys.stderr)
            return EXIT_BAD_INPUT
    signing_key = None
    if args.signing_key is not None:
        from runtime.signing import SigningKeyError, load_signing_key

        if args.link is None:
            print("usv-runtime: --signing-key signs a vehicle link (--link); the embedded simulator runs unsigned "
                  "on loopback", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            signing_key = load_signing_key(args.signing_key,
                                           warn=lambda w: print(f"usv-runtime: warning: {w}", file=sys.stderr))
        except SigningKeyError as e:
            print(f"usv-runtime: --signing-key: {e}; nothing sent to the vehicle", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        policies = load_policies(args.models or default_models_dir())
    except PolicyFileError as e:
        print(f"usv-runtime: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.link is None:
        if args.resume:
            print("usv-runtime: --resume continues a mission on a vehicle (--link); the embedded simulator "
                  "always starts a new world", file=sys.stderr)
            return EXIT_BAD_INPUT
        from runtime.embedded import run_embedded  # the built-in simulator on loopback

        return run_embedded(args, mission, policies)
    if args.link_faults or args.radar_faults:
        print("usv-runtime: --link-faults and --radar-faults belong to the embedded simulator (no --link); on a "
              "vehicle link put usv-fault-proxy between the autopilot and the runtime", file=sys.stderr)
        return EXIT_BAD_INPUT
    resume = None
    if args.resume:
        if args.log is None:
            print("usv-runtime: --resume needs --log FILE, the log of the interrupted run", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            resume = read_resume_state(args.log, file_sha256(args.mission))
        except ResumeError as e:
            print(f"usv-runtime: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
        if resume["complete"]:
            print(f"usv-runtime: {args.log} shows this mission complete: nothing to resume", file=sys.stderr)
            return EXIT_OK
    return fly(args, mission, policies, pwm, resume=resume, signing_key=signing_key)


def fly(args, mission, policies, pwm, runner_box: dict | None = None, resume: dict | None = None,
        signing_key: bytes | None = None) -> int:
    from runtime.radar_input import RadarSubscriber, StatusPublisher, open_session
    from runtime.signing import refused_count

    link_cfg = LinkConfig(source_system=args.source_system, target_system=args.target_system,
                          steering_channel=args.steering_channel, throttle_channel=args.throttle_channel,
                          cruise_throttle=args.cruise_throttle,
                          telemetry_rate_hz=max(25.0, 5.0 / control_period_s(policies)), signing_key=signing_key)
    session = open_session(args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
    radar = RadarSubscriber(session, args.radar_key)
    status = StatusPublisher(session, args.status_key)
    if pwm is not None:
        link_cfg.steering_pwm_us = link_cfg.throttle_pwm_us = pwm
    link = VehicleLink(args.link, link_cfg)
    log = open(args.log, "a") if args.log else None
    runner = MissionRunner(args, mission, policies, link, radar, status, log)
    runner.mission_sha256 = file_sha256(args.mission)
    runner.resume_state = resume
    if runner_box is not None:
        runner_box["runner"] = runner

    def on_signal(signum, _frame):
        raise Interrupted(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = EXIT_VEHICLE
    try:
        code = runner.run()
        if code == EXIT_OK:
            runner.event(runner.mission_time_s(), f"mission complete in {runner.summary['mission_time_s']:.1f} s")
    except LinkError as e:
        refused = refused_count(link.conn)
        hint = (f" ({refused} vehicle packets refused for a missing or wrong signature: is the vehicle's signing "
                f"key the same?)" if refused else "")
        runner.event(runner.mission_time_s(), f"vehicle: {e}{hint}")
        code = EXIT_VEHICLE
    except MissionError as e:
        runner.event(runner.mission_time_s(), f"mission cannot be placed: {e}")
        code = EXIT_BAD_INPUT
    except Interrupted as e:
        runner.event(runner.mission_time_s(), f"{e}: stopping")
        code = 128 + e.signum
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if code != EXIT_LINK_LOST:
            runner.shutdown()
        runner.log({"summary": runner.summary, "exit_code": code, "mavlink": {
            "other_systems_ignored": link.telemetry.ignored_foreign, "bad_data": link.telemetry.bad_data,
            "signing_refused": refused_count(link.conn)}, "radar": {
            "received": radar.received, "malformed": radar.malformed}})
        radar.close()
        session.close()
        link.close()
        if log:
            log.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
