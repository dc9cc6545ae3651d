"""Record open-loop manoeuvres of ArduPilot's SITL motorboat into tests/data/ardurover/.

    ARDUROVER_SITL=/path/ardurover ARDUROVER_DEFAULTS=/path/rover.parm,/path/motorboat.parm \\
        python bench/record_ardurover_traces.py [--instance 5] [--speedup 5] [--out tests/data/ardurover]

Starts its own ArduRover SITL (frame ``motorboat``, instance ``--instance``: MAVLink on TCP
5760 + 10·I) in a scratch folder with waves off (an extra parameter file with
``SIM_WAVE_ENABLE 0``), waits until the EKF uses GPS, arms in MANUAL and flies with
:func:`runtime.manoeuvre.run_manoeuvre`:

* ``rudder_step_{+,-}{025,050,100}``: straight at the cruise throttle (rc 1549 µs, about
  2 m/s), then steering ±0.25/±0.5/±1.0 held, then straight again;
* ``zigzag_20_20``: the IMO 20°/20° zig-zag (servo steering 20° of the simulator's 35°);
* ``throttle_steps``: straight, throttle up in steps, down in steps, then a coast-down at
  neutral.

Each becomes one CSV (comment header: command, ArduRover version, date; then one row per
sample, downsampled to ``--rate`` Hz plus every row where a command changes). Columns:
``t_s`` (vehicle time from the start of the manoeuvre), ``rc1_us``/``rc3_us`` (the RC
override sent right after this sample, i.e. in force from ``t_s`` until the next row),
``steering``/``throttle`` (the same, normalised), ``yaw_rate_rps`` (ENU, + =
counter-clockwise), ``speed_mps`` (along the heading), ``heading_rad`` (ENU), ``x_m``/``y_m``.
The SITL is killed at the end, whatever happens.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime import conventions as cv  # noqa: E402
from runtime.link import ARDUROVER_MODES, MAV, LinkConfig, VehicleLink  # noqa: E402
from runtime.manoeuvre import run_manoeuvre, step_schedule, zigzag  # noqa: E402
from sitl.ardurover import find_binary, find_defaults  # noqa: E402

FALLBACK_VERSION = "V4.7.0-dev 2598e9d4"
HOME = (22.25, 113.53)
PWM = (1000, 1500, 2000)
DEAD_ZONE_US = 30


def rc_norm(rc_us: int) -> float:
    """RC µs → the normalised override that :func:`runtime.conventions.normalised_to_pwm` sends as it."""
    return float(cv.pwm_to_normalised(rc_us, *PWM))


def rc_for_servo_fraction(fraction: float) -> int:
    """RC µs whose servo output (after the 30 µs dead zone) is ``fraction`` of full travel."""
    return int(round(1500 + math.copysign(DEAD_ZONE_US + (500 - DEAD_ZONE_US) * abs(fraction), fraction)))


CRUISE_RC = 1549
"""≈ 2 m/s: servo 1520 → sqrt(0.2·20) = 2.0 m/s on the SITL motorboat."""


def manoeuvres():
    cruise = rc_norm(CRUISE_RC)
    out = {}
    for s in (0.25, 0.5, 1.0):
        for sign, tag in ((1, "+"), (-1, "-")):
            out[f"rudder_step_{tag}{int(s * 100):03d}"] = (
                step_schedule([(0.0, cruise, 6.0), (sign * s, cruise, 10.0), (0.0, cruise, 5.0)]), 40.0)
    out["zigzag_20_20"] = (zigzag(rc_norm(rc_for_servo_fraction(20 / 35)), math.radians(20), cruise,
                                  n_switches=10, settle_s=6.0), 120.0)
    levels = [CRUISE_RC, 1570, 1650, 1750, 1650, 1570, CRUISE_RC, 1500]
    out["throttle_steps"] = (step_schedule([(0.0, rc_norm(rc), 10.0 if rc != 1500 else 15.0) for rc in levels]),
                             120.0)
    return out


# ------------------------------------------------------------------ the SITL
def launch(binary, defaults, instance, speedup, workdir: Path):
    nowaves = workdir / "nowaves.parm"
    nowaves.write_text("SIM_WAVE_ENABLE 0\n")
    cmd = [str(binary), "-w", "-S", "-I", str(instance), "--model", "motorboat", "--speedup", f"{speedup:g}",
           "--home", f"{HOME[0]},{HOME[1]},0,0", "--defaults", ",".join([*map(str, defaults), str(nowaves)])]
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=open(workdir / "sitl.log", "w"), stderr=subprocess.STDOUT)
    port = 5760 + 10 * instance
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"SITL exited with {proc.returncode}; see {workdir / 'sitl.log'}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return proc, port
        except OSError:
            time.sleep(0.2)
    proc.kill()
    raise TimeoutError(f"SITL did not open TCP {port}")


def prepare(link: VehicleLink, log) -> str:
    link.wait_heartbeat(30)
    link.wait_position(120)
    ok = link.wait_for(lambda: any("using GPS" in s for s in link.telemetry.statustext)
                       or (link.telemetry.boot_s or 0) > 60, 120)
    if not ok:
        raise RuntimeError("EKF never used GPS")
    for note in link.read_rc_ranges():
        log(note)
    if link.cfg.steering_pwm_us != PWM or link.cfg.throttle_pwm_us != PWM:
        raise RuntimeError(f"unexpected RC ranges {link.cfg.steering_pwm_us} {link.cfg.throttle_pwm_us}")
    params = link.read_params(["SIM_WAVE_ENABLE", "RC1_DZ", "RC3_DZ", "MOT_SLEWRATE"])
    log(f"parameters: {params}")
    if params.get("SIM_WAVE_ENABLE", 1) != 0:
        raise RuntimeError("waves are on")
    link.set_mode(ARDUROVER_MODES["MANUAL"])
    link.arm(120)
    return firmware_version(link)


class Heard:
    """Every STATUSTEXT and the AUTOPILOT_VERSION the vehicle sends (a pymavlink message hook:
    the link keeps only the last 20 texts, and the boot banner comes first)."""

    def __init__(self, link: VehicleLink):
        self.texts: list[str] = []
        self.version = None
        link.conn.message_hooks.append(self)

    def __call__(self, _conn, msg):
        if msg.get_type() == "STATUSTEXT":
            self.texts.append(msg.text)
        elif msg.get_type() == "AUTOPILOT_VERSION":
            self.version = msg


def firmware_version(link: VehicleLink) -> str:
    """'ArduRover V4.7.0-dev (2598e9d4)' from the boot banner, else AUTOPILOT_VERSION, else the README's."""
    heard = link.heard
    banner = [t.strip() for t in heard.texts if t.startswith("ArduRover V")]
    if banner:
        return f"{banner[0]} (boot STATUSTEXT)"
    link.wait_for(lambda: heard.version is not None, 3.0, resend=lambda: link.command_long(
        MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    v = heard.version
    if v is None:
        return f"{FALLBACK_VERSION} (from the SITL build's README: the vehicle did not say)"
    sw = v.flight_sw_version
    types = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}
    git = bytes(v.flight_custom_version[:8]).decode("ascii", "replace").rstrip("\0")
    return f"V{sw >> 24}.{(sw >> 16) & 255}.{(sw >> 8) & 255}{types.get(sw & 255, '')} {git} (AUTOPILOT_VERSION)"


# ------------------------------------------------------------------ the CSV
def rows(samples, rate_hz):
    """Rows at ``rate_hz`` plus every row where the command changes; command = what was sent after it."""
    commands = [(s.steering, s.throttle) for s in samples[1:]] + [(0.0, 0.0)]
    t0, keep, next_t = samples[0].t_s, [], -math.inf
    for i, (s, c) in enumerate(zip(samples, commands)):
        changed = i == 0 or c != commands[i - 1] or i == len(samples) - 1
        if changed or s.t_s >= next_t - 1e-6:
            keep.append((s, c))
            next_t = s.t_s + 1.0 / rate_hz
    for s, (steer, thr) in keep:
        yield (f"{s.t_s - t0:.3f},{cv.normalised_to_pwm(steer, *PWM)},{cv.normalised_to_pwm(thr, *PWM)},"
               f"{steer:.4f},{thr:.4f},{s.yaw_rate_rps:.5f},{s.speed_mps:.4f},{s.heading_rad:.5f},"
               f"{s.x_m:.3f},{s.y_m:.3f}")


def write_csv(path: Path, samples, header: list[str], rate_hz: float) -> int:
    lines = [f"# {h}" for h in header]
    lines.append("t_s,rc1_us,rc3_us,steering,throttle,yaw_rate_rps,speed_mps,heading_rad,x_m,y_m")
    lines += list(rows(samples, rate_hz))
    path.write_text("\n".join(lines) + "\n")
    return path.stat().st_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--instance", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="SITL speed-up; keep 1: the override's wall latency becomes speedup × longer in vehicle time")
    ap.add_argument("--out", type=Path, default=ROOT / "tests" / "data" / "ardurover")
    ap.add_argument("--rate", type=float, default=10.0, help="rows per second of vehicle time in the CSV")
    ap.add_argument("--only", nargs="*", help="names of the manoeuvres to fly (default: all)")
    args = ap.parse_args(argv)
    binary = find_binary()
    defaults = find_defaults(binary)
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python bench/record_ardurover_traces.py " + " ".join(argv if argv is not None else sys.argv[1:])
    log = lambda m: print(m, flush=True)  # noqa: E731
    with tempfile.TemporaryDirectory(prefix="ardurover-traces-") as tmp:
        proc, port = launch(binary, defaults, args.instance, args.speedup, Path(tmp))
        link = None
        try:
            link = VehicleLink(f"tcp:127.0.0.1:{port}", LinkConfig(telemetry_rate_hz=25.0))
            link.heard = Heard(link)
            version = prepare(link, log)
            log(f"armed in MANUAL; firmware {version!r}")
            origin = link.telemetry.home or HOME
            for name, (controller, max_s) in manoeuvres().items():
                if args.only and name not in args.only:
                    continue
                # start every manoeuvre from rest, straight
                run_manoeuvre(link, step_schedule([(0.0, 0.0, 12.0)]), origin, max_duration_s=20.0)
                samples = run_manoeuvre(link, controller, origin, max_duration_s=max_s, rate_hz=25.0)
                header = [f"ArduRover SITL motorboat trace '{name}', recorded by: {command.strip()}",
                          f"firmware: {version}; frame motorboat, defaults rover.parm + motorboat.parm + "
                          f"SIM_WAVE_ENABLE 0; speedup {args.speedup:g}; date {dt.date.today().isoformat()}",
                          "rc1_us/rc3_us: RC override sent right after the row's sample (in force until the next row);"
                          " yaw_rate_rps and heading_rad ENU (+ counter-clockwise); speed_mps along the heading"]
                size = write_csv(args.out / f"{name}.csv", samples, header, args.rate)
                log(f"{name}: {len(samples)} samples, {samples[-1].t_s - samples[0].t_s:.1f} s -> "
                    f"{args.out / (name + '.csv')} ({size} bytes)")
        finally:
            if link is not None:
                link.close()
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    sys.exit(main())
