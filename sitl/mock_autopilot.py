"""Mock autopilot: a MAVLink vehicle that answers like an ArduRover boat (``usv-mock-autopilot``).

A functional core and an imperative shell, one concern per module:

================================  ==========================================================
:mod:`sitl.autopilot_vehicle`     :class:`Vehicle`, the pure core: state on the simulation
                                  clock — boot, readiness, arming, modes, GCS failsafe, RC
                                  overrides → servo outputs → the hull of :mod:`sitl.hulls`
:mod:`sitl.autopilot_handlers`    incoming MAVLink (a mixin of :class:`Vehicle`): heartbeat,
                                  commands, ``SET_MODE``, streams, RC override, parameters,
                                  mission, timesync
:mod:`sitl.autopilot_telemetry`   outgoing MAVLink (a mixin of :class:`Vehicle`): telemetry
                                  messages and per-link stream schedules
:mod:`sitl.autopilot_modes`       ArduRover's mode numbers and flags
:mod:`sitl.autopilot_params`      the typed parameter table with ArduPilot's legacy aliases
:mod:`sitl.autopilot_presets`     :class:`VehicleConfig` and the per-hull defaults
:mod:`sitl.autopilot_shell`       :class:`MockAutopilot`: pymavlink endpoints, pacing, logging
this module                       the command line (:func:`main`)
================================  ==========================================================

:meth:`Vehicle.handle` takes one decoded MAVLink message and :meth:`Vehicle.step` advances
the simulation; both return the messages to send as ``(link, message)`` pairs (``link`` None =
every link). No sockets, no wall clock: everything runs on the simulation clock, so the logic
is tested without the network. :class:`MockAutopilot` receives from every endpoint without
blocking, steps the vehicle at a fixed physics rate (50 Hz of simulation time by default)
with the simulation clock running ``SIM_SPEEDUP`` × wall time, and sends what the core returns.

What follows ArduRover (its 4.7-dev source: ``Rover/``, ``libraries/GCS_MAVLink``,
``libraries/RC_Channel``, ``libraries/AR_Motors``, ``libraries/SITL/SIM_Sailboat.cpp``) and
what differs is listed in ``docs/mock-autopilot.md``. The boat is one of the hull presets
of :mod:`sitl.hulls`, driven by servo 1 (steering) and servo 3 (throttle).

Frames: the hull state is world ENU (:mod:`sitl.vessel`); every MAVLink field is NED and
converted through :mod:`runtime.conventions` only.
"""

from __future__ import annotations

import argparse
import signal
import sys

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from runtime.signing import SigningKeyError, load_signing_key
from sitl import hulls as H
# the public names of the mock autopilot, importable from here
from sitl.autopilot_handlers import FORCE_ARM_MAGIC
from sitl.autopilot_modes import (ACRO, AUTO, CIRCLE, DOCK, FOLLOW, GUIDED, HOLD, INITIALISING, LOITER, MANUAL,
                                  MODE_NUMBERS, MODES, RTL, SIMPLE, SMART_RTL, STEERING, ModeInfo)
from sitl.autopilot_params import PARAM_ALIASES, Params, ParamSpec
from sitl.autopilot_presets import READY_AFTER_DEFAULT_S, VehicleConfig
from sitl.autopilot_shell import MockAutopilot, normalise_endpoint
from sitl.autopilot_telemetry import (FLIGHT_SW_VERSION, MESSAGE_IDS, MESSAGE_NAMES, SEV_CRITICAL, SEV_INFO,
                                      SEV_NOTICE, SEV_WARNING, STREAMS, LinkState, Out, TelemetryStreams)
from sitl.autopilot_vehicle import FIRMWARE_TEXT, PREARM_DISPLAY_PERIOD_S, PREARM_NOT_READY, Vehicle
from sitl.vessel import VesselParams, parse_overrides

M = mavlink

__all__ = [
    "ACRO", "AUTO", "CIRCLE", "DOCK", "FIRMWARE_TEXT", "FLIGHT_SW_VERSION", "FOLLOW", "FORCE_ARM_MAGIC", "GUIDED",
    "HOLD", "INITIALISING", "LOITER", "M", "MANUAL", "MESSAGE_IDS", "MESSAGE_NAMES", "MODES", "MODE_NUMBERS",
    "PARAM_ALIASES", "PREARM_DISPLAY_PERIOD_S", "PREARM_NOT_READY", "READY_AFTER_DEFAULT_S", "RTL", "SEV_CRITICAL",
    "SEV_INFO", "SEV_NOTICE", "SEV_WARNING", "SIMPLE", "SMART_RTL", "STEERING", "STREAMS", "LinkState",
    "MockAutopilot", "ModeInfo", "Out", "ParamSpec", "Params", "TelemetryStreams", "Vehicle", "VehicleConfig",
    "build_parser", "main", "mavlink", "normalise_endpoint",
]


# ====================================================================== CLI
def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        a, b = (float(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be two numbers separated by a comma, got {text!r}")
    return a, b


def _mode(text: str) -> int:
    t = text.strip().upper()
    if t in MODE_NUMBERS:
        return MODE_NUMBERS[t]
    if t.isdigit() and int(t) in MODES:
        return int(t)
    raise argparse.ArgumentTypeError(f"unknown mode {text!r}; one of {', '.join(MODE_NUMBERS)}")


def _version(text: str) -> tuple[int, int, int]:
    try:
        major, minor, patch = (int(v) for v in text.split("."))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a version X.Y.Z, got {text!r}")
    return major, minor, patch


def _param_values(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            sep = ""
        if not sep:
            raise ValueError(f"--param expects NAME=VALUE, got {item!r}")
    return tuple(out)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="usv-mock-autopilot",
        description="A MAVLink vehicle that answers like an ArduRover boat, for the runtime and ground stations.")
    ap.add_argument("--out", action="append", default=[], metavar="CONN",
                    help="endpoint to send to, e.g. udpout:127.0.0.1:14550 (replies are read on the same socket); "
                         "repeatable")
    ap.add_argument("--listen", action="append", default=[], metavar="CONN",
                    help="endpoint to listen on: udpin:0.0.0.0:14550, udp:..., tcpin:127.0.0.1:5760; repeatable")
    ap.add_argument("--hull", choices=H.HULLS, default="ours", help="hull preset (default %(default)s)")
    ap.add_argument("--speedup", type=float, default=1.0, help="simulation clock / wall clock (default 1)")
    ap.add_argument("--home", type=lambda s: _pair(s, "--home"), default=(22.25, 113.53), metavar="LAT,LON",
                    help="start position and ENU origin (default 22.25,113.53)")
    ap.add_argument("--heading", type=float, default=0.0, metavar="DEG",
                    help="initial heading, degrees clockwise from north (default 0)")
    ap.add_argument("--wind", type=lambda s: _pair(s, "--wind"), default=(0.0, 0.0), metavar="SPEED,DIR_DEG",
                    help="wind m/s and the compass direction it comes from (ours hull only)")
    ap.add_argument("--hull-param", action="append", default=[], metavar="KEY=VALUE",
                    help="a parameter of the ours hull (sitl/vessel.py VesselParams), e.g. yaw_time_constant_s=1.5; "
                         "repeatable")
    ap.add_argument("--ready-after", type=float, default=None, metavar="S",
                    help="sim seconds of simulated GPS/EKF settling before arming is accepted "
                         f"(default {READY_AFTER_DEFAULT_S['ours']:g} for ours, "
                         f"{READY_AFTER_DEFAULT_S['ardurover']:g} for ardurover)")
    ap.add_argument("--init-time", type=float, default=1.0, metavar="S",
                    help="sim seconds in INITIALISING after boot (default 1)")
    ap.add_argument("--initial-mode", type=_mode, default=MANUAL, metavar="NAME",
                    help="mode after INITIALISING (INITIAL_MODE; default MANUAL as in ArduRover)")
    ap.add_argument("--position-before-ready", action="store_true",
                    help="report lat/lon before readiness (ArduPilot reports 0,0 until it has a fix)")
    ap.add_argument("--stream-rate", type=float, default=2.0, metavar="HZ",
                    help="default rate of every telemetry stream group (default 2; ArduRover's is 1)")
    ap.add_argument("--physics-hz", type=float, default=50.0, help="physics rate in sim time (default 50)")
    ap.add_argument("--sysid", type=int, default=1, help="vehicle system id (default 1)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="stop after this many seconds of simulation time")
    ap.add_argument("--log", default=None, metavar="FILE", help="append every message sent and received as a .tlog")
    fail = ap.add_argument_group("a vehicle set up to fail a preflight check (usv-preflight, docs/preflight.md)")
    fail.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                      help="set a parameter at boot, read-only ones too: FRAME_CLASS=1 is a ground rover, "
                           "MAV_GCS_SYSID=254 ignores the runtime's overrides; repeatable")
    fail.add_argument("--refuse-param", action="append", default=[], metavar="NAME",
                      help="refuse PARAM_SET of this parameter as ArduPilot refuses a read-only one; repeatable")
    fail.add_argument("--without-mode", action="append", default=[], type=_mode, metavar="NAME",
                      help="a firmware built without this mode (not listed, not entered); repeatable")
    fail.add_argument("--firmware-version", type=_version, default=(4, 7, 0), metavar="X.Y.Z",
                      help="the ArduRover version reported (default 4.7.0)")
    fail.add_argument("--autopilot-type", type=int, default=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, metavar="N",
                      help="HEARTBEAT autopilot (MAV_AUTOPILOT: 3 ArduPilot, 12 PX4; default 3)")
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="MAVLink 2 signing: sign everything sent and refuse incoming packets not signed with this key "
                         "(RADIO_STATUS/RADIO excepted, as ArduPilot). FILE holds 64 hex digits or a passphrase "
                         "(key = SHA-256 of it, as MAVProxy's 'signing setup'); see docs/security.md")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    endpoints = [normalise_endpoint(c, listen=False) for c in args.out] + \
                [normalise_endpoint(c, listen=True) for c in args.listen]
    if not endpoints:
        endpoints = ["udpout:127.0.0.1:14550"]
    if args.speedup <= 0 or args.physics_hz <= 0:
        print("usv-mock-autopilot: --speedup and --physics-hz must be positive", file=sys.stderr)
        return 2
    signing_key = None
    if args.signing_key is not None:
        try:
            signing_key = load_signing_key(args.signing_key,
                                           warn=lambda w: print(f"usv-mock-autopilot: warning: {w}", file=sys.stderr))
        except SigningKeyError as e:
            print(f"usv-mock-autopilot: --signing-key: {e}", file=sys.stderr)
            return 2
    try:
        hull_params = parse_overrides(args.hull_param)
    except ValueError as e:
        print(f"usv-mock-autopilot: --hull-param: {e}", file=sys.stderr)
        return 2
    if hull_params and args.hull != "ours":
        print("usv-mock-autopilot: --hull-param sets the ours hull's parameters", file=sys.stderr)
        return 2
    try:
        param_values = _param_values(args.param)
    except ValueError as e:
        print(f"usv-mock-autopilot: {e}", file=sys.stderr)
        return 2
    cfg = VehicleConfig(hull=args.hull, home_lat_deg=args.home[0], home_lon_deg=args.home[1],
                        heading_deg=args.heading, wind_speed_mps=args.wind[0], wind_from_deg=args.wind[1],
                        ready_after_s=args.ready_after, init_time_s=args.init_time, initial_mode=args.initial_mode,
                        position_before_ready=args.position_before_ready, stream_rate_hz=args.stream_rate,
                        speedup=args.speedup, sysid=args.sysid,
                        vessel_params=VesselParams().replace(**hull_params) if hull_params else None,
                        param_values=param_values, refused_params=tuple(args.refuse_param),
                        without_modes=tuple(args.without_mode), firmware_version=args.firmware_version,
                        autopilot_type=args.autopilot_type)
    try:
        vehicle = Vehicle(cfg)
    except ValueError as e:
        print(f"usv-mock-autopilot: --param: {e}", file=sys.stderr)
        return 2
    shell = MockAutopilot(vehicle, endpoints, physics_hz=args.physics_hz, duration_s=args.duration,
                          log_path=args.log, out=lambda s: print(s, flush=True), signing_key=signing_key)
    try:
        shell.open()
    except Exception as e:   # a port in use, an unreachable host
        print(f"usv-mock-autopilot: cannot open endpoint: {e}", file=sys.stderr)
        shell.close()
        return 2

    def _stop(signum, frame):
        shell.stop_requested = True

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"usv-mock-autopilot: {vehicle.hull.describe()}, system {vehicle.sysid}, speedup {args.speedup:g}, "
          f"ready after {vehicle.ready_after_s:g} s, on {', '.join(endpoints)}"
          f"{', MAVLink 2 signing on' if signing_key is not None else ''}", flush=True)
    try:
        rc = shell.run()
    finally:
        shell.close()
        for s, h in previous.items():
            signal.signal(s, h)
    st = vehicle.stats
    refused = f", {st['refused_signature']} refused for their signature" if signing_key is not None else ""
    print(f"usv-mock-autopilot: stopped at sim {vehicle.time_s:.1f} s; received {st['received']} "
          f"({st['bad_data']} bad, {st['unhandled']} unhandled, {st['rejected_override']} overrides from "
          f"other systems{refused})", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
