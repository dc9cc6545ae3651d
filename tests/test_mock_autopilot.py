"""The mock autopilot: its functional core without sockets, then the real thing over loopback.

Core tests drive :class:`sitl.mock_autopilot.Vehicle` with decoded MAVLink messages on the
simulation clock. Socket tests start ``python -m sitl.mock_autopilot`` with ``--speedup``
and talk to it with a scripted pymavlink client (system 255), as the runtime or a ground
station would.
"""

import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from sitl import mock_autopilot as MA  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GCS = 255


# ====================================================================== core (no sockets)
def make_vehicle(**kw):
    kw.setdefault("ready_after_s", 0.0)
    v = MA.Vehicle(MA.VehicleConfig(**kw))
    v.link(0)
    return v


def run(v, seconds, dt=0.02):
    outs = []
    for _ in range(int(round(seconds / dt))):
        outs += v.step(dt)
    return outs


def msgs(outs, mtype):
    return [m for _, m in outs if m.get_type() == mtype]


def texts(outs):
    return [m.text for m in msgs(outs, "STATUSTEXT")]


def cmd(v, command, *params, src=GCS, target=1):
    p = list(params) + [0.0] * (7 - len(params))
    return v.handle(M.MAVLink_command_long_message(target, 1, command, 0, *p), 0, src, 190)


def ack(outs):
    acks = msgs(outs, "COMMAND_ACK")
    assert len(acks) == 1
    return acks[0].result


def override(v, ch1=65535, ch3=65535, src=GCS, **more):
    chans = [ch1, 65535, ch3, 65535, 65535, 65535, 65535, 65535]
    for k, val in more.items():
        chans[int(k[2:]) - 1] = val
    return v.handle(M.MAVLink_rc_channels_override_message(1, 1, *chans), 0, src, 190)


def test_boots_initialising_then_initial_mode_with_boat_heartbeat():
    v = make_vehicle(init_time_s=1.0)
    hb = v.message("HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 16)
    assert hb.system_status == M.MAV_STATE_CALIBRATING
    outs = run(v, 1.1)
    assert v.mode == MA.MANUAL and msgs(outs, "HEARTBEAT")[-1].custom_mode == 0
    assert any("ArduRover" in t for t in texts(outs))
    hold = make_vehicle(initial_mode=MA.HOLD)
    run(hold, 1.1)
    assert hold.mode == MA.HOLD and hold.message("HEARTBEAT").system_status == M.MAV_STATE_STANDBY


def test_arming_waits_for_readiness_and_reports_like_arduPilot():
    v = make_vehicle(ready_after_s=3.0)
    run(v, 1.5)
    out = cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack(out) == M.MAV_RESULT_FAILED and not v.armed
    assert texts(out) == ["Arm: " + MA.PREARM_NOT_READY]
    assert v.message("GLOBAL_POSITION_INT").lat == 0 and v.message("GPS_RAW_INT").fix_type < 3
    assert not v.message("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    outs = run(v, 2.0)
    assert msgs(outs, "HOME_POSITION") and v.ready
    assert v.message("GPS_RAW_INT").fix_type == 3
    assert v.message("GLOBAL_POSITION_INT").lat == round(22.25 * 1e7)
    assert v.message("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    out = cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack(out) == M.MAV_RESULT_ACCEPTED and v.armed and texts(out) == ["Throttle armed"]
    assert v.message("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    out = cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack(out) == M.MAV_RESULT_ACCEPTED and not v.armed and texts(out) == ["Throttle disarmed"]


def test_force_arm_and_arming_check_zero_skip_readiness():
    v = make_vehicle(ready_after_s=100.0)
    run(v, 1.1)
    assert ack(cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)) == M.MAV_RESULT_ACCEPTED
    w = make_vehicle(ready_after_s=100.0)
    run(w, 1.1)
    w.params.set("ARMING_CHECK", 0)
    assert ack(cmd(w, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == M.MAV_RESULT_ACCEPTED


def test_mode_changes_follow_rover_set_mode():
    v = make_vehicle()
    run(v, 1.1)
    out = cmd(v, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MA.GUIDED)
    assert ack(out) == M.MAV_RESULT_ACCEPTED and v.mode == MA.GUIDED
    assert msgs(out, "HEARTBEAT")[0].custom_mode == MA.GUIDED        # sent at once, like Rover::set_mode
    out = cmd(v, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 77)
    assert ack(out) == M.MAV_RESULT_FAILED and texts(out) == ["No such mode 77"] and v.mode == MA.GUIDED
    out = cmd(v, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MA.INITIALISING)
    assert ack(out) == M.MAV_RESULT_FAILED and texts(out) == ["Flight mode change failed"]
    assert ack(cmd(v, M.MAV_CMD_DO_SET_MODE, 0, MA.MANUAL)) == M.MAV_RESULT_DENIED   # no custom-mode flag
    assert v.handle(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MA.HOLD), 0, GCS, 190) != []
    assert v.mode == MA.HOLD


def test_position_modes_need_readiness_while_armed():
    v = make_vehicle(ready_after_s=50.0)
    run(v, 1.1)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989)
    out = cmd(v, M.MAV_CMD_DO_SET_MODE, 1, MA.LOITER)
    assert ack(out) == M.MAV_RESULT_FAILED and v.mode == MA.MANUAL
    assert ack(cmd(v, M.MAV_CMD_DO_SET_MODE, 1, MA.HOLD)) == M.MAV_RESULT_ACCEPTED


def test_manual_servos_follow_rc_override_with_dead_zone_and_slew():
    v = make_vehicle()
    run(v, 1.1)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    override(v, ch1=1700, ch3=1600)
    run(v, 0.02)
    assert v.servo[0] == 1680                          # hand: 1500 + 500·(200 − 30)/470 = 1680.85, truncated
    assert 1500 < v.servo[2] <= 1510                   # MOT_SLEWRATE 100 %/s: at most 2 % (10 µs) per 20 ms
    run(v, 0.5)
    assert v.servo[2] == 1570                          # int(100·70/470) = 14 % → 1570
    rc = v.message("RC_CHANNELS")
    assert (rc.chan1_raw, rc.chan3_raw) == (1700, 1600)
    assert v.message("VFR_HUD").throttle == 14


def test_throttle_only_while_armed_steering_always():
    v = make_vehicle()
    run(v, 1.1)
    override(v, ch1=1300, ch3=1900)
    run(v, 1.0)
    assert v.servo[0] == 1320 and v.servo[2] == 1500
    assert v.state[0, 3] == 0.0                        # no surge without throttle


def test_other_modes_hold_and_unknown_fields_are_left_alone():
    v = make_vehicle()
    run(v, 1.1)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_DO_SET_MODE, 1, MA.ACRO)
    override(v, ch1=1800, ch3=1800)
    run(v, 1.0)
    assert (v.servo[0], v.servo[2]) == (1500, 1500)
    cmd(v, M.MAV_CMD_DO_SET_MODE, 1, MA.MANUAL)
    override(v, ch1=65535, ch3=1600)                   # UINT16_MAX leaves ch1 at its override
    run(v, 1.0)
    assert v.rc_channel(1) == 1800 and v.servo[0] == 1787    # 1500 + int(500·int(4500·270/470)/4500)
    override(v, ch1=0)                                 # 0 releases
    run(v, 0.04)
    assert v.rc_channel(1) == 1500 and v.servo[0] == 1500 and v.rc_channel(3) == 1600


def test_override_times_out_after_rc_override_time():
    v = make_vehicle()
    run(v, 1.1)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    override(v, ch1=1700, ch3=1600)
    run(v, 2.9)
    assert v.servo[0] == 1680
    run(v, 0.2)
    assert v.servo[0] == 1500 and v.rc_channel(3) == 1500
    run(v, 0.2)
    assert v.servo[2] == 1500                          # throttle slews back to trim
    v.params.set("RC_OVERRIDE_TIME", -1)               # negative: never time out
    override(v, ch1=1700)
    run(v, 10.0)
    assert v.servo[0] == 1680


def test_override_accepted_only_from_sysid_mygcs():
    v = make_vehicle()
    run(v, 1.1)
    override(v, ch1=1700, src=254)
    run(v, 0.1)
    assert v.servo[0] == 1500 and v.stats["rejected_override"] == 1
    v.handle(M.MAVLink_param_set_message(1, 1, b"SYSID_MYGCS", 254, M.MAV_PARAM_TYPE_REAL32), 0, GCS, 190)
    assert v.gcs_sysid == 254 and v.params["MAV_GCS_SYSID"] == 254
    override(v, ch1=1700, src=254)
    run(v, 0.1)
    assert v.servo[0] == 1680
    override(v, ch1=1300, src=GCS)
    run(v, 0.1)
    assert v.servo[0] == 1680


def test_message_intervals_and_data_streams_on_the_sim_clock():
    v = make_vehicle(stream_rate_hz=2.0)
    run(v, 1.0)
    out = cmd(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100_000)
    assert ack(out) == M.MAV_RESULT_ACCEPTED
    # a new interval starts at once, so a window of n intervals holds n or n + 1 messages
    assert len(msgs(run(v, 2.0), "GLOBAL_POSITION_INT")) in (20, 21)
    assert len(msgs(run(v, 2.0), "ATTITUDE")) == 4          # default 2 Hz
    v.handle(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 1), 0, GCS, 190)
    assert len(msgs(run(v, 1.0), "ATTITUDE")) in (10, 11)
    assert ack(cmd(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1)) == M.MAV_RESULT_ACCEPTED
    assert msgs(run(v, 1.0), "GLOBAL_POSITION_INT") == []
    assert ack(cmd(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 0)) == M.MAV_RESULT_ACCEPTED   # back to default
    assert len(msgs(run(v, 2.0), "GLOBAL_POSITION_INT")) in (4, 5)
    assert ack(cmd(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000)) == M.MAV_RESULT_DENIED
    out = cmd(v, M.MAV_CMD_GET_MESSAGE_INTERVAL, 33)
    assert msgs(out, "MESSAGE_INTERVAL")[0].interval_us == 500_000


def test_streams_are_per_link():
    v = make_vehicle()
    v.link(1)
    v.handle(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 20_000, 0, 0, 0, 0, 0),
             1, 200, 1)
    outs = run(v, 1.0)
    per_link = {0: 0, 1: 0}
    for link, m in outs:
        if m.get_type() == "ATTITUDE":
            per_link[link] += 1
    assert per_link[0] in (2, 3) and per_link[1] in (50, 51)   # from t = 0: 0, 0.5, 1.0 s


def test_request_message_home_and_unsupported_commands():
    v = make_vehicle(ready_after_s=2.0)
    assert ack(cmd(v, M.MAV_CMD_GET_HOME_POSITION)) == M.MAV_RESULT_FAILED
    run(v, 2.1)
    out = cmd(v, M.MAV_CMD_REQUEST_MESSAGE, 242)
    assert ack(out) == M.MAV_RESULT_ACCEPTED
    home = msgs(out, "HOME_POSITION")[0]
    assert (home.latitude, home.longitude) == (round(22.25 * 1e7), round(113.53 * 1e7))
    assert [m.get_type() for _, m in out] == ["COMMAND_ACK", "HOME_POSITION"]
    assert ack(cmd(v, M.MAV_CMD_REQUEST_MESSAGE, 12345)) == M.MAV_RESULT_FAILED
    assert msgs(cmd(v, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), "AUTOPILOT_VERSION")
    assert ack(cmd(v, M.MAV_CMD_NAV_TAKEOFF)) == M.MAV_RESULT_UNSUPPORTED
    assert ack(cmd(v, 31337)) == M.MAV_RESULT_UNSUPPORTED
    out = v.handle(M.MAVLink_command_int_message(1, 1, 0, 31337, 0, 0, 0, 0, 0, 0, 0, 0, 0), 0, GCS, 190)
    assert ack(out) == M.MAV_RESULT_UNSUPPORTED
    assert ack(cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 7)) == M.MAV_RESULT_UNSUPPORTED
    assert cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=42) == []          # for another vehicle


def test_parameters_list_read_set():
    v = make_vehicle()
    out = v.handle(M.MAVLink_param_request_list_message(1, 1), 0, GCS, 190)
    values = {m.param_id: m for m in msgs(out, "PARAM_VALUE")}
    for name in ("SYSID_THISMAV", "SYSID_MYGCS", "MAV_SYSID", "MAV_GCS_SYSID", "RC_OVERRIDE_TIME", "FS_TIMEOUT",
                 "FS_ACTION", "CRUISE_SPEED", "CRUISE_THROTTLE", "INITIAL_MODE", "SIM_SPEEDUP", "ARMING_CHECK"):
        assert name in values
    assert values["RC_OVERRIDE_TIME"].param_value == 3.0 and values["SYSID_MYGCS"].param_value == 255
    assert values["RC_OVERRIDE_TIME"].param_type == M.MAV_PARAM_TYPE_REAL32
    assert {m.param_count for m in values.values()} == {len(values)}
    assert sorted(m.param_index for m in values.values()) == list(range(len(values)))
    read = v.handle(M.MAVLink_param_request_read_message(1, 1, b"FS_TIMEOUT", -1), 0, GCS, 190)
    assert msgs(read, "PARAM_VALUE")[0].param_value == 1.5
    read = v.handle(M.MAVLink_param_request_read_message(1, 1, b"", values["FS_ACTION"].param_index), 0, GCS, 190)
    assert msgs(read, "PARAM_VALUE")[0].param_id == "FS_ACTION"
    assert v.handle(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1), 0, GCS, 190) == []
    out = v.handle(M.MAVLink_param_set_message(1, 1, b"SIM_SPEEDUP", 5.0, M.MAV_PARAM_TYPE_REAL32), 0, GCS, 190)
    assert msgs(out, "PARAM_VALUE")[0].param_value == 5.0 and v.speedup == 5.0 and out[0][0] is None
    out = v.handle(M.MAVLink_param_set_message(1, 1, b"FRAME_CLASS", 1, M.MAV_PARAM_TYPE_REAL32), 0, GCS, 190)
    assert msgs(out, "PARAM_VALUE")[0].param_value == 2                       # read-only: unchanged
    v.handle(M.MAVLink_param_set_message(1, 1, b"FS_ACTION", 1.4, M.MAV_PARAM_TYPE_REAL32), 0, GCS, 190)
    assert v.params["FS_ACTION"] == 1.0                                        # integer parameter


def test_read_only_and_refused_parameters_are_denied_with_the_old_value():
    """GCS_Param.cpp: "Param write denied (NAME)" and the unchanged value, on the asking link only."""
    v = make_vehicle(refused_params=("SYSID_MYGCS",))
    out = v.handle(M.MAVLink_param_set_message(1, 1, b"FRAME_CLASS", 1, M.MAV_PARAM_TYPE_REAL32), 0, GCS, 190)
    assert texts(out) == ["Param write denied (FRAME_CLASS)"] and msgs(out, "PARAM_VALUE")[0].param_value == 2
    out = v.handle(M.MAVLink_param_set_message(1, 1, b"SYSID_MYGCS", 200, M.MAV_PARAM_TYPE_REAL32), 0, GCS, 190)
    assert texts(out) == ["Param write denied (SYSID_MYGCS)"] and v.params["MAV_GCS_SYSID"] == 255
    assert all(link == 0 for link, _m in out)


def test_boot_parameters_frame_class_and_firmware_options():
    v = make_vehicle(param_values=(("FRAME_CLASS", 1), ("MAV_GCS_SYSID", 254)), firmware_version=(3, 9, 1),
                     autopilot_type=M.MAV_AUTOPILOT_PX4)
    assert v.params["FRAME_CLASS"] == 1 and v.params["SYSID_MYGCS"] == 254   # read-only set at boot
    hb = v.message("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_PX4)   # Rover::is_boat()
    assert v.message("AUTOPILOT_VERSION").flight_sw_version == 0x03090100   # 3.9.1, type DEV (0)
    assert "ArduRover V3.9.1-dev (usv-mock-autopilot)" in texts(run(v, 0.1))
    with pytest.raises(ValueError, match="NO_SUCH"):
        make_vehicle(param_values=(("NO_SUCH", 1),))


def test_available_modes_as_arduRover_lists_them():
    """REQUEST_MESSAGE 435: param2 0 lists every mode (index from 1, of number_modes), N the Nth."""
    v = make_vehicle()
    out = cmd(v, M.MAV_CMD_REQUEST_MESSAGE, 435, 0)
    assert ack(out) == M.MAV_RESULT_ACCEPTED
    listed = [m for _l, m in out if m.get_type() == "AVAILABLE_MODES"]
    assert [(m.mode_index, m.custom_mode, m.mode_name) for m in listed[:2]] == [(1, 0, "MANU"), (2, 1, "ACRO")]
    assert {m.number_modes for m in listed} == {14} and (4, "HOLD") in {(m.custom_mode, m.mode_name) for m in listed}
    v = make_vehicle(without_modes=(MA.HOLD,))
    listed = [m for _l, m in cmd(v, M.MAV_CMD_REQUEST_MESSAGE, 435, 0) if m.get_type() == "AVAILABLE_MODES"]
    assert len(listed) == 13 and MA.HOLD not in {m.custom_mode for m in listed}
    run(v, 1.5)
    out = cmd(v, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MA.HOLD)
    assert ack(out) == M.MAV_RESULT_FAILED and texts(out) == ["No such mode 4"]
    assert ack(cmd(v, M.MAV_CMD_REQUEST_MESSAGE, 435, 14)) == M.MAV_RESULT_FAILED


def test_mission_protocol_answers_an_empty_mission():
    v = make_vehicle()
    out = v.handle(M.MAVLink_mission_request_list_message(1, 1, 0), 0, GCS, 190)
    assert msgs(out, "MISSION_COUNT")[0].count == 0
    assert msgs(out, "MISSION_COUNT")[0].target_system == GCS
    out = v.handle(M.MAVLink_mission_clear_all_message(1, 1, 0), 0, GCS, 190)
    assert msgs(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    out = v.handle(M.MAVLink_mission_count_message(1, 1, 3, 0), 0, GCS, 190)
    assert msgs(out, "MISSION_ACK")[0].type == M.MAV_MISSION_NO_SPACE


def test_telemetry_is_ned_from_the_enu_hull():
    v = make_vehicle(heading_deg=90.0, hull="ardurover")                     # facing east
    run(v, 1.1)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for _ in range(10):                                                       # re-sent well inside 3 s
        override(v, ch3=1549)
        run(v, 1.0)
    att, gpi, hud = v.message("ATTITUDE"), v.message("GLOBAL_POSITION_INT"), v.message("VFR_HUD")
    assert att.yaw == pytest.approx(math.pi / 2, abs=1e-9) and gpi.hdg == 9000 and hud.heading == 90
    assert gpi.vy == pytest.approx(200, abs=2) and gpi.vx == 0                # east 2 m/s in cm/s (servo 1520)
    assert gpi.lon > round(113.53 * 1e7) and gpi.lat == round(22.25 * 1e7)
    assert hud.groundspeed == pytest.approx(2.0, rel=0.01)
    override(v, ch1=1700, ch3=1549)
    run(v, 0.5)
    att2 = v.message("ATTITUDE")
    assert att2.yawspeed > 0 and att2.yaw > att.yaw                          # right turn: clockwise
    lpn = v.message("LOCAL_POSITION_NED")
    assert lpn.y > 15 and lpn.vy > 0                                          # NED y is east


def test_gcs_failsafe_holds_after_heartbeats_stop():
    v = make_vehicle()
    v.params.set("FS_GCS_ENABLE", 1)
    run(v, 1.1)
    v.handle(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3), 0, GCS, 190)
    assert v.first_gcs_heartbeat == (GCS, 190, 0)
    outs = run(v, 6.4)
    assert v.mode == MA.MANUAL and "GCS Failsafe" not in texts(outs)
    outs = run(v, 0.3)
    assert v.mode == MA.HOLD and "GCS Failsafe" in texts(outs)
    assert v.message("HEARTBEAT").system_status == M.MAV_STATE_CRITICAL
    v.handle(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3), 0, GCS, 190)
    assert "GCS Failsafe Cleared" in texts(run(v, 0.1))


def test_bad_input_is_counted_never_raised():
    v = make_vehicle()
    bad = M.MAVLink_bad_data(b"\xfd\x01garbage", "invalid MAVLink prefix")
    assert v.handle(bad, 0) == [] and v.stats["bad_data"] == 1
    assert v.handle(object(), 0) == [] and v.stats["bad_data"] == 2
    nan_mode = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, float("nan"), 0, 0, 0, 0, 0)
    assert v.handle(nan_mode, 0, GCS, 190) == []
    assert v.handle(M.MAVLink_vibration_message(0, 0, 0, 0, 0, 0, 0), 0, GCS, 190) == []
    assert v.stats["unhandled"] == 1


# ====================================================================== over real sockets
class Mock:
    """``python -m sitl.mock_autopilot`` sending to a pymavlink client that listens on a free UDP port."""

    def __init__(self, *args, clients=1):
        self.clients = [mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=GCS, source_component=190,
                                                   dialect="ardupilotmega") for _ in range(clients)]
        ports = [c.port.getsockname()[1] for c in self.clients]
        outs = [a for p in ports for a in ("--out", f"udpout:127.0.0.1:{p}")]
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", *outs, *args], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.c = self.clients[0]
        self.texts = []

    def wait(self, mtype, pred=lambda m: True, timeout=5.0, client=None, between=None):
        client = client or self.c
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if between:
                between()
            m = client.recv_match(blocking=True, timeout=0.02)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() == mtype and pred(m):
                return m
        raise AssertionError(f"no {mtype} matching within {timeout} s")

    def command(self, command, *params, expect=None):
        p = list(params) + [0.0] * (7 - len(params))
        self.c.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command)

    def override(self, ch1=65535, ch3=65535):
        self.c.mav.rc_channels_override_send(1, 1, ch1, 65535, ch3, 65535, 65535, 65535, 65535, 65535)

    def vehicle_address(self):
        return next(iter(self.c.clients))

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        for c in self.clients:
            c.close()
        return self.proc.returncode, out


@pytest.fixture
def mock_factory():
    started = []

    def start(*args, clients=1):
        m = Mock(*args, clients=clients)
        started.append(m)
        return m

    yield start
    for m in started:
        m.stop()


def unwrap(angles):
    out = [angles[0]]
    for a in angles[1:]:
        d = (a - out[-1] + math.pi) % (2 * math.pi) - math.pi
        out.append(out[-1] + d)
    return out


@pytest.mark.parametrize("hull", ["ours", "ardurover"])
def test_scripted_gcs_session(mock_factory, hull):
    m = mock_factory("--hull", hull, "--speedup", "10", "--ready-after", "10", "--initial-mode", "HOLD")
    hb = m.wait("HEARTBEAT", lambda h: h.get_srcSystem() == 1, timeout=10)
    assert (hb.type, hb.autopilot) == (11, 3)
    m.c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    # arming is refused until the simulated GPS/EKF is ready (10 s of sim time = 1 s here)
    assert m.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_FAILED
    for msg_id, interval_us in ((33, 100_000), (30, 100_000), (36, 100_000)):
        assert m.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us).result == M.MAV_RESULT_ACCEPTED
    m.wait("HEARTBEAT", lambda h: h.custom_mode == MA.HOLD)
    assert m.command(M.MAV_CMD_DO_SET_MODE, 1, MA.MANUAL).result == M.MAV_RESULT_ACCEPTED
    assert m.wait("HEARTBEAT").custom_mode == MA.MANUAL                   # the next heartbeat shows it
    end = time.monotonic() + 10
    while m.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result != M.MAV_RESULT_ACCEPTED:
        assert time.monotonic() < end
        time.sleep(0.05)
    assert m.wait("HEARTBEAT", lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert "Arm: " + MA.PREARM_NOT_READY in m.texts and "Throttle armed" in m.texts
    start = m.wait("GLOBAL_POSITION_INT", lambda g: g.lat != 0)

    # stream the override at 20 Hz wall (2 Hz of sim time): servos follow with the dead zone
    last_sent = [0.0]

    def keep_overriding():
        if time.monotonic() - last_sent[0] > 0.05:
            m.override(ch1=1700, ch3=1600)
            last_sent[0] = time.monotonic()

    servo = m.wait("SERVO_OUTPUT_RAW", lambda s: s.servo3_raw == 1570, between=keep_overriding, timeout=10)
    assert servo.servo1_raw == int(1500 + 500 * (200 - 30) / 470)            # 1680
    yaws, positions, t_end = [], [], time.monotonic() + 0.8
    while time.monotonic() < t_end:
        msg = m.wait("ATTITUDE", between=keep_overriding)
        yaws.append(msg.yaw)
        positions.append(m.c.messages["GLOBAL_POSITION_INT"])
    assert unwrap(yaws)[-1] - yaws[0] > 0.3                                  # clockwise in NED: yaw grows
    assert all(b >= a - 1e-6 for a, b in zip(unwrap(yaws), unwrap(yaws)[1:]))
    rc = m.wait("RC_CHANNELS", between=keep_overriding)
    assert (rc.chan1_raw, rc.chan3_raw) == (1700, 1600)
    metres = [math.hypot(p.lat - start.lat, (p.lon - start.lon) * math.cos(math.radians(22.25))) * 1.113e-2
              for p in positions]
    assert max(metres) > 2.0                                                 # it moves (on a circle)
    assert math.hypot(positions[-1].vx, positions[-1].vy) > 100               # cm/s

    # stop sending: RC_OVERRIDE_TIME (3 s of sim time) later the servos are back at neutral.
    # The vehicle handles messages in order, so SYSTEM_TIME requested just before and just
    # after the last override brackets the vehicle time at which that override arrived (on a
    # loaded machine the two can lie a few sim ticks apart).
    m.command(M.MAV_CMD_REQUEST_MESSAGE, 2)
    before_ms = m.wait("SYSTEM_TIME").time_boot_ms
    m.override(ch1=1700, ch3=1600)
    m.command(M.MAV_CMD_REQUEST_MESSAGE, 2)
    after_ms = m.wait("SYSTEM_TIME").time_boot_ms
    neutral = m.wait("SERVO_OUTPUT_RAW", lambda s: s.servo1_raw == 1500, timeout=10)
    neutral_ms = neutral.time_usec / 1000
    assert neutral_ms - before_ms >= 2980 and neutral_ms - after_ms <= 3150
    m.wait("SERVO_OUTPUT_RAW", lambda s: s.servo3_raw == 1500, timeout=5)
    rc, out = m.stop()
    assert rc == 0
    assert "GCS heartbeat from system 255" in out


def test_bad_input_other_systems_and_parameters(mock_factory):
    m = mock_factory("--speedup", "10", clients=2)
    m.wait("HEARTBEAT", timeout=10)
    m.wait("HEARTBEAT", timeout=5, client=m.clients[1])                      # both endpoints see the boat
    assert m.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 36, 50_000).result == M.MAV_RESULT_ACCEPTED
    m.wait("HEARTBEAT", lambda h: h.custom_mode == MA.MANUAL)

    # garbage and unknown messages on the vehicle's socket
    rng = random.Random(6)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = m.vehicle_address()
    for i in range(300):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        if i % 3 == 0:
            junk = b"\xfd" + junk                                             # a MAVLink 2 start byte
        raw.sendto(junk, addr)
    unknown = M.MAVLink_command_long_message(1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(m.c.mav)
    raw.sendto(unknown[:10] + b"\xee\xee" + unknown[12:], addr)               # unknown message id
    raw.close()
    assert m.proc.poll() is None
    assert m.command(31000).result == M.MAV_RESULT_UNSUPPORTED               # still answering

    # an override from system 254 is ignored ...
    m.c.mav.srcSystem = 254
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        m.override(ch1=1900)
        s = m.wait("SERVO_OUTPUT_RAW")
        assert s.servo1_raw == 1500
    m.c.mav.srcSystem = GCS
    # ... until PARAM_SET SYSID_MYGCS makes it the ground station
    m.c.mav.param_set_send(1, 1, b"SYSID_MYGCS", 254, M.MAV_PARAM_TYPE_REAL32)
    pv = m.wait("PARAM_VALUE", lambda p: p.param_id == "SYSID_MYGCS")
    assert pv.param_value == 254
    m.c.mav.srcSystem = 254
    s = m.wait("SERVO_OUTPUT_RAW", lambda s: s.servo1_raw != 1500, between=lambda: m.override(ch1=1900))
    assert s.servo1_raw == 1893            # hand: 1500 + int(500·int(4500·370/470)/4500) = 1500 + int(393.56)
    m.c.mav.srcSystem = GCS
    m.c.mav.param_request_read_send(1, 1, b"MAV_GCS_SYSID", -1)
    assert m.wait("PARAM_VALUE", lambda p: p.param_id == "MAV_GCS_SYSID").param_value == 254
    rc, out = m.stop()
    assert rc == 0


def test_speedup_runs_time_boot_ms_faster_than_wall(mock_factory):
    m = mock_factory("--speedup", "10")
    m.wait("HEARTBEAT", timeout=10)
    first = m.wait("ATTITUDE")
    w0 = time.monotonic()
    time.sleep(1.5)
    while m.c.recv_msg() is not None:                                        # drain what queued up
        pass
    last = m.wait("ATTITUDE")
    w1 = time.monotonic()
    ratio = (last.time_boot_ms - first.time_boot_ms) / 1000.0 / (w1 - w0)
    assert 6.0 < ratio < 11.0                                                # loaded CI hosts lag a little


def test_tcp_listen_endpoint_and_clean_sigint(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "mock.tlog"
    proc = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--listen", f"tcpin:127.0.0.1:{port}",
                             "--speedup", "5", "--log", str(log)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        client, end = None, time.monotonic() + 10
        while client is None:
            try:
                client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=GCS,
                                                    dialect="ardupilotmega", retries=0)
            except OSError:
                assert time.monotonic() < end and proc.poll() is None
                time.sleep(0.1)
        hb = client.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb.type == 11
        client.mav.mission_request_list_send(1, 1)
        mc = client.recv_match(type="MISSION_COUNT", blocking=True, timeout=5)
        assert mc is not None and mc.count == 0
        client.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=5)
    assert proc.returncode == 0, out
    assert "stopped at sim" in out
    assert log.stat().st_size > 0


def test_cli_rejects_bad_arguments():
    with pytest.raises(SystemExit):
        MA.main(["--hull", "catamaran"])
    with pytest.raises(SystemExit):
        MA.main(["--home", "22.25"])
    assert MA.normalise_endpoint("127.0.0.1:14550", listen=False) == "udpout:127.0.0.1:14550"
    assert MA.normalise_endpoint("14550", listen=True) == "udpin:0.0.0.0:14550"
    assert MA.normalise_endpoint("tcpin:127.0.0.1:5760", listen=True) == "tcpin:127.0.0.1:5760"
