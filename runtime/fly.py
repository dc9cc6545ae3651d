"""One flight on a boat: the Zenoh session, the radar and status keys, the log, the preflight,
the vehicle link and the :class:`runtime.runner.MissionRunner`, opened in that order and closed
in the reverse whatever ends the run (an exception included: a Zenoh session left open keeps
the process alive); the mission's ending said, logged and the vehicle released."""

from __future__ import annotations

import contextlib

from runtime.interrupt import Interrupted, signals_raise_interrupted
from runtime.link import LinkConfig, LinkError, VehicleLink
from runtime.logfile import LogFile
from runtime.mission import MissionError
from runtime.policy import control_period_s, file_sha256
from runtime.preflight.gate import preflight_gate
from runtime.radar_input import CommandSubscriber, RadarSubscriber, StatusPublisher, open_session
from runtime.runner import MissionRunner
from runtime.settings import EXIT_BAD_INPUT, EXIT_LINK_LOST, EXIT_OK, EXIT_VEHICLE, RunSettings
from runtime.signing import refused_count


def fly(settings: RunSettings, mission, policies, runner_box: dict | None = None, resume: dict | None = None,
        signing_key: bytes | None = None, recorder=None) -> int:
    """Open the Zenoh session and the vehicle link, run the mission, and always close up: the
    overrides released and HOLD requested (unless the link is lost or someone else has the boat),
    the summary logged (and recorded: ``recorder``, a :class:`runtime.recording.MissionRecorder`
    the caller closes). Whatever ends it, an exception included, the session, the link and the
    log are closed (a Zenoh session left open keeps the process alive)."""
    st = settings
    link_cfg = LinkConfig(source_system=st.source_system, target_system=st.target_system,
                          steering_channel=st.steering_channel, throttle_channel=st.throttle_channel,
                          cruise_throttle=st.cruise_throttle,
                          telemetry_rate_hz=max(25.0, 5.0 / control_period_s(policies)), signing_key=signing_key,
                          tlog=st.tlog)
    if st.pwm is not None:
        link_cfg.steering_pwm_us = link_cfg.throttle_pwm_us = st.pwm
    with contextlib.ExitStack() as closing:   # closed last in, first out
        session = open_session(list(st.zenoh_connect), list(st.zenoh_listen), st.zenoh_config)
        closing.callback(session.close)
        radar = RadarSubscriber(session, st.radar_key)
        closing.callback(radar.close)
        log = LogFile(st.log) if st.log else None   # LogFileError: checked by usv-runtime before this
        if log is not None:
            closing.callback(log.close)
        if st.preflight and (refused := preflight_gate(st, policies, radar, signing_key is not None, log)) is not None:
            return refused   # nothing was sent to the vehicle: MAVSDK only read it
        status = StatusPublisher(session, st.status_key)
        commands = CommandSubscriber(session, st.command_key)
        closing.callback(commands.close)
        link = VehicleLink(st.link, link_cfg)
        closing.callback(link.close)
        runner = MissionRunner(st, mission, policies, link, radar, status, log)
        runner.commands = commands
        runner.tracks_publisher, runner.recorder = StatusPublisher(session, st.tracks_key), recorder
        runner.mission_sha256 = file_sha256(st.mission_path)
        runner.resume_state = resume
        if runner_box is not None:
            runner_box["runner"] = runner
        return _run_to_the_end(runner)


def _run_to_the_end(runner: MissionRunner) -> int:
    """The mission, its ending said and logged, and the vehicle released (:meth:`MissionRunner.shutdown`)."""
    link, radar = runner.link, runner.radar
    code = EXIT_VEHICLE
    try:
        with signals_raise_interrupted():
            code = runner.run()
            if code == EXIT_OK and "mission_time_s" in runner.summary:   # not a dry run's end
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
        if not runner.summary:   # an unfinished run's figures, counted as a finished one's
            runner.summary = runner.figures()
        if code != EXIT_LINK_LOST:
            runner.shutdown()
        runner.log({"summary": runner.summary, "exit_code": code, "mavlink": {
            "other_systems_ignored": link.telemetry.ignored_foreign, "bad_data": link.telemetry.bad_data,
            "signing_refused": refused_count(link.conn)}, "radar": {
            "received": radar.received, "malformed": radar.malformed}})
    return code
