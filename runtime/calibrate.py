"""``usv-calibrate``: measure the boat's steering response and write its vehicle profile.

On a vehicle link (the same connection strings as ``usv-runtime``), in MANUAL with RC
overrides: a straight run at the cruise throttle (the speed it gives), then an IMO-style
zig-zag — rudder one way until the heading has changed by the switch angle, then the other
way, several times. A least-squares fit of the first-order (Nomoto) yaw response to what
the boat did (:func:`runtime.identify.fit_nomoto`) gives K and T; the profile
(:mod:`runtime.vehicle`) goes to ``--out`` for ``usv-runtime --vehicle``. The overrides
are released and HOLD requested at the end, whatever happens (:mod:`runtime.manoeuvre`
leaves them neutral on every way out). Give the boat open water: the zig-zag needs a
circle of about 30 m at 2 m/s.

Exit codes: 0 profile written; 2 bad arguments or output path; 3 vehicle refused (no
heartbeat, no position, mode or arming refused); 4 the boat did not respond (no telemetry,
no speed, no turn, or a response a first-order model does not explain); 130/143 interrupted
(no profile written).
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import date
from pathlib import Path

import numpy as np

from runtime import conventions as cv
from runtime.identify import NomotoFit, effective_rudder, fit_nomoto, resample
from runtime.interrupt import Interrupted, signals_raise_interrupted
from runtime.link import ARDUROVER_MODES, LinkConfig, LinkError, VehicleLink
from runtime.manoeuvre import ManoeuvreError, Sample, run_manoeuvre, zigzag
from runtime.vehicle import VehicleProfile, save_profile

EXIT_OK, EXIT_BAD_INPUT, EXIT_VEHICLE, EXIT_NO_RESPONSE = 0, 2, 3, 4
FIT_STEP_S = 0.04
SETTLE_S = 10.0
MIN_SPEED_MPS = 0.3
MIN_R_SQUARED = 0.8


PROGRESS_EVERY_S = 2.0


class ManoeuvreProgress:
    """``on_sample`` of the manoeuvre: a line every :data:`PROGRESS_EVERY_S` of vehicle time —
    the straight run's speed, then the zig-zag's heading off the base course and its switches."""

    def __init__(self, out, settle_s: float, switches: int):
        self.out, self.settle_s, self.switches = out, settle_s, switches
        self.t0 = self.base = self.last = None
        self.side, self.switched = 0.0, 0

    def __call__(self, s) -> None:
        self.t0 = s.t_s if self.t0 is None else self.t0
        t = s.t_s - self.t0
        if t >= self.settle_s and self.base is None:
            self.base = s.heading_rad
        side = math.copysign(1.0, s.steering) if s.steering else 0.0
        if side and self.side and side != self.side:
            self.switched += 1
        self.side = side or self.side
        if self.last is not None and s.t_s - self.last < PROGRESS_EVERY_S:
            return
        self.last = s.t_s
        if self.base is None:
            self.out(f"usv-calibrate: [{t:5.1f} s] straight run: {s.speed_mps:4.2f} m/s")
            return
        off = -math.degrees(cv.wrap_angle(s.heading_rad - self.base))   # + = to starboard of the base course
        self.out(f"usv-calibrate: [{t:5.1f} s] zig-zag: {off:+5.1f}° off the base course, steering {s.steering:+.2f}, "
                 f"{s.speed_mps:4.2f} m/s, switch {self.switched} of {self.switches}")


class NoResponse(RuntimeError):
    """The boat did not do what a steerable boat does."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-calibrate", description=__doc__.splitlines()[0].strip("`: "),
                                 epilog=__doc__[__doc__.index("Exit codes"):],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--link", required=True, help="pymavlink connection string (udp:, udpin:, tcp:, serial device)")
    ap.add_argument("--out", type=Path, default=Path("vehicle.yaml"), help="profile to write (default %(default)s)")
    ap.add_argument("--name", default="", help="a name for the boat, kept in the profile")
    ap.add_argument("--arm", action="store_true", help="arm the vehicle after switching to MANUAL")
    ap.add_argument("--cruise-throttle", type=float, default=LinkConfig.cruise_throttle,
                    help="normalised throttle of the runs and of the missions (default %(default)s)")
    ap.add_argument("--steering", type=float, default=0.3, help="zig-zag steering, normalised (default %(default)s)")
    ap.add_argument("--switch-deg", type=float, default=30.0, help="zig-zag switch angle, degrees (default %(default)s)")
    ap.add_argument("--switches", type=int, default=8, help="zig-zag rudder switches (default %(default)s)")
    ap.add_argument("--source-system", type=int, default=255, help="our MAVLink system id (SYSID_MYGCS)")
    ap.add_argument("--connect-timeout", type=float, default=30.0)
    ap.add_argument("--position-timeout", type=float, default=120.0)
    ap.add_argument("--arm-timeout", type=float, default=90.0)
    ap.add_argument("--max-time", type=float, default=240.0, help="vehicle seconds the manoeuvre may take")
    return ap


def check_args(args) -> None:
    if not 0.0 < args.cruise_throttle <= 1.0:
        raise ValueError(f"--cruise-throttle expects (0, 1], got {args.cruise_throttle:g}")
    if not 0.1 <= args.steering <= 1.0:
        raise ValueError(f"--steering expects [0.1, 1], got {args.steering:g}")
    if not 5.0 <= args.switch_deg <= 90.0:
        raise ValueError(f"--switch-deg expects [5, 90], got {args.switch_deg:g}")
    if not 2 <= args.switches <= 20:
        raise ValueError(f"--switches expects 2 … 20, got {args.switches}")
    if not args.out.parent.is_dir():
        raise ValueError(f"--out: the folder {args.out.parent} does not exist")


def profile_from_samples(samples: list[Sample], cruise_throttle: float, settle_s: float = SETTLE_S,
                         name: str = "", measured: str = "", dead_zone: float = 0.0) -> tuple[VehicleProfile, NomotoFit]:
    """The profile of a recorded straight run plus zig-zag: the cruise speed over the last
    third of the straight run, K and T fitted over the zig-zag. Raises :class:`NoResponse`."""
    if len(samples) < 20:
        raise NoResponse(f"only {len(samples)} telemetry samples recorded")
    t = np.array([s.t_s for s in samples])
    speed = np.array([s.speed_mps for s in samples])
    straight = (t >= t[0] + settle_s * 2 / 3) & (t < t[0] + settle_s)
    cruise = float(np.median(speed[straight])) if straight.any() else float("nan")
    if not cruise >= MIN_SPEED_MPS:
        raise NoResponse(f"the boat made {cruise:.2f} m/s at throttle {cruise_throttle:g}: is it armed, in MANUAL, "
                         "and does it honour RC overrides (SYSID_MYGCS)?")
    turning = t >= t[0] + settle_s
    if turning.sum() < 20:
        raise NoResponse("the zig-zag never started")
    tt = t[turning]
    _, r = resample(tt, [s.yaw_rate_rps for s in np.array(samples)[turning]], FIT_STEP_S)
    _, u = resample(tt, speed[turning], FIT_STEP_S)
    _, d = resample(tt, effective_rudder(cv.steering_to_rudder([s.steering for s in np.array(samples)[turning]]),
                                         dead_zone), FIT_STEP_S, hold=True)
    fit = fit_nomoto(FIT_STEP_S, r, u, d)
    if fit.r_squared < MIN_R_SQUARED or fit.rudder_gain_per_m <= 0:
        raise NoResponse(f"the yaw rate does not follow the rudder as a steerable boat's does (K "
                         f"{fit.rudder_gain_per_m:.2f} /(m·rad), R² {fit.r_squared:.2f}); check the steering "
                         "channel and its direction")
    return fit.profile(cruise_throttle=cruise_throttle, cruise_speed_mps=cruise, name=name, measured=measured), fit


def calibrate(args, link: VehicleLink, out=print) -> tuple[VehicleProfile, NomotoFit]:
    link.wait_heartbeat(args.connect_timeout)
    out(f"usv-calibrate: vehicle system {link.target_system} found")
    link.request_telemetry()
    link.wait_position(args.position_timeout)
    tel = link.telemetry
    origin = (tel.lat_deg, tel.lon_deg)
    for note in link.read_rc_ranges():
        out(f"usv-calibrate: {note}")
    dead_zone = link.steering_dead_zone()
    link.set_mode(ARDUROVER_MODES["MANUAL"])
    if args.arm:
        link.arm(args.arm_timeout)
    out(f"usv-calibrate: straight run {SETTLE_S:g} s at throttle {args.cruise_throttle:g}, then a "
        f"{args.switch_deg:g}°/{args.switch_deg:g}° zig-zag at steering {args.steering:g}, {args.switches} switches")
    samples = run_manoeuvre(link, zigzag(args.steering, math.radians(args.switch_deg), args.cruise_throttle,
                                         args.switches, settle_s=SETTLE_S), origin, max_duration_s=args.max_time,
                            on_sample=ManoeuvreProgress(out, SETTLE_S, args.switches))
    measured = (f"usv-calibrate --link {args.link} --cruise-throttle {args.cruise_throttle:g} --steering "
                f"{args.steering:g} --switch-deg {args.switch_deg:g} --switches {args.switches}, {date.today()}")
    return profile_from_samples(samples, args.cruise_throttle, name=args.name, measured=measured, dead_zone=dead_zone)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_args(args)
    except ValueError as e:
        print(f"usv-calibrate: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    link = VehicleLink(args.link, LinkConfig(source_system=args.source_system, telemetry_rate_hz=25.0,
                                             cruise_throttle=args.cruise_throttle))
    code = EXIT_VEHICLE
    try:
        with signals_raise_interrupted():
            profile, fit = calibrate(args, link)
            save_profile(profile, args.out)
            print(f"usv-calibrate: {profile.describe()}; fit over {fit.samples} steps, R² {fit.r_squared:.3f}, "
                  f"residual {fit.residual_rms_rps:.3f} rad/s → rudder filter {profile.rudder_filter_s:.2f} s")
            print(f"usv-calibrate: wrote {args.out} (usv-runtime --vehicle {args.out})")
            code = EXIT_OK
    except LinkError as e:
        print(f"usv-calibrate: vehicle: {e}", file=sys.stderr)
    except (ManoeuvreError, NoResponse) as e:
        print(f"usv-calibrate: no usable response, no profile written: {e}", file=sys.stderr)
        code = EXIT_NO_RESPONSE
    except Interrupted as e:
        print(f"usv-calibrate: {e}: stopped, no profile written", file=sys.stderr)
        code = 128 + e.signum
    finally:
        try:
            link.release_rc()
            link.set_mode(ARDUROVER_MODES["HOLD"], timeout_s=3.0)
        except Exception as e:  # the link may be gone: nothing more can be done for the boat
            print(f"usv-calibrate: shutdown: {e}", file=sys.stderr)
        link.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
