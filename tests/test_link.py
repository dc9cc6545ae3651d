"""The runtime's MAVLink link against a scripted vehicle over a real UDP socket."""

import math
import signal
import threading
import time

import pytest
from pymavlink import mavutil

from runtime.embedded import free_port as free_udp_port
from runtime.link import LinkConfig, LinkError, VehicleLink

MAV = mavutil.mavlink


class ScriptedBoat(threading.Thread):
    """A minimal ArduRover-like peer: heartbeats, modes, arming after refusals, RC capture, RC params."""

    PARAMS = {"RC1_MIN": 1100, "RC1_TRIM": 1500, "RC1_MAX": 1900, "RC3_MIN": 1000, "RC3_TRIM": 1500, "RC3_MAX": 2000,
              "RC_OVERRIDE_TIME": 3.0}

    def __init__(self, port, refuse_arms=2, sysid=1):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1,
                                               dialect="ardupilotmega")
        self.mode, self.armed, self.refuse_arms = 16, False, refuse_arms
        self.overrides, self.gcs_heartbeats, self.commands = [], 0, []
        self.stop = threading.Event()
        self.boot_ms = 0
        self.accept_param_set = True

    def run(self):
        last_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - last_hb > 0.2:
                base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_SURFACE_BOAT, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                             self.mode, MAV.MAV_STATE_ACTIVE)
                self.boot_ms += 200
                # north-east course at 1 m/s north + 2 m/s east; yaw 90° (east) turning right at 0.1 rad/s
                self.conn.mav.global_position_int_send(self.boot_ms, int(22.25 * 1e7), int(113.53 * 1e7), 0, 0,
                                                       100, 200, 0, 9000)
                self.conn.mav.attitude_send(self.boot_ms, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.1)
                last_hb = now
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcSystem() == 255:
                self.gcs_heartbeats += 1
            elif kind == "COMMAND_LONG":
                self.commands.append(msg.command)
                if msg.command == MAV.MAV_CMD_DO_SET_MODE:
                    self.mode = int(msg.param2)
                elif msg.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
                    if self.refuse_arms > 0:
                        self.refuse_arms -= 1
                        self.conn.mav.statustext_send(MAV.MAV_SEVERITY_CRITICAL, b"PreArm: GPS not healthy")
                    else:
                        self.armed = msg.param1 == 1
            elif kind == "PARAM_REQUEST_READ":
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                if name in self.PARAMS:
                    self.conn.mav.param_value_send(name.encode(), self.PARAMS[name], MAV.MAV_PARAM_TYPE_INT16,
                                                   len(self.PARAMS), 0)
            elif kind == "PARAM_SET" and self.accept_param_set:
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                if name in self.PARAMS:   # ArduPilot stores the value and answers with PARAM_VALUE
                    self.PARAMS = {**self.PARAMS, name: msg.param_value}
                    self.conn.mav.param_value_send(name.encode(), msg.param_value, MAV.MAV_PARAM_TYPE_REAL32,
                                                   len(self.PARAMS), 0)
            elif kind == "RC_CHANNELS_OVERRIDE":
                self.overrides.append((msg.get_srcSystem(), msg.chan1_raw, msg.chan2_raw, msg.chan3_raw))


@pytest.fixture
def boat_and_link():
    port = free_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", LinkConfig())
    boat = ScriptedBoat(port)
    boat.start()
    yield boat, link
    boat.stop.set()
    boat.join(2)
    link.close()


def test_heartbeat_mode_arm_and_overrides(boat_and_link):
    boat, link = boat_and_link
    link.wait_heartbeat(timeout_s=5)
    assert link.target_system == 1
    link.wait_position(timeout_s=5)
    t = link.telemetry
    # NED (vn 1, ve 2) → ENU (2, 1); yaw 90° (east) → heading 0; clockwise 0.1 → −0.1
    assert (t.vx_mps, t.vy_mps) == pytest.approx((2.0, 1.0))
    assert t.heading_rad == pytest.approx(0.0, abs=1e-6) and t.yaw_rate_rps == pytest.approx(-0.1, abs=1e-6)
    deadline = time.monotonic() + 3
    while MAV.MAV_CMD_SET_MESSAGE_INTERVAL not in boat.commands and time.monotonic() < deadline:
        time.sleep(0.01)
    assert MAV.MAV_CMD_SET_MESSAGE_INTERVAL in boat.commands
    link.set_mode(0, timeout_s=5)
    assert link.telemetry.mode == 0
    link.arm(timeout_s=10, retry_every_s=0.2)
    assert link.telemetry.armed and boat.armed
    assert any("PreArm" in s for s in link.telemetry.statustext)
    # the vehicle's own RC ranges are adopted
    notes = link.read_rc_ranges(timeout_s=3)
    assert link.cfg.steering_pwm_us == (1100, 1500, 1900) and link.cfg.throttle_pwm_us == (1000, 1500, 2000)
    assert all("from the vehicle" in n for n in notes)
    # ArduRover's default 3 s override timeout: the last rudder outlives a link cut that long
    note = link.check_override_timeout(timeout_s=3)
    assert note.startswith("warning: RC_OVERRIDE_TIME is 3 s")
    # rudder to port (+δ) is ArduRover steering −1: PWM below trim; cruise 0.1 of 500 µs above trim
    steer, thr = link.send_rc(-1.0, 0.1)
    assert (steer, thr) == (1100, 1550)
    link.release_rc()
    deadline = time.monotonic() + 3
    while len(boat.overrides) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert boat.overrides[0] == (255, 1100, 65535, 1550)
    assert boat.overrides[1] == (255, 0, 65535, 0)
    deadline = time.monotonic() + 3
    while boat.gcs_heartbeats < 1 and time.monotonic() < deadline:
        link.send_heartbeat()   # 1 Hz: the first one went out before the boat's address was known
        time.sleep(0.05)
    assert boat.gcs_heartbeats >= 1


def test_arming_timeout_quotes_the_autopilot():
    port = free_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}")
    boat = ScriptedBoat(port, refuse_arms=10_000)
    boat.start()
    try:
        link.wait_heartbeat(timeout_s=5)
        with pytest.raises(LinkError, match="PreArm: GPS not healthy"):
            link.arm(timeout_s=1.0, retry_every_s=0.2)
    finally:
        boat.stop.set()
        boat.join(2)
        link.close()


def test_no_heartbeat_is_a_clear_error():
    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}")
    with pytest.raises(LinkError, match="no vehicle HEARTBEAT"):
        link.wait_heartbeat(timeout_s=0.5)
    link.close()


def test_messages_from_another_system_are_ignored():
    port = free_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", LinkConfig(target_system=1))
    intruder = ScriptedBoat(port, sysid=7)
    intruder.start()
    try:
        time.sleep(0.8)
        link.poll()
        assert link.telemetry.heartbeat_wall_s == -math.inf and link.telemetry.ignored_foreign > 0
    finally:
        intruder.stop.set()
        intruder.join(2)
        link.close()


def test_a_stop_signal_raised_while_reading_is_not_swallowed_as_a_corrupt_frame():
    """poll() counts and skips any ordinary exception from a frame decode, but SIGINT/SIGTERM
    arrive as ``Interrupted`` from the signal handler at whatever line is running: it must
    propagate, or the runtime keeps steering after it was told to stop."""
    from runtime.interrupt import Interrupted

    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}")
    calls = []

    def recv_match(blocking=False):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("corrupt frame")      # counted, skipped
        if len(calls) == 2:
            raise Interrupted(signal.SIGTERM)
        return None                                # (a swallowing poll would end here)

    link.conn.recv_match = recv_match
    try:
        with pytest.raises(Interrupted):
            link.poll()
        assert link.telemetry.bad_data == 1 and len(calls) == 2
    finally:
        link.close()


def test_non_finite_telemetry_from_the_vehicle_is_refused():
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}", LinkConfig(target_system=1))
    sender = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    reader = mav2.MAVLink(None)

    def received(msg):
        return reader.decode(bytearray(msg.pack(sender)))

    try:
        link._handle(received(sender.attitude_encode(1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.1)))
        heading = link.telemetry.heading_rad
        assert heading is not None and math.isfinite(heading)
        link._handle(received(sender.attitude_encode(1200, 0.0, 0.0, float("nan"), 0.0, 0.0, 0.1)))
        link._handle(received(sender.attitude_encode(1400, 0.0, 0.0, 0.5, 0.0, 0.0, float("inf"))))
        assert link.telemetry.heading_rad == heading and link.telemetry.bad_data == 2
        assert link.telemetry.attitude_boot_s == 1.0
    finally:
        link.close()


def test_late_and_duplicated_telemetry_does_not_move_the_boat_back():
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}", LinkConfig(target_system=1))
    sender, reader = mav2.MAVLink(None, srcSystem=1, srcComponent=1), mav2.MAVLink(None)

    def position(t_ms, lat):
        return reader.decode(bytearray(sender.global_position_int_encode(t_ms, lat, 1135300000, 0, 0, 0, 0, 0, 0)
                                       .pack(sender)))

    try:
        link._handle(position(2000, 222500100))
        link._handle(position(1900, 222500000))     # reordered: older than the one we have
        link._handle(position(2000, 222500000))     # duplicated stamp
        assert link.telemetry.lat_deg == pytest.approx(22.25001) and link.telemetry.boot_s == 2.0
        assert link.telemetry.out_of_order == 2 and link.telemetry.reboots == 0
        link._handle(position(100, 222500200))      # 1.9 s back: a reboot, taken
        assert link.telemetry.boot_s == 0.1 and link.telemetry.reboots == 1
        assert link.telemetry.lat_deg == pytest.approx(22.25002)
    finally:
        link.close()


def test_override_timeout_notes_by_value():
    from runtime.link import override_timeout_note

    assert override_timeout_note(0.5) == "RC_OVERRIDE_TIME 0.5 s: a link cut releases the last rudder after that long"
    assert override_timeout_note(1.0).startswith("RC_OVERRIDE_TIME 1 s")          # the advised bound itself is fine
    assert override_timeout_note(3.0).startswith("warning: RC_OVERRIDE_TIME is 3 s")
    assert "never times out" in override_timeout_note(-1.0)
    assert "not reported" in override_timeout_note(None)
    with pytest.raises(LinkError, match="ignores RC overrides, so the runtime cannot steer it"):
        override_timeout_note(0.0)


def test_a_vehicle_that_ignores_overrides_is_refused(boat_and_link):
    """RC_OVERRIDE_TIME 0 read over the socket: the link refuses, saying why."""
    boat, link = boat_and_link
    boat.PARAMS = {**ScriptedBoat.PARAMS, "RC_OVERRIDE_TIME": 0.0}     # read at each PARAM_REQUEST_READ
    link.wait_heartbeat(timeout_s=5)
    with pytest.raises(LinkError, match="RC_OVERRIDE_TIME is 0 on the vehicle"):
        link.check_override_timeout(timeout_s=3)


def test_override_timeout_is_set_on_the_vehicle_and_confirmed(boat_and_link):
    boat, link = boat_and_link
    link.wait_heartbeat(timeout_s=5)
    note = link.set_override_timeout(1.0, timeout_s=3)
    assert note == "RC_OVERRIDE_TIME set to 1 s on the vehicle (was 3 s; stored in its parameters)"
    assert boat.PARAMS["RC_OVERRIDE_TIME"] == 1.0                     # the vehicle holds it now
    assert link.check_override_timeout(timeout_s=3).startswith("RC_OVERRIDE_TIME 1 s: a link cut releases")
    with pytest.raises(ValueError, match="positive number of seconds"):
        link.set_override_timeout(0.0)


def test_an_unconfirmed_parameter_set_is_an_error(boat_and_link):
    boat, link = boat_and_link
    boat.accept_param_set = False
    link.wait_heartbeat(timeout_s=5)
    with pytest.raises(LinkError, match=r"did not confirm RC_OVERRIDE_TIME = 0.5 within 1 s \(no PARAM_VALUE\)"):
        link.set_param("RC_OVERRIDE_TIME", 0.5, timeout_s=1)
