"""The runner's side of who is in charge (:mod:`runtime.authority` holds the rules).

:class:`AuthorityShell` is the part of :class:`runtime.runner.MissionRunner` that acts on them:
it watches the vehicle's HEARTBEAT and RC_CHANNELS every time the vehicle reports, yields at
once (both RC channels released, the takeover said and logged), keeps the status going while
someone else has the boat, takes the operator's ``resume``/``pause`` commands, hands back
only on an explicit act, and decides after a link loss whether the runtime may go on.
Nothing here steers: while yielded the runner sends heartbeats and status only.
"""

from __future__ import annotations

import math
import time

from runtime.authority import (AUX_SWITCH_HIGH_PWM, FAILSAFE_TEXTS, HOLD, MANUAL, OVERRIDE_ENABLE_AUX_FUNCTION,
                               Authority, Cause, OverrideEcho, Resume, Yield, after_link_loss, mode_name)
from runtime.decide import BoatState
from runtime.link import LinkError
from runtime.settings import EXIT_LINK_LOST, EXIT_YIELDED

PROGRESS_EVERY_S = 10.0
"""Vehicle seconds between progress lines (the runner's, while flying, too)."""

LINK_LOST_S = 2.0
"""Vehicle seconds without any message from the vehicle before it counts as lost."""
LINK_LOST_MIN_WALL_S = 0.5
"""… and never less than this many wall seconds (a simulator at --speedup 5 must not call a
0.4 s hiccup of a loaded computer a lost link)."""
RC_CHANNEL_COUNT = 16
LINK_BACK_EVIDENCE_S = 3.0
"""After a link loss, wall seconds to wait for the vehicle's first HEARTBEAT, and in HOLD for its
"GCS Failsafe" STATUSTEXT, before deciding whether the runtime may go on."""


class AuthorityShell:
    """Mixed into :class:`runtime.runner.MissionRunner`, whose link, settings, event log, status
    and pacing it uses; its own state is set up by :meth:`_init_authority`."""

    def _init_authority(self) -> None:
        self.authority = Authority(MANUAL)
        self.override_echo = OverrideEcho()
        self.commands = None
        """The operator's commands (:class:`runtime.radar_input.CommandSubscriber`), or None."""
        self._flying = False
        self._texts_seen = 0
        self._heartbeat_seen_wall = -math.inf
        self._rc_seen_wall = -math.inf
        self._armed_seen = False
        self._yielded_wall: float | None = None
        self._yielded_total_s = 0.0
        self._next_status_t = -math.inf
        self._fence_breached = False
        self._switch_channel: int | None = None
        """The RC channel of the safety pilot's override-enable switch (RCx_OPTION 46), once read."""

    def _begin_authority(self) -> None:
        """Start-up done (MANUAL confirmed, armed with --arm): from here on the runtime holds
        authority only while MANUAL and armed; which RC channel, if any, is the safety pilot's
        override switch is asked for (the answers arrive while flying)."""
        link = self.link
        self._flying = True
        self._armed_seen = link.telemetry.armed
        self._heartbeat_seen_wall = link.telemetry.heartbeat_wall_s
        link.request_params([f"RC{n}_OPTION" for n in range(1, RC_CHANNEL_COUNT + 1)])

    def _note_vehicle_texts(self) -> None:
        """The autopilot's new STATUSTEXTs (and a fence breach, which ArduRover reports only in
        FENCE_STATUS) remembered for saying who took over."""
        tel = self.link.telemetry
        texts, self._texts_seen = self.link.new_statustexts(self._texts_seen)
        if tel.fence_breached and not self._fence_breached:
            texts.append(f"FENCE_STATUS: fence breached (breach {tel.fence_breaches})")
        self._fence_breached = tel.fence_breached
        if texts:
            self.authority.note_texts(self._now_t(), texts)

    # ------------------------------------------------------------ a lost link, an autopilot restart
    def _watch_link(self) -> int | bool | None:
        """The link watchdog: stop commanding, keep the mission, wait for the vehicle. None when
        the link is up, True while it is lost, :data:`EXIT_LINK_LOST` once lost for good."""
        p, silent_s = self._pacing, self.link.link_age_s()
        if silent_s > LINK_LOST_MIN_WALL_S and silent_s * self.clock_rate.rate > LINK_LOST_S:
            if p.lost_since is None:
                p.lost_since = self._now_wall - silent_s
                p.loss_started_t = self._last_vt
                self.event(self._last_vt, f"vehicle link lost (no message for {silent_s:.1f} s): overrides "
                                          "stopped, mission kept, waiting for the vehicle")
            if self._now_wall - p.lost_since > self.settings.link_lost_timeout_s:
                self.event(self._last_vt, "vehicle link lost for good: giving up")
                return EXIT_LINK_LOST
            return True
        if p.lost_since is not None:
            self.event(self._last_vt, f"vehicle link back after {self._now_wall - p.lost_since:.1f} s")
            if not (p.recover and p.recover_after == "reboot"):
                p.recover_after = "link"
            p.lost_since, p.recover, p.back_wall = None, True, self._now_wall
        return None

    def _recover_vehicle(self) -> bool:
        """After a lost link or an autopilot restart: telemetry requested again (a rebooted
        autopilot forgets SET_MESSAGE_INTERVAL). After a restart MANUAL is confirmed again
        (re-armed with ``arm``): the vehicle forgot it, nobody took over. After a lost link the
        vehicle's mode decides (:func:`runtime.authority.after_link_loss`): still MANUAL, go on;
        HOLD from its own GCS failsafe, MANUAL again unless ``--no-resume-after-failsafe``;
        anything else, someone took over and the runtime yields."""
        link, t, p = self.link, self._last_vt, self._pacing
        link.request_telemetry()
        if not self.authority.held:
            return True   # yielded before: nothing to take back
        try:
            if p.recover_after == "link":
                return self._after_link_loss()
            link.set_mode(MANUAL, timeout_s=5.0)
            self.event(t, "MANUAL re-confirmed")
            if self.settings.arm and not link.telemetry.armed:
                self.event(t, "vehicle disarmed (restarted?): re-arming")
                link.arm(self.settings.arm_timeout_s)
                self.event(t, "re-armed")
            elif not link.telemetry.armed:
                self.event(t, "vehicle is disarmed: arm it to go on (or run with --arm)")
        except LinkError as e:
            self.event(t, f"could not recover the vehicle yet: {e}")
            return False
        self._heartbeat_seen_wall = link.telemetry.heartbeat_wall_s
        self._armed_seen = link.telemetry.armed
        return True

    # ------------------------------------------------------------ while the runtime holds authority
    def _now_t(self) -> float:
        """Mission time now for stamping what the vehicle says (the last tick's before the clock is known)."""
        t = self.mission_time_s()
        return t if t is not None else (self._last_vt or 0.0)

    def _watch_authority(self) -> None:
        """The vehicle's newest HEARTBEAT and RC_CHANNELS against the runtime's authority: a mode it
        did not ask for, a disarm, or overrides that no longer take effect, and it yields at once."""
        tel, st = self.link.telemetry, self.settings
        if not self.authority.held:
            return
        if tel.heartbeat_wall_s > self._heartbeat_seen_wall:
            self._heartbeat_seen_wall = tel.heartbeat_wall_s
            self._armed_seen |= tel.armed
            y = self.authority.observe(self._now_t(), tel.mode, tel.armed or not self._armed_seen)
            if y is not None:
                self._yield(y)
                return
        if tel.rc_channels_wall_s > self._rc_seen_wall and tel.rc_channels_pwm is not None:
            self._rc_seen_wall = tel.rc_channels_wall_s
            pwm = tel.rc_channels_pwm
            if self.override_echo.reported(tel.rc_channels_wall_s, pwm[st.steering_channel - 1],
                                           pwm[st.throttle_channel - 1]):
                self._yield(self.authority.lose(Cause.OVERRIDES_IGNORED, self._now_t(), tel.mode))

    def _yield(self, y: Yield) -> None:
        """Authority lost: overrides released at once (both channels), said who took over."""
        self.link.release_rc()
        self._yielded_wall = self._now_wall
        self._next_status_t = -math.inf
        then = ("ending (--on-takeover exit)" if self.settings.on_takeover == "exit" else
                f"waiting for the operator's hand-back ('resume' on {self.settings.command_key!r}); "
                "the vehicle is left as it is")
        self.event(y.t_s, f"authority lost: {y.describe()}: RC overrides released, {then}")

    def _hold_for_position(self, t: float) -> None:
        """A position jump that persists: overrides released, HOLD asked for, the operator awaited."""
        self._yield(self.authority.lose(Cause.POSITION, t, self.link.telemetry.mode))
        try:
            self.link.set_mode(HOLD, timeout_s=3.0)
            self.event(self._now_t(), "HOLD confirmed (position jump)")
        except LinkError as e:
            self.event(self._now_t(), f"HOLD for the position jump: {e}")

    def _switch_high(self) -> bool:
        """The safety pilot's override-enable switch (RCx_OPTION 46) is back high (overrides enabled)."""
        tel = self.link.telemetry
        if self._switch_channel is None:
            found = [n for n in range(1, RC_CHANNEL_COUNT + 1)
                     if tel.params.get(f"RC{n}_OPTION") == OVERRIDE_ENABLE_AUX_FUNCTION]
            self._switch_channel = found[0] if found else None
        if self._switch_channel is None or tel.rc_channels_pwm is None:
            return False
        return tel.rc_channels_pwm[self._switch_channel - 1] > AUX_SWITCH_HIGH_PWM

    def _while_yielded(self, origin) -> int | None:
        """Someone else is in charge: nothing sent but heartbeats; status published every control
        period; the operator's hand-back awaited (or, with ``--on-takeover exit``, the run ends)."""
        y, st = self.authority.yielded, self.settings
        if st.on_takeover == "exit":
            return EXIT_YIELDED
        asked = self._take_commands()
        switch_back = y.cause is Cause.OVERRIDES_IGNORED and self._switch_high()
        if "resume" in asked or switch_back:
            who = "the safety pilot's override switch is back on" if switch_back and "resume" not in asked \
                else "the operator's 'resume' command"
            if self._hand_back(who):
                return None
        t = self._now_t()
        if t >= self._next_status_t:
            self._next_status_t = t + self.period_s
            boat = self._boat_state(origin)
            self._publish_yielded(t, boat)
            if not st.quiet and t - self._last_progress >= PROGRESS_EVERY_S:
                self._last_progress = t
                self.out(f"[{t:7.1f} s] yielded  {y.describe()[:70]} (mode {mode_name(self.link.telemetry.mode)}); "
                         f"'resume' on {st.command_key!r} hands back")
        time.sleep(0.005)
        return None

    def _take_commands(self) -> list[str]:
        """The operator's commands since the last look; a malformed one is logged, a ``pause``
        makes the runtime yield (it requests HOLD, as asked)."""
        if self.commands is None:
            return []
        words = []
        for word, error in self.commands.take():
            if error is not None:
                self.event(self._now_t(), f"operator command ignored: {error}")
                continue
            words.append(word)
            if word == "pause" and self.authority.held:
                self._yield(self.authority.lose(Cause.OPERATOR, self._now_t(), self.link.telemetry.mode))
                try:
                    self.link.set_mode(HOLD, timeout_s=3.0)
                    self.event(self._now_t(), "HOLD confirmed (the operator's pause)")
                except LinkError as e:
                    self.event(self._now_t(), f"pause: {e}")
            elif word == "pause":
                self.event(self._now_t(), "operator's pause: the runtime is not steering already")
            elif word == "resume" and self.authority.held:
                self.event(self._now_t(), "operator's resume: the runtime is in charge already")
        return words

    def _hand_back(self, who: str) -> bool:
        """The operator's explicit hand-back: MANUAL requested (the operator's act), armed with
        ``--arm`` where it was disarmed; then the mission goes on where it was."""
        link, t, st = self.link, self._now_t(), self.settings
        try:
            if link.telemetry.mode != MANUAL:
                link.set_mode(MANUAL, timeout_s=5.0)
            if not link.telemetry.armed:
                if not st.arm:
                    self.event(t, f"{who}, but the vehicle is disarmed: arm it (or run with --arm) and resume again")
                    return False
                link.arm(st.arm_timeout_s)
                self.event(t, "armed (--arm)")
        except LinkError as e:
            self.event(t, f"{who}, but the vehicle could not be taken back: {e}")
            return False
        y = self.authority.resume()
        waited = self._now_wall - self._yielded_wall if self._yielded_wall is not None else 0.0
        self._yielded_total_s += waited * self.clock_rate.rate
        self._yielded_wall = None
        if self._pacing.t_start is not None:   # the time yielded does not count towards --max-mission-time
            self._pacing.t_start += waited * self.clock_rate.rate
        self._heartbeat_seen_wall = link.telemetry.heartbeat_wall_s
        self._armed_seen = link.telemetry.armed
        self.override_echo.reset()
        self.step.decide.forget_motion()
        self.step.position_check.reset()   # the operator has checked the position it reports now
        p = self._pacing
        p.next_tick, p.window_open_wall = -math.inf, None
        self.event(t, f"authority back ({who}) after {waited * self.clock_rate.rate:.1f} s (vehicle clock) yielded "
                      f"to {y.cause.value}: MANUAL confirmed, resuming the mission where it was")
        return True

    def _publish_yielded(self, t: float, boat: BoatState | None) -> None:
        """The status of a runtime that is not steering: where the boat is and who has it."""
        tel = self.link.telemetry
        x, y = (None, None) if boat is None else (boat.x_m, boat.y_m)
        lat, lon = self.geodetic(x, y)
        record = {"t": t, "x": x, "y": y, "lat": lat, "lon": lon,
                  "heading": None if boat is None else boat.heading_rad, "phase": None, "module": "yielded",
                  "outcome": "yielded", "stop_reason": None, "buoy_index": None, "theta_total": None,
                  "rudder": None, "keep_out": None, "steering_pwm": None, "throttle_pwm": None, "obstacle": None,
                  "min_range": None, "scan_age_ms": None, "scan_stamp": None,
                  "progress": self.step.decide.progress_state(), "tracks": [], "avoid_track": None,
                  "authority": self._authority_status(),
                  "link": {"heartbeat_age_s": self.link.heartbeat_age_s(), "mode": tel.mode, "armed": tel.armed,
                           "radar_blind": None}}
        self.ticks.append({"t": t, "phase": None, "module": "yielded"})
        self.log(record)
        if self.status is not None:
            self.status.publish(record)

    def _authority_status(self) -> dict:
        y = self.authority.yielded
        return {"held": y is None, "cause": None if y is None else y.cause.value,
                "since": None if y is None else y.t_s, "yielded_to": None if y is None else y.describe(),
                "takeovers": len(self.authority.takeovers)}

    def _after_link_loss(self) -> bool:
        link, p, t = self.link, self._pacing, self._last_vt
        tel = link.telemetry
        # its mode (HEARTBEAT) and its clock (a timed message: did it restart meanwhile?)
        if not link.wait_for(lambda: tel.heartbeat_wall_s >= p.back_wall and tel.boot_wall_s >= p.back_wall,
                             LINK_BACK_EVIDENCE_S):
            self.event(t, "link back, but no HEARTBEAT and position yet: waiting for the vehicle's mode and clock")
            return False
        if tel.reboots != self._reboots_seen:
            return False   # it restarted: the next poll says so, and the restart's recovery follows
        since = p.loss_started_t if p.loss_started_t is not None else -math.inf

        def failsafe_said() -> bool:
            texts, self._texts_seen = link.new_statustexts(self._texts_seen)
            self.authority.note_texts(self._now_t(), texts)
            return self.authority.said_since(since, FAILSAFE_TEXTS)
        if tel.mode == HOLD and not failsafe_said():
            link.wait_for(failsafe_said, LINK_BACK_EVIDENCE_S)
        armed = tel.armed or not self._armed_seen
        verdict = after_link_loss(tel.mode, armed, failsafe_said(), self.settings.resume_after_failsafe)
        self._heartbeat_seen_wall = tel.heartbeat_wall_s
        if verdict is Resume.CARRY_ON:
            self.event(t, "vehicle still in MANUAL and armed: carrying on")
            return True
        if verdict is Resume.AFTER_FAILSAFE:
            said = next((x for x in reversed(self.authority.recent_texts(self._now_t(), 60.0))
                         if any(f.lower() in x.lower() for f in FAILSAFE_TEXTS)), "GCS Failsafe")
            self.event(t, f"the vehicle's GCS failsafe held it in HOLD while the link was lost (autopilot said "
                          f"{said!r}): taking MANUAL again and resuming (--no-resume-after-failsafe to wait instead)")
            link.set_mode(MANUAL, timeout_s=5.0)
            self.event(t, "MANUAL confirmed")
            self._heartbeat_seen_wall = tel.heartbeat_wall_s
            return True
        cause = Cause.LINK_LOSS if tel.mode != MANUAL else Cause.DISARMED
        self._yield(self.authority.lose(cause, self._now_t(), tel.mode))
        return True
