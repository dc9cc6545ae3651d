"""``usv-sim-world``: the simulated world around a MAVLink boat — buoys, obstacle vessels, radar.

It reads the own ship's pose over MAVLink from any vehicle (the mock autopilot or ArduRover
SITL), moves the scenario's obstacle vessels, fires its scripted encounters, ray-casts the
radar (:func:`sitl.radar.cast_radar`) and publishes ROS 2 LaserScans over Zenoh
(:func:`runtime.laserscan.encode_laserscan`; the contract is in ``docs/interfaces.md``), on the
vehicle's clock. One concern per module:

============================  ==============================================================
:mod:`sitl.scenario`          the scenario file (parsing, validation; the model and its
                              placement in local metres in :mod:`sitl.scenario_model`)
:mod:`sitl.world_truth`       :class:`World`, the pure core: obstacle states, triggers,
                              ``advance(t_s, own) -> events``, ``scan(own) -> ranges``, the
                              record. No sockets, no clocks: tests drive it by hand
:mod:`sitl.closest_approach`  the running closest approaches the record reports
:mod:`sitl.world_publisher`   :class:`WorldSim`, the shell: the MAVLink link (a second
                              GCS-class peer, system 254, that never sends RC), the vehicle
                              clock, the scans published, the record written
this module                   the command line (:func:`main`): Zenoh session, signals
============================  ==============================================================

Faults:

=================================  ========================================================
vehicle heartbeat lost > 2 s       publishes nothing (never a stale pose), says so once,
                                   resumes when the heartbeat returns
position/attitude older than       that scan is skipped (a warning once until fresh again)
``MAX_POSE_EXTRAPOLATION_S``
vehicle clock jumps back (reboot)  warns; the world's own time keeps running forward
SIGINT / SIGTERM                   stops, writes the record, exits 0
=================================  ========================================================

Exit codes: 0 stopped (duration reached or a signal), or with --check the scenario is valid;
2 bad scenario file or arguments; 3 the vehicle never answered (no heartbeat or no usable
position in time).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from pathlib import Path

from runtime.interrupt import Interrupted
from runtime.link import LinkConfig, LinkError, VehicleLink
from runtime.radar_input import DEFAULT_RADAR_KEY, DEFAULT_TRUTH_KEY, open_session
from sitl.radar_faults import RadarFaults
from sitl.scenario import ScenarioError, load_scenario
# the public names of the world simulator, importable from here
from sitl.closest_approach import CLOSEST_APPROACH_REPORT_M
from sitl.world_publisher import (HEARTBEAT_LOST_S, HOME_WAIT_S, MAX_CATCH_UP_S, MAX_POSE_EXTRAPOLATION_S, WorldSim,
                                  write_record)
from sitl.world_truth import OwnPose, World, WorldEvent

__all__ = [
    "CLOSEST_APPROACH_REPORT_M", "EXIT_BAD_INPUT", "EXIT_OK", "EXIT_VEHICLE", "HEARTBEAT_LOST_S", "HOME_WAIT_S",
    "MAX_CATCH_UP_S", "MAX_POSE_EXTRAPOLATION_S", "SOURCE_SYSTEM", "Interrupted", "OwnPose", "World", "WorldEvent",
    "WorldSim", "build_parser", "main", "write_record",
]

EXIT_OK, EXIT_BAD_INPUT, EXIT_VEHICLE = 0, 2, 3
SOURCE_SYSTEM = 254
"""A second GCS-class MAVLink peer (the runtime is 255): ArduPilot's RC-override rules concern
SYSID_MYGCS only, and this program never sends RC anyway."""


# =========================================================================== CLI
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-sim-world",
                                 description="The simulated world (buoys, obstacle vessels, radar) around a MAVLink "
                                             "boat: publishes LaserScans over Zenoh on the vehicle's clock.",
                                 epilog=__doc__[__doc__.index("Exit codes"):],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", required=True, type=Path, help="scenario YAML (see docs/scenario-file.md)")
    ap.add_argument("--mission", type=Path, help="fly this mission file instead of the one the scenario names "
                    "(e.g. the same buoys with an origin, as the runtime flies them)")
    what = ap.add_mutually_exclusive_group(required=True)
    what.add_argument("--link", help="pymavlink connection string of the vehicle, e.g. "
                                     "udpin:127.0.0.1:14551 or tcp:127.0.0.1:5762")
    what.add_argument("--check", action="store_true",
                      help="only check the scenario file (and --radar-faults): exit 0 if it is valid, 2 with its "
                           "problems; nothing is started")
    ap.add_argument("--zenoh-connect", action="append", default=[], metavar="EP", help="e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--zenoh-listen", action="append", default=[], metavar="EP")
    ap.add_argument("--zenoh-config", type=Path, help="a standard Zenoh JSON5 config file")
    ap.add_argument("--radar-key", default=DEFAULT_RADAR_KEY, help="default %(default)s")
    ap.add_argument("--truth-key", default=DEFAULT_TRUTH_KEY,
                    help="publish the vessels' true positions here each scan, JSON (default %(default)s; "
                         "'' publishes none)")
    ap.add_argument("--radar-faults", default="", metavar="SPEC",
                    help="inject radar faults, e.g. dropout=0.2,freeze=0.01+2,nan=0.01+1,spurious=0.01+1,clutter=0.5,beams=60+720 "
                         "(see sitl/radar_faults.py)")
    ap.add_argument("--start-on-way", type=float, metavar="MPS",
                    help="the world waits, its vessels at their start positions, until the boat first makes MPS m/s "
                         "over ground, as the closed loop's boat starts under way (default: it runs from the vehicle's "
                         "first position)")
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
        scenario = load_scenario(args.scenario, args.mission)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.check:
        return EXIT_OK
    try:
        session = open_session(args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
    except Exception as exc:  # zenoh raises its own ZError for bad endpoints and config files
        print(f"usv-sim-world: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    link = publisher = truth_publisher = None
    sim = None
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = {}
    starting = [True]

    def on_signal(signum, _frame):
        name = signal.Signals(signum).name
        if sim is not None:
            sim.stop_requested = name
        if starting[0]:
            raise Interrupted(signum)

    try:
        if in_main_thread:
            for s in (signal.SIGINT, signal.SIGTERM):
                previous[s] = signal.signal(s, on_signal)
        publisher = session.declare_publisher(args.radar_key)
        if args.truth_key:
            truth_publisher = session.declare_publisher(args.truth_key, encoding="application/json")
        telemetry_hz = max(10.0, 2.0 * scenario.radar.rate_hz)
        link = VehicleLink(args.link, LinkConfig(source_system=SOURCE_SYSTEM, telemetry_rate_hz=telemetry_hz))
        sim = WorldSim(scenario, link, publisher, duration_s=args.duration, quiet=args.quiet,
                       out=lambda text: print(text, flush=True), radar_faults=radar_faults,
                       truth_publisher=truth_publisher, start_on_way_mps=args.start_on_way)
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
        _undeclare(publisher, truth_publisher)
        if link is not None:
            link.close()
        session.close()


def _undeclare(*publishers) -> None:
    """Undeclare the Zenoh publishers that were declared (a closing session may refuse)."""
    for pub in publishers:
        if pub is not None:
            try:
                pub.undeclare()
            except Exception:
                pass


if __name__ == "__main__":
    sys.exit(main())
