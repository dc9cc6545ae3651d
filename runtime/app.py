"""``usv-runtime``: fly a buoy-inspection mission on a MAVLink boat.

The command line: arguments checked (nothing is sent to a vehicle on bad input), the mission
file and the policy files loaded and checked, then the mission flown on ``--link``
(:func:`runtime.fly.fly`) or in the embedded simulator (:mod:`runtime.embedded`):
mission file → checked ONNX policies → Zenoh radar subscription → MAVLink vehicle
(heartbeat, position, MANUAL, optional arming) → a control loop paced by the vehicle's
clock at the policies' control period (:mod:`runtime.control`) → RC overrides → HOLD at the end.

Safety behaviour: the runtime's per-tick rules are :mod:`runtime.control`'s; the link
watchdog, autopilot restarts, signals and resuming are :mod:`runtime.runner`'s; the whole
table for users is docs/runtime.md, "Safety behaviour".

Exit codes: 0 mission completed; 2 bad mission file, policy files, signing key file, or a log or recording
that cannot be written (folder missing or read-only, disk full); 3 vehicle refused or unreachable (a serial
device missing or not permitted, a failed preflight check, no heartbeat, no position, mode or arming refused);
4 vehicle link lost; 5 mission not complete within --max-mission-time (overrides released, HOLD requested);
6 someone else took charge of the vehicle and --on-takeover exit (the vehicle left as they have it); 7 the log
could not be written mid-run, e.g. a full disk (overrides released, HOLD requested); 130/143 interrupted.
Under systemd (Type=notify): READY=1, WATCHDOG=1, STOPPING=1 to $NOTIFY_SOCKET (docs/supervision.md).
Safety behaviour in each situation: docs/runtime.md.
"""

from __future__ import annotations

import argparse
import gc
import grp
import os
import re
import sys
import traceback
from pathlib import Path

from runtime.decide import DecideConfig
from runtime.embedded import run_embedded
from runtime.interrupt import Interrupted, signals_raise_interrupted
from runtime.conventions import parse_pwm
from runtime.link import LinkConfig
from runtime.logfile import LogFileError, check_log_path
from runtime.mission import MissionError, load_mission
from runtime.policy import PolicyFileError, default_models_dir, file_sha256, load_policies
from runtime.preflight.mavsdk_client import ConnectionStringError, mavsdk_url
from runtime.recording.recorder import RecordingError, close_recording, open_recording
from runtime.resume import ResumeError, read_resume_state
from runtime.fly import fly
from runtime.settings import EXIT_BAD_INPUT, EXIT_OK, EXIT_OUTPUT, EXIT_VEHICLE, RunSettings
from runtime.signing import SigningKeyError, load_signing_key
from runtime.vehicle import VehicleProfileError, load_profile


def add_authority_flags(group) -> None:
    """The flags of :mod:`runtime.takeover`: what the runtime does when someone else takes the boat."""
    group.add_argument("--on-takeover", choices=("wait", "exit"), default="wait",
                       help="when someone else takes charge of the vehicle (a mode the runtime did not ask for, a "
                            "disarm, the safety pilot's override switch): wait for the operator's 'resume' "
                            "(default), or end with exit code 6. Either way the runtime stops overriding at once "
                            "and never switches the vehicle back by itself")
    group.add_argument("--no-resume-after-failsafe", action="store_true",
                       help="after the vehicle's GCS failsafe held it in HOLD during a link loss, wait for the "
                            "operator's 'resume' instead of taking MANUAL again once the link is back")
    group.add_argument("--command-key", default="usv/runtime/command",
                       help="Zenoh key of the operator's commands: 'resume' hands the boat back to the runtime "
                            "after a takeover, 'pause' makes it yield")


def add_timeout_flags(ap) -> None:
    ap.add_argument("--radar-timeout", type=float, default=30.0, help="seconds to wait for the first radar scan")
    ap.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for the vehicle")
    ap.add_argument("--position-timeout", type=float, default=120.0, help="seconds to wait for a usable position")
    ap.add_argument("--arm-timeout", type=float, default=90.0, help="seconds to retry arming")
    ap.add_argument("--link-lost-timeout", type=float, default=60.0, help="give up after the link is lost this long")
    ap.add_argument("--max-mission-time", type=float, default=1800.0, help="vehicle seconds before giving up")


def add_output_flags(ap) -> None:
    """What the run leaves behind: its log, telemetry log and recording, and the live view."""
    ap.add_argument("--log", type=Path, help="JSON-lines log of every tick and event (appended to)")
    ap.add_argument("--tlog", type=Path, metavar="FILE.tlog",
                    help="write every MAVLink packet of the vehicle link, sent and received, as a telemetry log "
                         "(MAVProxy's format: mavlogdump.py, MAVExplorer, Mission Planner read it; appended to)")
    ap.add_argument("--record", type=Path, metavar="FILE.mcap",
                    help="record the mission as MCAP for Foxglove (docs/recording.md; the embedded simulator "
                         "always records, default mission.mcap in the run's folder)")
    ap.add_argument("--foxglove", metavar="HOST:PORT",
                    help="serve the mission live to Foxglove on a WebSocket, e.g. 127.0.0.1:8765 (docs/recording.md)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the interrupted mission recorded in --log (same mission file): same origin "
                         "and home, buoys already inspected skipped, the current buoy's θ_total kept")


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
    ap.add_argument("--tracks-key", default="usv/radar/tracks",
                    help="Zenoh key of the radar target tracks, JSON every tick (docs/interfaces.md)")
    ap.add_argument("--models", type=Path, help="policy folder (default: the shipped models/)")
    add_output_flags(ap)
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
    ap.add_argument("--vehicle", type=Path, metavar="FILE",
                    help="vehicle profile YAML measured by usv-calibrate (steering response K and T, cruise "
                         "throttle): sets the rudder filter, the steering lag and the cruise throttle; without "
                         "one the runtime identifies the steering response on its first minute (docs/vehicle.md)")
    ap.add_argument("--cruise-throttle", type=float,
                    help=f"normalised throttle during the mission (default: the profile's, else "
                         f"{LinkConfig.cruise_throttle:g} → 1550 µs, ≈ 2 m/s on ArduPilot's SITL motorboat)")
    ap.add_argument("--rudder-filter", type=float, metavar="TAU_S",
                    help="first-order low-pass on the rudder command, seconds (default: from the vehicle profile or "
                         "the identified response; runtime/vehicle.py)")
    ap.add_argument("--steering-lag", type=float, metavar="S",
                    help="the boat's steering lag in seconds, which the keep-out allows for when it turns the boat "
                         "off a known buoy, --rudder-filter added (default: from the vehicle profile or the "
                         "identified response, 0.8 s until identified)")
    ap.add_argument("--orbit-trim", type=float, metavar="S",
                    help="time constant of the orbit's radial trim, the integral of the cross-track error added to "
                         "the circle policy's d_e, which takes out a steady offset (a boat faster or slower than "
                         f"the policy was trained at, wind, waves); 0: none (default {DecideConfig.orbit_trim_time_constant_s:g} s)")
    ap.add_argument("--override-timeout", type=float, metavar="S",
                    help="set the vehicle's RC_OVERRIDE_TIME to S seconds at start-up (how long a link cut carries "
                         "the last rudder; ArduRover's default 3 s; the value stays stored on the vehicle). "
                         "Default: leave it, and warn above 1 s")
    add_timeout_flags(ap)
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument("--dry-run", type=float, nargs="?", const=60.0, metavar="S",
                    help="at the dock: the whole start-up and S seconds (default 60) of the mission's decisions on "
                         "the live position and radar, logged, with nothing that moves the boat: no MANUAL, no "
                         "arming, no RC override; exit 0 when every part answered")
    ap.add_argument("--fly-despite-failed-preflight", action="store_true",
                    help="fly even when a preflight check fails (the same checks as usv-preflight, run before "
                         "arming; docs/preflight.md): a boat without position, overrides it ignores, no radar …")
    add_authority_flags(ap.add_argument_group("who is in charge (docs/runtime.md, \"Who is in charge\")"))
    sim = ap.add_argument_group("embedded simulator (no --link)")
    sim.add_argument("--scenario", type=Path, help="world scenario (default: the scenario next to the mission "
                                                   "that flies it, else the mission's buoys and no traffic)")
    sim.add_argument("--speedup", type=float, help="simulation clock speed-up (default 5)")
    sim.add_argument("--hull", choices=("ours", "ardurover"), help="mock autopilot hull preset (default ours)")
    sim.add_argument("--hull-param", action="append", default=[], metavar="KEY=VALUE",
                     help="a parameter of the ours hull, e.g. yaw_time_constant_s=1.5 (usv-mock-autopilot --hull-param)")
    sim.add_argument("--out-dir", type=Path, help="parent of the run folders: each run writes its chart, log, figures "
                                                  "and recording into OUT_DIR/<UTC time>/, OUT_DIR/latest links to "
                                                  "the newest (default out/)")
    sim.add_argument("--link-faults", metavar="SPEC", default="",
                     help="put the fault-injecting proxy on the MAVLink link, e.g. drop=0.1,delay_ms=100,jitter_ms=50,"
                          "cut=60+5 (vehicle seconds; see sitl/fault_proxy.py)")
    sim.add_argument("--radar-faults", metavar="SPEC", default="",
                     help="radar faults in the world simulator, e.g. dropout=0.2,nan=0.01+1 (see sitl/radar_faults.py)")
    return ap


class BadInput(ValueError):
    """A flag or file that makes the run impossible: reported, nothing sent to the vehicle."""


def checked_pwm(args) -> tuple[int, int, int] | None:
    if args.steering_lag is not None and not 0 <= args.steering_lag <= 10:
        raise BadInput(f"--steering-lag expects seconds in [0, 10], got {args.steering_lag:g}; nothing sent to the vehicle")
    if args.override_timeout is not None and not 0 < args.override_timeout <= 60:
        raise BadInput(f"--override-timeout expects seconds in (0, 60], got {args.override_timeout:g}; "
                       "nothing sent to the vehicle")
    if args.pwm is None:
        return None
    try:
        return parse_pwm(args.pwm)
    except ValueError as e:
        raise BadInput(str(e)) from None


def checked_signing_key(args) -> bytes | None:
    if args.signing_key is None:
        return None
    if args.link is None:
        raise BadInput("--signing-key signs a vehicle link (--link); the embedded simulator runs unsigned on loopback")
    try:
        return load_signing_key(args.signing_key, warn=lambda w: print(f"usv-runtime: warning: {w}", file=sys.stderr))
    except SigningKeyError as e:
        raise BadInput(f"--signing-key: {e}; nothing sent to the vehicle") from None


def checked_resume(args) -> dict | None:
    """The interrupted run's state with ``--resume``, else None."""
    if not args.resume:
        return None
    if args.link is None:
        raise BadInput("--resume continues a mission on a vehicle (--link); the embedded simulator always starts "
                       "a new world")
    if args.log is None:
        raise BadInput("--resume needs --log FILE, the log of the interrupted run")
    if not _mission_started(args.log):   # a first boot under systemd, or a run that never flew
        print(f"usv-runtime: --resume: {args.log} holds no mission start: nothing to resume, starting the mission",
              file=sys.stderr)
        return None
    try:
        return read_resume_state(args.log, file_sha256(args.mission))
    except ResumeError as e:
        raise BadInput(str(e)) from None


def _mission_started(log: Path) -> bool:
    """Whether the log exists and holds a mission start record (a run that began flying)."""
    try:
        with open(log, "rb") as f:
            return any(b'"mission_start"' in line for line in f)
    except FileNotFoundError:
        return False
    except OSError:
        return True   # unreadable: read_resume_state names the reason


class VehicleUnreachable(RuntimeError):
    """The vehicle link cannot be opened (a serial device missing, not permitted, busy): exit 3."""


def serial_device(link: str) -> str | None:
    """The device of a serial ``--link`` (``/dev/ttyUSB0[,BAUD]``, ``COM3``), else None."""
    text = link.strip()
    if text.startswith("/") or re.fullmatch(r"COM\d+(,\d+)?", text, re.IGNORECASE):
        return text if os.path.exists(text) else text.partition(",")[0]
    return None


def check_serial_device(link: str) -> None:
    """Open and close a serial ``--link`` device (nothing written): :class:`VehicleUnreachable`
    naming the fix when it is missing, not permitted, busy or not a serial device."""
    device = serial_device(link)
    if device is None or os.name != "posix":
        return
    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise VehicleUnreachable(f"--link {device}: no such device (is the autopilot's USB cable or telemetry "
                                 "radio plugged in? ls /dev/serial/by-id/ lists the serial devices)") from None
    except PermissionError:
        try:
            group = grp.getgrgid(os.stat(device).st_gid).gr_name
        except (KeyError, OSError):
            group = None
        fix = (f"add the user to {group}: sudo usermod -aG {group} $USER, then log in again" if group not in (None, "root")
               else 'give the device a group with a udev rule, e.g. GROUP="dialout", MODE="0660"')
        raise VehicleUnreachable(f"--link {device}: permission denied ({fix})") from None
    except OSError as e:
        raise VehicleUnreachable(f"--link {device}: cannot open it: {e.strerror or e}") from None
    try:
        if not os.isatty(fd):
            raise VehicleUnreachable(f"--link {device}: not a serial device")
    finally:
        os.close(fd)


def checked_log(args) -> None:
    for flag, path in (("--log", args.log), ("--tlog", args.tlog)):
        if path is not None:
            try:
                check_log_path(path)
            except LogFileError as e:
                raise BadInput(f"{flag}: {e}; nothing sent to the vehicle") from None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    with signals_raise_interrupted():   # SIGINT and SIGTERM end every stage, the preflight's too
        try:
            return _main(args)
        except Interrupted as e:
            print(f"usv-runtime: {e}: stopped", file=sys.stderr)
            code = 128 + e.signum
    gc.collect()   # what the interrupted stage held (a Zenoh session) released: its threads end
    return code


def _main(args) -> int:
    try:
        mission = load_mission(args.mission)
    except MissionError as e:
        print(f"usv-runtime: invalid mission, nothing sent to the vehicle:\n{e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        pwm = checked_pwm(args)
        vehicle = load_profile(args.vehicle) if args.vehicle is not None else None
        signing_key = checked_signing_key(args)
        policies = load_policies(args.models or default_models_dir())
        if args.link is not None and (args.link_faults or args.radar_faults):
            raise BadInput("--link-faults and --radar-faults belong to the embedded simulator (no --link); on a "
                           "vehicle link put usv-fault-proxy between the autopilot and the runtime")
        checked_log(args)
        resume = checked_resume(args)
        if args.dry_run is not None and (args.arm or not 0 < args.dry_run < float("inf")):
            raise BadInput("--dry-run moves nothing: give it seconds > 0 and no --arm" if args.arm else
                           f"--dry-run: seconds > 0, got {args.dry_run:g}")
        if args.orbit_trim is not None and not 0.0 <= args.orbit_trim < float("inf"):
            raise BadInput(f"--orbit-trim: a time constant in seconds ≥ 0 (0: no trim), got {args.orbit_trim:g}")
        if args.link is not None:
            mavsdk_url(args.link)   # the preflight's MAVSDK client must take it too
    except (BadInput, PolicyFileError, VehicleProfileError, ConnectionStringError) as e:
        print(f"usv-runtime: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    settings = RunSettings.from_args(args, pwm, vehicle)
    if args.link is None:   # the built-in simulator on loopback
        return run_embedded(settings, args, mission, policies)
    if resume is not None and resume["complete"]:
        print(f"usv-runtime: {args.log} shows this mission complete: nothing to resume", file=sys.stderr)
        return EXIT_OK
    try:
        check_serial_device(args.link)
    except VehicleUnreachable as e:
        print(f"usv-runtime: {e}; nothing sent to the vehicle", file=sys.stderr)
        return EXIT_VEHICLE
    try:
        recorder = open_recording(args.record, args.foxglove)
    except RecordingError as e:
        print(f"usv-runtime: {e}; nothing sent to the vehicle", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return flown(settings, mission, policies, resume, signing_key, recorder)
    finally:
        close_recording(recorder)


def flown(settings, mission, policies, resume, signing_key, recorder) -> int:
    """:func:`runtime.fly.fly`, its faults as one line and an exit code (``fly`` has closed its
    Zenoh session, link and log by then, so the process ends)."""
    box: dict = {}
    started = "the mission ended: overrides released, HOLD requested"
    try:
        return fly(settings, mission, policies, runner_box=box, resume=resume, signing_key=signing_key,
                   recorder=recorder)
    except LogFileError as e:
        print(f"usv-runtime: {e}; {started if box else 'nothing sent to the vehicle'}; the log is kept up to "
              "the error", file=sys.stderr)
        return EXIT_OUTPUT
    except (ConnectionStringError, OSError) as e:   # MAVSDK or pymavlink refusing the link: a device gone, a port in use
        print(f"usv-runtime: vehicle link {settings.link}: {getattr(e, 'strerror', None) or e}; "
              f"{'the mission ended' if box else 'nothing sent to the vehicle'}", file=sys.stderr)
        return EXIT_VEHICLE
    except Exception:   # a fault with no rule of its own: its traceback, and the process still ends
        print("usv-runtime: internal error, please report it:", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
