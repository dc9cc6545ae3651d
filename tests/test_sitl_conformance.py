"""Start-up conformance: the SAME test against the mock's ArduRover preset and ArduRover SITL.

Through the runtime's own client (:class:`runtime.link.VehicleLink`, recording what it hears):
heartbeat (type 11 surface boat, autopilot 3 ArduPilot), parameters (RC1_MIN/TRIM/MAX,
RC_OVERRIDE_TIME, FRAME_CLASS = 2), HOLD then MANUAL set and confirmed from the heartbeat,
arming retried until pre-arm passes (bounded), telemetry at the requested rate on the vehicle
clock, an RC override honoured (yaw-rate sign, SERVO_OUTPUT_RAW by ArduRover's arithmetic), and
HOLD at the end with the throttle servo at trim.

Where the mock and SITL legitimately differ, :data:`DIFFERENCES` says so and the test
branches on it explicitly; everything else is asserted identically.
"""

from __future__ import annotations

import math
import sys
import time

import pytest

from runtime.embedded import free_port
from runtime.link import ARDUROVER_MODES, LinkConfig, VehicleLink
from sitl.ardurover import ArduRoverSitl
from sitl_support import SITL_SPEEDUP, leftovers, my_children, require_sitl, spawn, stop_process

MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA = 11, 3
TELEMETRY_HZ = 25.0
"""The rate the runtime asks for (``runtime.fly.fly``: max(25, 5 / control period))."""
RATE_TOLERANCE = 0.10
"""Measured rate within ±10 % of the requested one, counted over 10 s of the vehicle clock."""
STEER_RC_US = (1700, 1300)
THROTTLE_RC_US = 1700
DEAD_ZONE_US = 30

DIFFERENCES = {
    "mock": {
        # the mock's ArduRover preset accepts arming 2 s (sim) after boot (--ready-after 2): by
        # the time the test asks, that may have passed, so refusals may or may not come first
        "armable_from_s": 2.0,
        "prearm_refusals_expected": False,
    },
    "sitl": {
        "armable_from_s": 25.0,
        # ArduRover refuses to arm for ~33 s (sim) while GPS and EKF settle, saying why
        # ("PreArm: …"; from 4.7 on "Arm: …" for the checks made when arming is asked for)
        "prearm_refusals_expected": True,
    },
}


def ardurover_servo(rc_us: int, trim: int = 1500, lo: int = 1000, hi: int = 2000,
                    dz: int = DEAD_ZONE_US) -> int:
    """ArduRover's RC → servo in MANUAL for a 1000/1500/2000 channel with a dead zone:
    servo = trim ± 500·(|rc − trim| − dz)/(half-range − dz), rounded toward trim."""
    off = abs(rc_us - trim)
    if off <= dz:
        return trim
    half = (hi - trim) if rc_us > trim else (trim - lo)
    return trim + int(math.copysign(math.floor(half * (off - dz) / (half - dz)), rc_us - trim))


def test_servo_arithmetic_matches_the_measured_sitl_figure():
    assert ardurover_servo(1700) == 1680 and ardurover_servo(1300) == 1320 and ardurover_servo(1520) == 1500


class RecordingLink(VehicleLink):
    """The runtime's client, keeping every message it takes with the local time it came."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.heard: list[tuple[float, object]] = []

    def _handle(self, msg) -> int:
        taken = super()._handle(msg)
        if msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == self.target_system:
            self.heard.append((self.clock(), msg))
        return taken

    def last(self, kind: str):
        return next((m for _t, m in reversed(self.heard) if m.get_type() == kind), None)

    def of(self, kind: str, since: float = -math.inf) -> list:
        return [m for t, m in self.heard if t >= since and m.get_type() == kind]

    def run_for(self, vehicle_s: float, every_s: float = 0.2, action=None, wall_limit_s: float = 30.0) -> None:
        """Keep the link going for ``vehicle_s`` seconds of the vehicle clock (bounded in wall time),
        calling ``action`` every ``every_s`` vehicle seconds."""
        self.poll()
        start = self.telemetry.boot_s
        deadline, next_at = time.monotonic() + wall_limit_s, start
        while self.telemetry.boot_s - start < vehicle_s:
            assert time.monotonic() < deadline, f"vehicle clock stalled at {self.telemetry.boot_s} s"
            self.send_heartbeat()
            if action is not None and self.telemetry.boot_s >= next_at:
                action()
                next_at = self.telemetry.boot_s + every_s
            self.poll()
            time.sleep(0.005)


@pytest.fixture(params=["mock", "sitl"])
def vehicle(request, tmp_path):
    """(kind, pymavlink connection, liveness check) of a fresh vehicle on TCP."""
    before = my_children()
    if request.param == "mock":
        port = free_port(__import__("socket").SOCK_STREAM)
        proc = spawn([sys.executable, "-m", "sitl.mock_autopilot", "--hull", "ardurover", "--listen",
                      f"tcpin:127.0.0.1:{port}", "--speedup", f"{SITL_SPEEDUP:g}"], tmp_path / "mock.log")
        deadline = time.monotonic() + 15
        while not _listening(port):
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "mock.log").read_text()
            time.sleep(0.1)
        try:
            yield "mock", f"tcp:127.0.0.1:{port}", lambda: proc.poll() is None
        finally:
            stop_process(proc)
        left = leftovers(before, pids=(proc.pid,))
    else:
        require_sitl()
        with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path) as sitl:
            yield "sitl", sitl.serial0, sitl.alive
        left = leftovers(before, pgids=(sitl.pgid,), pids=(sitl.proc.pid,))
    assert not left, f"processes left behind: {left}"


def _listening(port: int) -> bool:
    import socket

    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _rate_hz(msgs) -> float:
    """Messages per second of the vehicle clock (distinct time_boot_ms stamps)."""
    stamps = sorted({m.time_boot_ms for m in msgs})
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


@pytest.mark.sitl
@pytest.mark.timeout(180)
def test_start_up_conformance(vehicle, capsys):
    """~25 s wall on SITL (most of it ArduRover's GPS/EKF settling), ~10 s on the mock."""
    kind, connection, alive = vehicle
    differs = DIFFERENCES[kind]
    link = RecordingLink(connection, LinkConfig(telemetry_rate_hz=TELEMETRY_HZ))
    try:
        # 1. heartbeat: a surface boat run by ArduPilot
        link.wait_heartbeat(30)
        hb = link.last("HEARTBEAT")
        assert (hb.type, hb.autopilot) == (MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA), hb
        assert (link.target_system, link.target_component) == (1, 1)

        # 2. parameters
        params = link.read_params(["RC1_MIN", "RC1_TRIM", "RC1_MAX", "RC3_TRIM", "RC_OVERRIDE_TIME", "FRAME_CLASS",
                                   "SERVO1_TRIM", "SERVO3_TRIM"], timeout_s=10)
        assert (params.get("RC1_MIN"), params.get("RC1_TRIM"), params.get("RC1_MAX")) == (1000, 1500, 2000), params
        assert params.get("RC_OVERRIDE_TIME") == 3.0 and params.get("FRAME_CLASS") == 2, params
        assert link.read_rc_ranges() == ["RC1 range (1000, 1500, 2000) µs from the vehicle",
                                         "RC3 range (1000, 1500, 2000) µs from the vehicle"]

        # 3. modes, confirmed from the heartbeat: HOLD, then MANUAL (the runtime's mode)
        link.set_mode(ARDUROVER_MODES["HOLD"], timeout_s=10)
        assert link.last("HEARTBEAT").custom_mode == ARDUROVER_MODES["HOLD"]
        link.set_mode(ARDUROVER_MODES["MANUAL"], timeout_s=10)
        assert link.last("HEARTBEAT").custom_mode == ARDUROVER_MODES["MANUAL"]

        # 4. arming, retried every 2 s until pre-arm passes (bounded: 60 s wall ≈ 300 s sim at 5x)
        t_arm = time.monotonic()
        link.arm(timeout_s=60, retry_every_s=2.0)
        assert link.telemetry.armed and link.last("HEARTBEAT").base_mode & 128
        armed_at_s = link.telemetry.boot_s
        assert armed_at_s >= differs["armable_from_s"], f"armed at {armed_at_s} s of the vehicle clock"
        prearm = [t for t in link.telemetry.statustext if t.startswith(("PreArm:", "Arm:"))]   # 4.7 says "Arm:"
        if differs["prearm_refusals_expected"]:
            assert prearm, f"SITL armed at once (expected PreArm refusals first): {list(link.telemetry.statustext)}"
        arm_wall = time.monotonic() - t_arm
        link.wait_position(60)

        # 5. telemetry at the requested rate, on the vehicle clock
        link.request_telemetry()
        link.command_long(511, 36, 1e6 / 10)    # MAV_CMD_SET_MESSAGE_INTERVAL SERVO_OUTPUT_RAW at 10 Hz
        link.run_for(2.0)                       # the new intervals take hold
        since = time.monotonic()
        link.run_for(10.0)
        rates = {k: _rate_hz(link.of(k, since)) for k in ("GLOBAL_POSITION_INT", "ATTITUDE")}
        for k, hz in rates.items():
            assert abs(hz - TELEMETRY_HZ) <= RATE_TOLERANCE * TELEMETRY_HZ, rates

        # 6. RC overrides honoured: steering right (> 1500) turns clockwise (ENU yaw rate < 0)
        seen = {}
        for steer_us in STEER_RC_US:
            steering = (steer_us - 1500) / 500.0
            thr = (THROTTLE_RC_US - 1500) / 500.0
            assert link.send_rc(steering, thr) == (steer_us, THROTTLE_RC_US)
            link.run_for(4.0, action=lambda: link.send_rc(steering, thr))
            since = time.monotonic()
            yaw_rates = []
            link.run_for(2.0, every_s=0.1,
                         action=lambda: (link.send_rc(steering, thr), yaw_rates.append(link.telemetry.yaw_rate_rps)))
            servo = [m for m in link.of("SERVO_OUTPUT_RAW", since)]
            assert servo, "no SERVO_OUTPUT_RAW"
            assert {m.servo1_raw for m in servo} == {ardurover_servo(steer_us)}, (steer_us, {m.servo1_raw for m in servo})
            assert {m.servo3_raw for m in servo} == {ardurover_servo(THROTTLE_RC_US)}, {m.servo3_raw for m in servo}
            seen[steer_us] = sum(yaw_rates) / len(yaw_rates)
        assert seen[1700] < -0.05 and seen[1300] > 0.05, f"mean ENU yaw rate by steering RC: {seen}"

        # 7. HOLD at the end: overrides released, HOLD confirmed, throttle servo back at trim
        link.release_rc()
        link.set_mode(ARDUROVER_MODES["HOLD"], timeout_s=10)
        assert link.last("HEARTBEAT").custom_mode == ARDUROVER_MODES["HOLD"]
        since = time.monotonic()
        link.run_for(3.0)
        tail = [m.servo3_raw for m in link.of("SERVO_OUTPUT_RAW", since)][-5:]
        assert tail and set(tail) == {int(params["SERVO3_TRIM"])}, tail
        assert alive(), f"the {kind} vehicle died during the test"
    finally:
        link.close()
    with capsys.disabled():
        print(f"\n[sitl] conformance {kind}: armed at {armed_at_s:.1f} s vehicle clock, {arm_wall:.1f} s wall of retrying ({len(prearm)} refusal texts); "
              f"rates {', '.join(f'{k} {v:.2f} Hz' for k, v in rates.items())} (asked {TELEMETRY_HZ:g}); "
              f"mean yaw rate rc1 1700: {seen[1700]:+.3f} rad/s, 1300: {seen[1300]:+.3f} rad/s", flush=True)
