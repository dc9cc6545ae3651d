"""The socket runner: one mission on an opened MAVLink link and Zenoh radar subscription.

The imperative shell around :class:`runtime.control.ControlStep` (opened and closed by
:func:`runtime.fly.fly`; who is in charge: :mod:`runtime.takeover`): start-up (heartbeat,
position, the mission placed in the local frame, radar seen, RC ranges, MANUAL, arming),
then a loop paced by the vehicle's clock at the policies' control period, with the link
watchdog and autopilot-restart handling, RC overrides out, the JSON-lines log and the
status key. Every per-tick rule of the boat lives in the control step.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from runtime import conventions as cv
from runtime.authority import mode_name
from runtime.clock import ClockRate, utc_text
from runtime.control import Actuation, ControlConfig, ControlStep, Outcome
from runtime.decide import BoatState, DecideConfig, MissionPlan, RadarScan
from runtime.link import ARDUROVER_MODES, LinkError, VehicleLink
from runtime.logfile import EXIT_OUTPUT, LogFile
from runtime.mission import MissionError
from runtime.mission_eta import CRUISE_SPEED_GUESS_MPS, PROGRESS_LEGEND, clock_text, remaining_path_m, remaining_time_s
from runtime.mission_figures import mission_time_s, module_switches
from runtime.policy import control_period_s
from runtime.radar_input import to_jsonable
from runtime.sdnotify import Notifier
from runtime.stamps import RadarClock, unix_at_boot_s
from runtime.settings import EXIT_LINK_LOST, EXIT_MISSION_TIMEOUT, EXIT_OK, RunSettings
from runtime.takeover import PROGRESS_EVERY_S, AuthorityShell
from runtime.vehicle import steering_note, steering_summary

TELEMETRY_RATE_CHECK_S = 5.0
MAX_POSE_EXTRAPOLATION_S = 0.5
"""A position or attitude message older than this at a tick gives no pose (a safety stop)."""


def p_ok(p: "_Pacing") -> bool:
    """The link is up and no recovery is pending: what the vehicle reports is current."""
    return p.lost_since is None and not p.recover


@dataclass
class _Pacing:
    next_tick: float = -math.inf
    window_open_wall: float | None = None
    """When the current tick's window opened (wall clock), while waiting for a fresh scan."""
    lost_since: float | None = None
    recover: bool = False
    recover_after: str = "link"
    """What the recovery follows: ``link`` (a lost link back) or ``reboot`` (an autopilot restart)."""
    loss_started_t: float | None = None
    """Mission time of the last tick before the link was lost."""
    back_wall: float = -math.inf
    t_start: float | None = None


class MissionRunner(AuthorityShell):
    """Runs one mission on an opened link; the per-tick rules live in :class:`ControlStep`."""

    def __init__(self, settings: RunSettings, mission, policies, link: VehicleLink, radar=None, status=None,
                 log=None, out=print):
        self.settings, self.mission, self.policies = settings, mission, policies
        self.link, self.radar, self.status, self.log_file = link, radar, status, log
        self.tracks_publisher = self.recorder = None
        """Publish the tracks each tick (JSON, ``RunSettings.tracks_key``); record every log record (MCAP)."""
        self.out = out
        self.period_s = control_period_s(policies)
        self.clock_rate = ClockRate()
        self.faults: list[str] = []
        self.track: list[tuple[float, float, float, str]] = []
        self.summary: dict = {}
        self.plan: MissionPlan | None = None
        self.step: ControlStep | None = None
        self._last_progress = -math.inf
        self._poses: deque[BoatState] = deque(maxlen=200)   # every telemetry update: ~2 s at 100 Hz
        self._last_pose_boot_s: float | None = None
        self._last_scan_wall = -math.inf
        self._now_wall = time.monotonic()
        self.scan_age_wall_ms = None
        self.scan_stamp_s, self.scan_used = None, None
        """The LaserScan header stamp and the scan (:class:`runtime.laserscan.Scan`) the last tick used."""
        self.resume_state: dict | None = None
        self.mission_sha256: str | None = None
        self.vt_offset_s = 0.0
        """Mission clock − vehicle clock: 0 until the autopilot restarts, then what carries the clock on."""
        self._last_vt: float | None = None
        self._reboots_seen = 0
        self._pacing = _Pacing()
        self._init_authority()   # who is in charge (runtime/takeover.py)
        self._rate_since, self._rate_warned = (time.monotonic(), 0), False
        self._legend_due, self._speed_mps = True, CRUISE_SPEED_GUESS_MPS
        self.ticks: list[dict] = []
        """t, phase and module of every tick record (:meth:`figures`)."""
        self.origin: tuple[float, float] | None = None
        """(lat, lon) of the local frame's origin, once the mission is placed."""
        self.notifier = Notifier()   # systemd: READY, WATCHDOG every turn of the loop, STOPPING (runtime/sdnotify.py)
        self.link.on_wait = self.notifier.watchdog   # a bounded wait for the vehicle is not a stuck loop
        self.radar_clock = RadarClock()
        """Radar stamps placed on the mission clock (:mod:`runtime.stamps`)."""

    # ------------------------------------------------------------ helpers
    def log(self, record: dict, act: Actuation | None = None) -> None:
        """One record to the recording and the JSON-lines log, stamped with UTC (ISO 8601, ms)."""
        record = {**record, "utc": utc_text()}
        if getattr(self.log_file, "error", None) is not None and "exit_code" in record:   # the log failed: say so
            record = dict(record, exit_code=EXIT_OUTPUT, log_error=str(self.log_file.error))
        if self.recorder is not None:   # never blocks: a queue and a writer thread (runtime/recording)
            self.recorder.put(record, act, self)
        if self.log_file is not None:
            # standard JSON: a non-finite number (a TCPA with no relative motion) is null, as on Zenoh
            line = json.dumps(to_jsonable(record), allow_nan=False) + "\n"
            if isinstance(self.log_file, LogFile):   # on the disk at every record but a tick's; LogFileError once
                self.log_file.write(line, sync="module" not in record)
            else:
                self.log_file.write(line)
                self.log_file.flush()

    def event(self, t: float | None, text: str) -> None:
        self.log({"t": t, "event": text})
        if not self.settings.quiet:
            stamp = f"{t:7.1f} s" if t is not None else "   --   "
            self.out(f"[{stamp}] {text}")

    def geodetic(self, x: float | None, y: float | None) -> tuple[float | None, float | None]:
        """(lat, lon) in degrees of a point of the mission's local frame; (None, None) without one."""
        if x is None or y is None or self.origin is None:
            return None, None
        lat, lon = cv.enu_to_geodetic(x, y, *self.origin)
        return float(lat), float(lon)

    def mission_time_s(self) -> float | None:
        """The mission clock now: the vehicle clock, carried on across autopilot restarts."""
        boot = self.link.telemetry.boot_s
        return None if boot is None else boot + self.vt_offset_s

    def _boat_state(self, origin) -> BoatState | None:
        """The boat at the newest telemetry message's time (:meth:`runtime.link.Telemetry.pose_at`)."""
        tel = self.link.telemetry
        pose = None if tel.boot_s is None else tel.pose_at(tel.boot_s, origin, MAX_POSE_EXTRAPOLATION_S)
        if pose is None:
            return None
        return BoatState(tel.boot_s + self.vt_offset_s, *pose, tel.vx_mps, tel.vy_mps, tel.yaw_rate_rps)

    def _scan(self, now_vehicle_s: float) -> RadarScan | None:
        """The newest scan, placed on the mission clock by :class:`runtime.stamps.RadarClock`
        (vehicle clock, SYSTEM_TIME or an offset estimated from arrivals; the control step
        judges its age). A change of relation is logged as an event."""
        if self.radar is None:
            return None
        latest = self.radar.latest()
        if latest is None:
            return None
        scan, received_wall = latest
        self._last_scan_wall = received_wall
        wall_age_s = time.monotonic() - received_wall
        arrival = now_vehicle_s - wall_age_s * self.clock_rate.rate
        tel = self.link.telemetry
        placed = self.radar_clock.place(scan.stamp_s, arrival, now_vehicle_s, self.vt_offset_s,
                                        unix_at_boot_s(tel.time_unix_usec, tel.system_time_boot_ms, tel.boot_s))
        if placed.changed:
            self.event(now_vehicle_s, f"radar stamps: {placed.relation} (stamp {scan.stamp_s:.3f} s placed at "
                                      f"{placed.t_s:.3f} s, {now_vehicle_s - placed.t_s:.3f} s before the tick)")
        self.scan_stamp_s, self.scan_used = scan.stamp_s, scan
        self.scan_age_wall_ms = wall_age_s * 1e3
        return RadarScan(placed.t_s, scan.ranges_m, scan.angles_rad, scan.range_max_m, self._pose_at(placed.t_s))

    def _pose_at(self, t_s: float):
        """The boat's (x, y, heading) at vehicle time ``t_s``: the nearest recent pose, moved on
        (or back) by its velocity and yaw rate to ``t_s`` (at most 0.5 s)."""
        if not self._poses:
            return None
        best = min(self._poses, key=lambda b: abs(b.t_s - t_s))
        dt = max(-0.5, min(0.5, t_s - best.t_s))
        return (best.x_m + best.vx_mps * dt, best.y_m + best.vy_mps * dt,
                best.heading_rad + best.yaw_rate_rps * dt)

    # ------------------------------------------------------------ start-up
    def start(self) -> tuple:
        """Vehicle found, mission placed, radar seen, MANUAL (and armed with ``arm``): the
        origin of the local frame."""
        link, st = self.link, self.settings
        link.wait_heartbeat(st.connect_timeout_s)
        self.event(None, f"vehicle system {link.target_system} found (mode {link.telemetry.mode})")
        link.request_telemetry()
        link.wait_position(st.position_timeout_s)
        if self.mission.origin is None:  # the vehicle's home anchors the frame, as the world simulator's does
            link.wait_for(lambda: link.telemetry.home is not None, 3.0, resend=link.request_telemetry, resend_every_s=1.0)
        origin = self._place_mission()
        if self.radar is not None:  # no steering before the radar is seen to work
            self.event(link.telemetry.boot_s, f"waiting for radar scans on {st.radar_key!r}")
            if not link.wait_for(lambda: self.radar.latest() is not None, st.radar_timeout_s):
                raise LinkError(f"no radar scan on {st.radar_key!r} within {st.radar_timeout_s:.0f} s "
                                f"(received {self.radar.received}, malformed {self.radar.malformed})")
            self.event(link.telemetry.boot_s, "radar scans arriving")
        if st.pwm is None:
            for note in link.read_rc_ranges():
                self.event(link.telemetry.boot_s, note)
        if self.step.identifier is not None:   # a steering command inside it does not move the rudder
            dead_zone = link.steering_dead_zone()
            self.step.identifier.dead_zone = dead_zone
            self.event(link.telemetry.boot_s, f"steering dead zone {100 * dead_zone:.0f} % (RC{st.steering_channel}_DZ): "
                                              "the identification allows for it")
        if st.override_timeout_s is not None and st.dry_run_s is None:
            self.event(link.telemetry.boot_s, link.set_override_timeout(st.override_timeout_s))
        self.event(link.telemetry.boot_s, link.check_override_timeout())
        if st.dry_run_s is not None:   # checks everything, moves nothing
            self.event(link.telemetry.boot_s, f"dry run: the vehicle stays in {mode_name(link.telemetry.mode)}, "
                                              f"nothing armed, no RC override sent; {st.dry_run_s:g} s of decisions logged")
            self.origin = origin
            return origin
        link.set_mode(ARDUROVER_MODES["MANUAL"])
        self.event(link.telemetry.boot_s, "MANUAL confirmed")
        if st.arm:
            link.arm(st.arm_timeout_s)
            self.event(link.telemetry.boot_s, "armed")
        self._begin_authority()
        self.origin = origin
        return origin

    def _place_mission(self) -> tuple[float, float]:
        """The mission in the local frame (the interrupted run's frame and home on resume) and
        the control step that flies it; logs the mission start record."""
        tel, resume, st = self.link.telemetry, self.resume_state, self.settings
        if resume is not None:   # the frame and home of the interrupted run, not where the boat is now
            origin = resume["origin"]
            x0, y0 = resume["home_xy"]
        else:
            origin = self.mission.origin or tel.home or (tel.lat_deg, tel.lon_deg)
            x0, y0 = cv.geodetic_to_enu(tel.lat_deg, tel.lon_deg, *origin)
        resolved = self.mission.resolve(origin[0], origin[1], boat_xy=(float(x0), float(y0)))
        plan = MissionPlan.from_resolved(resolved)
        image_size = self.policies["avoid"].image_size_px if "avoid" in self.policies else DecideConfig.image_size_px
        self.step = ControlStep(plan, self.policies, DecideConfig(image_size_px=image_size, **st.decide_overrides()),
                                ControlConfig(period_s=self.period_s, rudder_filter_s=st.rudder_filter_s,
                                              steering_lag_s=st.steering_lag_s, radar_required=self.radar is not None,
                                              identify_steering=st.identify_steering))
        self.plan = plan
        self.event(tel.boot_s, steering_note(self.step.cfg, st.vehicle, st.identify_steering))
        self.event(tel.boot_s, f"mission {resolved.source}: {len(plan.buoy_ids)} buoys, home at "
                               f"({plan.home_xy[0]:.1f}, {plan.home_xy[1]:.1f}) m, origin {origin[0]:.6f}, {origin[1]:.6f}")
        if resume is not None:
            self._restore(resume)
        self.log({"t": tel.boot_s, "mission_start": {
            "mission": str(st.mission_path), "mission_sha256": self.mission_sha256, "origin": list(origin),
            "home_xy": [float(v) for v in plan.home_xy], "buoy_ids": list(plan.buoy_ids),
            "buoy_xy": np.asarray(plan.buoy_xy, float).tolist(), "resumed": resume is not None}})
        return origin

    def _restore(self, resume: dict) -> None:
        t, plan, decide = self.link.telemetry.boot_s, self.plan, self.step.decide
        if not resume.get("progress"):
            self.event(t, "resuming: the interrupted run had not started flying; starting with the same origin and home")
            return
        try:
            decide.restore(resume["progress"])
        except (ValueError, KeyError, TypeError) as e:
            raise MissionError(f"cannot resume: {e}") from None
        s = decide.state
        where = (f"buoy {plan.buoy_ids[s.buoy_index]} ({s.buoy_index + 1} of {len(plan.buoy_ids)}), "
                 f"θ_total {s.orbit.theta_total_rad:+.2f} rad kept" if s.phase == "circle"
                 else "the return home" if s.phase == "home" else "the end")
        self.event(t, f"resuming the interrupted mission at {where} (its last tick at t = {resume.get('t')} s)")

    # ------------------------------------------------------------ the loop
    def run(self) -> int:
        origin = self.start()
        self.notifier.ready(f"flying {self.settings.mission_path}")
        p = self._pacing
        while True:
            self.notifier.watchdog()   # every turn: waiting out a lost link or a takeover is not a stuck loop
            self._poll(origin)
            lost = self._watch_link()
            if lost is not None:
                if lost == EXIT_LINK_LOST:
                    return lost
                time.sleep(0.01)
                continue
            if p.recover:
                if not self._recover_vehicle():
                    continue
                self.step.decide.forget_motion()
                p.recover, p.next_tick, p.window_open_wall = False, -math.inf, None
                self.override_echo.reset()
            if self.authority.held:
                self._take_commands()   # a 'pause' yields here
            if not self.authority.held:
                code = self._while_yielded(origin)
                if code is not None:
                    return code
                continue
            vt = self._due_tick()
            if vt is None:
                time.sleep(0.0005)
                continue
            code = self._tick(vt, origin)
            if code is not None:
                return code

    def _poll(self, origin) -> None:
        """Take what the vehicle sent; notice an autopilot restart; record poses and clock samples."""
        link = self.link
        link.poll()
        link.send_heartbeat()
        self._now_wall = time.monotonic()
        tel = link.telemetry
        if tel.reboots != self._reboots_seen:
            # time_boot_ms restarted: the mission clock carries on from the last tick
            self._reboots_seen = tel.reboots
            last = self._last_vt if self._last_vt is not None else 0.0
            self.vt_offset_s = last + self.period_s - tel.boot_s
            self._poses.clear()
            self.step.position_check.reset()   # a restarted EKF's first positions are its own, not a jump
            p = self._pacing
            p.next_tick, p.window_open_wall, p.recover, p.recover_after = -math.inf, None, True, "reboot"
            self.event(last, f"autopilot restarted (its clock went back to {tel.boot_s:.1f} s): the mission "
                             f"clock carries on from {last:.1f} s")
        self._note_vehicle_texts()
        self._check_telemetry_rate()
        if self._flying and p_ok(self._pacing):
            self._watch_authority()
        if tel.boot_s is not None and tel.boot_s != self._last_pose_boot_s:
            # a new timed message: a clock-rate sample (at its arrival) and a pose for the
            # history the radar masking looks up. Nothing while the vehicle is silent, so
            # a frozen autopilot does not read as a stopped clock.
            self._last_pose_boot_s = tel.boot_s
            self.clock_rate.add(tel.boot_wall_s, tel.boot_s)
            pose = self._boat_state(origin)
            if pose is not None:
                self._poses.append(pose)

    def _due_tick(self) -> float | None:
        """The mission time of the tick due now, or None. One tick per control period of the
        vehicle clock (extrapolated between telemetry messages). Within a quarter period either
        side of the due time a tick waits for a scan newer than the last one used, so the
        override follows the scan within milliseconds; the schedule drifts towards the scans'
        phase so that, with a steady radar, every tick finds a fresh scan at once."""
        p, period = self._pacing, self.period_s
        vt = self.link.vehicle_time_s(self.clock_rate.rate, max_extrapolation_s=period)
        if vt is None:
            return None
        vt += self.vt_offset_s   # the mission clock
        if vt < p.next_tick - 0.25 * period:
            return None
        if p.window_open_wall is None:
            p.window_open_wall = self._now_wall
        if self.radar is not None:
            latest = self.radar.latest()
            # fresh: arrived since this tick's window opened (and not used yet)
            fresh = latest is not None and latest[1] >= p.window_open_wall and latest[1] > self._last_scan_wall
            if not fresh and vt < p.next_tick + 0.25 * period:
                return None
        elif vt < p.next_tick:
            return None
        lag = vt - p.next_tick
        p.next_tick = p.next_tick + period + 0.5 * lag if abs(lag) < period else vt + period
        self._last_vt = vt
        p.window_open_wall = None
        return vt

    def _tick(self, vt: float, origin) -> int | None:
        """One control tick: the control step's actuation out to the vehicle, logged and
        published; an exit code when the mission ends."""
        p, link = self._pacing, self.link
        p.t_start = vt if p.t_start is None else p.t_start
        if self.settings.dry_run_s is not None and vt - p.t_start >= self.settings.dry_run_s:
            self.summary = {**self.figures(), "dry_run_s": vt - p.t_start}
            self.event(vt, f"dry run complete: {vt - p.t_start:.0f} s of decisions on live position and radar, "
                           f"{len(self.faults)} faults; nothing was sent to the vehicle but heartbeats and requests")
            return EXIT_OK
        if vt - p.t_start > self.settings.max_mission_time_s:
            self.event(vt, f"mission not complete after {self.settings.max_mission_time_s:.0f} s: giving up")
            return EXIT_MISSION_TIMEOUT
        boat = self._boat_state(origin)
        act = self.step(vt, boat, self._scan(vt) if boat is not None else None)
        for e in act.events:
            self.event(vt, e)
        if act.request_hold:
            return self._hold_for_position(vt)
        if act.fault is not None:
            self.faults.append(f"{vt:.1f} s: {act.fault}")
        if act.outcome is Outcome.COMPLETE:
            self._publish(vt, boat, act, None, None)   # the tick that found it complete ends the figures' span
            self.summary = self.figures()
            return EXIT_OK
        steer_pwm, thr_pwm = link.send_rc(float(cv.rudder_to_steering(act.rudder_rad)),
                                          act.throttle * link.cfg.cruise_throttle, send=self.settings.dry_run_s is None)
        self.override_echo.sent(time.monotonic(), steer_pwm, thr_pwm)
        if act.decision is not None:
            self.track.append((boat.x_m, boat.y_m, vt, act.module))
        self._publish(vt, boat, act, steer_pwm, thr_pwm)
        if act.outcome is Outcome.RUNNING:   # the speed the estimate of the time left assumes
            self._speed_mps += 0.05 * (math.hypot(boat.vx_mps, boat.vy_mps) - self._speed_mps)
        if act.decision is not None and not self.settings.quiet and vt - self._last_progress >= PROGRESS_EVERY_S:
            self._last_progress = vt
            self._progress_line(vt, boat, act)
        return None

    def figures(self) -> dict:
        """The run's summary, its mission time and module switches from its own tick records
        (:mod:`runtime.mission_figures`, as the embedded figures and usv-replay count them)."""
        step = self.step
        return {"mission_time_s": mission_time_s(self.ticks), "module_switches": len(module_switches(self.ticks)),
                "switches": [] if step is None else step.decide.state.switches, "faults": self.faults,
                "keep_out_turns": 0 if step is None else step.decide.keep_out_turns,
                "closest_return_m": None if step is None else step.closest_return_m,
                "takeovers": [y.describe() for y in self.authority.takeovers], "yielded_s": self._yielded_total_s,
                "steering": None if step is None else steering_summary(step.cfg, step.identified)}

    def _check_telemetry_rate(self) -> None:
        """Every 5 s: position arriving at under 80 % of the rate asked for (in vehicle Hz) is
        asked for again. A router's other ground station asking for streams (REQUEST_DATA_STREAM)
        resets the rates of the whole port (docs/companion-computer.md)."""
        now, tel = self._now_wall, self.link.telemetry
        if not self._flying or not p_ok(self._pacing) or now - self._rate_since[0] < TELEMETRY_RATE_CHECK_S:
            return
        since, count = self._rate_since
        self._rate_since = (now, tel.positions)
        rate_hz = (tel.positions - count) / ((now - since) * self.clock_rate.rate)
        asked = self.link.cfg.telemetry_rate_hz
        if rate_hz < 0.8 * asked and now - since < 2 * TELEMETRY_RATE_CHECK_S:
            self.link.request_telemetry()
            if not self._rate_warned:
                self._rate_warned = True
                self.event(self._now_t(), f"position arrives at {rate_hz:.1f} Hz, {asked:g} Hz asked for: asked again "
                                          "(another ground station's stream requests? docs/companion-computer.md)")

    def _progress_line(self, vt: float, boat: BoatState, act: Actuation) -> None:
        """One line every 10 s: the legend first; then module, target (buoy n of N and the angle
        flown round it), position, nearest return, time flown and an estimate of what is left."""
        d, plan = act.decision, self.plan
        if self._legend_due:
            self._legend_due = False
            self.out(PROGRESS_LEGEND)
        n = len(plan.buoy_ids)
        target = (f"buoy {plan.buoy_ids[d.buoy_index]} ({d.buoy_index + 1} of {n}) θ {math.degrees(d.theta_total_rad):+4.0f}°"
                  if d.phase == "circle" else d.phase)
        near = f"{d.min_range_m:4.1f} m" if math.isfinite(d.min_range_m) else "clear "
        left = remaining_time_s(remaining_path_m(plan, d.phase, d.buoy_index, d.theta_total_rad, (boat.x_m, boat.y_m)),
                                self._speed_mps)
        flown = vt - self._pacing.t_start if self._pacing.t_start is not None else 0.0
        self.out(f"[{vt:7.1f} s] {act.module:6s} {target:30s} at ({boat.x_m:6.1f}, {boat.y_m:6.1f}) m  nearest {near}"
                 f"  {clock_text(flown)} flown, ~{clock_text(left)} left")

    def _publish(self, vt, boat: BoatState | None, act: Actuation, steer_pwm, thr_pwm) -> None:
        d, blind = act.decision, act.module == "blind"
        x, y, heading = (None, None, None) if boat is None else (boat.x_m, boat.y_m, boat.heading_rad)
        lat, lon = self.geodetic(x, y)
        record = {"t": vt, "x": x, "y": y, "lat": lat, "lon": lon, "heading": heading,
                  "phase": d.phase if d else None, "module": act.module, "outcome": act.outcome.value,
                  "stop_reason": act.stop_reason,
                  "buoy_index": d.buoy_index if d else None,
                  "theta_total": d.theta_total_rad if d else None, "rudder": act.rudder_rad,
                  "keep_out": self.plan.buoy_ids[act.keep_out_buoy] if act.keep_out_buoy is not None else act.keep_out_track,
                  "steering_pwm": steer_pwm, "throttle_pwm": thr_pwm,
                  "obstacle": d.obstacle if d else None,
                  "min_range": d.min_range_m if d and math.isfinite(d.min_range_m) else None,
                  "scan_age_ms": self.scan_age_wall_ms, "scan_stamp": None if blind else self.scan_stamp_s,
                  "progress": self.step.decide.progress_state(),
                  "tracks": [t.as_dict() for t in d.tracks] if d else [],
                  "avoid_track": d.avoid_track if d else None, "dry_run": self.settings.dry_run_s is not None,
                  "authority": self._authority_status(),
                  "link": {"heartbeat_age_s": self.link.heartbeat_age_s(), "mode": self.link.telemetry.mode,
                           "armed": self.link.telemetry.armed, "radar_blind": blind}}
        self.ticks.append({"t": vt, "phase": record["phase"], "module": act.module})
        self.log(record, act)
        if self.status is not None:
            self.status.publish(record)
        if self.tracks_publisher is not None and d is not None:
            self.tracks_publisher.publish({"t": vt, "scan_stamp": record["scan_stamp"], "frame": "local ENU",
                                           "tracks": record["tracks"]})

    def shutdown(self) -> None:
        """Release the overrides and ask for HOLD (best effort, bounded); a vehicle someone else
        has taken over is left as they have it."""
        self.notifier.stopping()
        if self.link.target_system is None or self.settings.dry_run_s is not None:
            self.event(self.mission_time_s(), "no vehicle was found: nothing to release" if self.link.target_system
                       is None else "dry run: nothing to release, the vehicle left as it was")
            return
        if not self.authority.held:
            self.event(self.mission_time_s(), f"the vehicle is left as it is (mode "
                                              f"{mode_name(self.link.telemetry.mode)}): the runtime had yielded "
                                              f"({self.authority.yielded.describe()})")
            return
        try:
            self.link.release_rc()
            self.link.set_mode(ARDUROVER_MODES["HOLD"], timeout_s=3.0)
            self.event(self.mission_time_s(), "overrides released, HOLD confirmed")
        except Exception as e:  # the link may be gone: nothing more can be done for the boat
            self.event(self.mission_time_s(), f"shutdown: {e}")
