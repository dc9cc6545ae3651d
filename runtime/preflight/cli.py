"""``usv-preflight``: is this boat ready for usv-runtime? And, with ``--fix``, make it so.

Checks the vehicle through MAVSDK — an independent second MAVLink client — on the same
connection strings as ``usv-runtime --link``, the radar on Zenoh and the policy files, and
prints a table: each check pass, warn, unknown (a warning) or fail, with its reason and its fix
(docs/preflight.md). Nothing is written to the vehicle without ``--fix``, which shows the
parameter changes it recommends, writes them with MAVSDK's Param plugin and reads them back.

Exit codes: 0 ready (warnings listed); 1 a check failed (with --strict: or warned; with --fix:
or a parameter did not take); 2 bad input (flags, a connection string MAVSDK cannot take, a
vehicle profile that cannot be read).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from runtime.conventions import parse_pwm
from runtime.link import LinkConfig
from runtime.policy import default_models_dir
from runtime.preflight.facts import Expectations
from runtime.preflight.mavsdk_client import ConnectionStringError, mavsdk_url
from runtime.preflight.onboard import load_policy_facts
from runtime.preflight.report import as_json, changes_text, summary, table
from runtime.preflight.run import Preflight, Waits, fix, preflight
from runtime.vehicle import VehicleProfileError, load_profile

EXIT_READY, EXIT_NOT_READY, EXIT_BAD_INPUT = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-preflight", description=__doc__.splitlines()[0].strip("`: "),
                                 epilog=__doc__[__doc__.index("Exit codes"):],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--link", required=True, help="the vehicle, as usv-runtime --link: udpin:HOST:PORT, udp:, udpout:, "
                                                  "tcp:HOST:PORT, tcpin:, or a serial device /dev/ttyUSB0[,BAUD]")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--strict", action="store_true", help="count warnings as failures")
    ap.add_argument("--fix", action="store_true", help="write the recommended parameters and read them back")
    run = ap.add_argument_group("what usv-runtime will be told (its flags, same defaults)")
    run.add_argument("--source-system", type=int, default=255, help="the runtime's MAVLink system id")
    run.add_argument("--target-system", type=int)
    run.add_argument("--steering-channel", type=int, default=1)
    run.add_argument("--throttle-channel", type=int, default=3)
    run.add_argument("--pwm", help="RC PWM min,trim,max in µs for both channels")
    run.add_argument("--vehicle", type=Path, metavar="FILE", help="vehicle profile (usv-calibrate)")
    run.add_argument("--cruise-throttle", type=float, help=f"default: the profile's, else {LinkConfig.cruise_throttle:g}")
    run.add_argument("--models", type=Path, help="policy folder (default: the shipped models/)")
    run.add_argument("--zenoh-connect", action="append", default=[], metavar="EP")
    run.add_argument("--zenoh-listen", action="append", default=[], metavar="EP")
    run.add_argument("--zenoh-config", type=Path)
    run.add_argument("--radar-key", default="usv/radar/scan")
    wait = ap.add_argument_group("how long to wait")
    wait.add_argument("--connect-timeout", type=float, default=10.0, help="seconds for the vehicle to answer")
    wait.add_argument("--wait", type=float, default=30.0,
                      help="seconds for its GPS, EKF, home and pre-arm checks to come good (default %(default)s)")
    wait.add_argument("--radar-timeout", type=float, default=10.0, help="seconds for the first radar scan")
    wait.add_argument("--radar-window", type=float, default=2.0, help="seconds of scans counted for the rate")
    return ap


class BadInput(ValueError):
    pass


def expectations(args) -> Expectations:
    """The runtime's side of the checks from the flags; raises :class:`BadInput`."""
    pwm = None
    if args.pwm is not None:
        try:
            pwm = parse_pwm(args.pwm)
        except ValueError as e:
            raise BadInput(str(e)) from None
    try:
        profile = load_profile(args.vehicle) if args.vehicle is not None else None
    except VehicleProfileError as e:
        raise BadInput(str(e)) from None
    for flag, value in (("--steering-channel", args.steering_channel), ("--throttle-channel", args.throttle_channel)):
        if not 1 <= value <= 8:
            raise BadInput(f"{flag} expects a channel 1 … 8, got {value}")
    if not 1 <= args.source_system <= 255:
        raise BadInput(f"--source-system expects 1 … 255, got {args.source_system}")
    for flag in ("connect_timeout", "wait", "radar_timeout", "radar_window"):
        if not getattr(args, flag) >= 0:
            raise BadInput(f"--{flag.replace('_', '-')} expects seconds ≥ 0, got {getattr(args, flag)}")
    source, throttle = ("flag", args.cruise_throttle) if args.cruise_throttle is not None else (
        ("profile", profile.cruise_throttle) if profile and profile.cruise_throttle else
        ("default", LinkConfig.cruise_throttle))
    if not 0 < throttle <= 1:
        raise BadInput(f"--cruise-throttle expects (0, 1], got {throttle:g}")
    return Expectations(source_system=args.source_system, target_system=args.target_system,
                        steering_channel=args.steering_channel, throttle_channel=args.throttle_channel, pwm=pwm,
                        cruise_throttle=throttle, cruise_throttle_source=source, profile=profile)


def _run(args, url: str, e: Expectations, out) -> Preflight:
    from runtime.radar_input import RadarSubscriber, open_session
    policies = load_policy_facts(args.models or default_models_dir())
    waits = Waits(args.connect_timeout, args.wait, args.radar_timeout, args.radar_window)
    try:
        session = open_session(args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
    except Exception as e:   # ValueError for a malformed endpoint, zenoh.ZError for one Zenoh refuses
        raise BadInput(f"Zenoh: {e}") from None
    try:
        radar = RadarSubscriber(session, args.radar_key)
        try:
            pre = preflight(url, e, radar, policies, waits)
        finally:
            radar.close()
    finally:
        session.close()
    if args.fix and pre.changes:
        out(f"usv-preflight: --fix writes {len(pre.changes)} parameter(s):\n{changes_text(pre.changes)}")
        pre = fix(pre, url, e, policies, waits)
        for name, f in pre.fixed.items():
            got = "no answer" if f["read_back"] is None else f"{f['read_back']:g}"
            state = "set" if name not in pre.fix_failed() else f"NOT set ({f['error'] or 'refused'}): it reads {got}"
            out(f"usv-preflight: {name} {state}" + (f" (read back {got})" if name not in pre.fix_failed() else ""))
    elif args.fix:
        out("usv-preflight: --fix: no parameter to change")
    return pre


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        e = expectations(args)
        url = mavsdk_url(args.link)
        say = (lambda s: print(s, file=sys.stderr)) if args.json else print
        pre = _run(args, url, e, say)
    except (BadInput, ConnectionStringError) as err:
        print(f"usv-preflight: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    ready = pre.ready(args.strict)
    code = EXIT_READY if ready else EXIT_NOT_READY
    if args.json:
        print(json.dumps(as_json(args.link, url, pre.checks, ready, code, pre.changes, pre.fixed), indent=2))
        return code
    print(f"usv-preflight: {args.link} (MAVSDK {url})\n{table(pre.checks)}")
    if pre.changes and not args.fix:
        print(f"usv-preflight --fix would set:\n{changes_text(pre.changes)}")
    print(f"usv-preflight: {summary(pre.checks, ready, args.strict)}"
          + (f"; --fix did not take: {', '.join(pre.fix_failed())}" if pre.fix_failed() else ""))
    return code


if __name__ == "__main__":
    sys.exit(main())
