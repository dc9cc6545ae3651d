"""Preflight (``usv-preflight`` and the checks before ``usv-runtime`` arms).

First every check as a pure function: its pass path and its fail (or warn) path, on facts
written by hand from what ArduRover SITL reports. Then the whole command through MAVSDK
against the mock autopilot, each fail made by a mock set up to fail it (``--param``,
``--without-mode``, ``--refuse-param``, ``--ready-after``, ``--sysid``, ``--autopilot-type``),
``--fix`` read back, bad input, and no process left behind. ArduRover SITL:
tests/test_sitl_preflight.py.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from runtime.embedded import free_port
from runtime.preflight import checks as K
from runtime.preflight.facts import FAIL, PASS, UNKNOWN, WARN, Check, Expectations, PolicyFacts, RadarFacts, VehicleFacts
from runtime.preflight.mavsdk_client import ConnectionStringError, gather_vehicle, mavsdk_url
from runtime.preflight.onboard import load_policy_facts, sample_radar
from runtime.preflight.report import summary, table
from runtime.vehicle import VehicleProfile
from sitl_support import ROOT, leftovers, my_children, scan_publisher, spawn, stop_process

# what MAVSDK read from ArduRover SITL 4.7.0-dev, motorboat frame (rover.parm + motorboat.parm)
SITL_PARAMS = {"FRAME_CLASS": 2, "MAV_GCS_SYSID": 255, "RC_OVERRIDE_TIME": 3.0, "FS_GCS_ENABLE": 0, "FS_ACTION": 2,
               "FS_TIMEOUT": 1.5, "FS_GCS_TIMEOUT": 5.0, "MOT_THR_MAX": 100, "RC1_MIN": 1000, "RC1_TRIM": 1500,
               "RC1_MAX": 2000, "RC1_DZ": 30, "RC3_MIN": 1000, "RC3_TRIM": 1500, "RC3_MAX": 2000, "RC3_DZ": 30,
               "ARMING_CHECK": 1, "RC_OPTIONS": 32, **{f"RC{ch}_OPTION": 0 for ch in range(1, 17)},
               "FENCE_ENABLE": 0, "FENCE_TYPE": 6, "FENCE_ACTION": 1, "FENCE_RADIUS": 300.0, "FENCE_MARGIN": 2.0,
               "FS_EKF_ACTION": 1, "FS_EKF_THRESH": 0.8, "BATT_MONITOR": 4, "BATT_LOW_VOLT": 0.0, "BATT_CRT_VOLT": 0.0,
               "BATT_LOW_MAH": 0, "BATT_CRT_MAH": 0, "BATT_LOW_TIMER": 10, "BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0}
DEFAULT_WARNINGS = {"runtime.override_timeout", "runtime.gcs_failsafe", "runtime.safety_pilot", "failsafe.fence",
                    "failsafe.battery"}
"""What ArduRover's defaults earn: RC_OVERRIDE_TIME 3 s, FS_GCS_ENABLE 0, no RCn_OPTION 46, FENCE_ENABLE 0,
BATT_MONITOR 4 with every BATT_*_VOLT / _MAH level 0."""
SAFE_BOAT = {"RC7_OPTION": 46, "FENCE_ENABLE": 1, "FENCE_ACTION": 2, "BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 2}
"""A safety pilot's switch on channel 7, the fence on (HOLD on a breach), HOLD below 10.5 V."""
ARDUROVER_MODES = (0, 1, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16)


def boat(**over) -> VehicleFacts:
    params = {k: v for k, v in {**SITL_PARAMS, **over.pop("params", {})}.items() if v is not None}   # None: not reported
    facts = VehicleFacts(found=True, connection="tcpout://127.0.0.1:5770", waited_s=6.0, system_id=1,
                         autopilot="ardupilot", mav_type=11, version=(4, 7, 0), version_type="dev", gps_fix_type=6,
                         satellites=10, global_position_ok=True, home_ok=True, armable=True, prearm_check_enabled=True,
                         params=params,
                         modes=ARDUROVER_MODES)
    return replace(facts, **over)


def by_id(checks) -> dict:
    return {c.id: c for c in checks}


# ============================================================ pure checks
def test_a_sitl_boat_passes_everything_but_the_defaults_arduRover_ships():
    checks = by_id(K.run_checks(boat(), Expectations()))
    assert {i for i, c in checks.items() if c.level != PASS} == DEFAULT_WARNINGS
    assert all(checks[i].level == WARN for i in DEFAULT_WARNINGS)
    assert checks["runtime.override_timeout"].level == WARN and "3 s" in checks["runtime.override_timeout"].reason
    assert checks["vehicle.firmware"].reason == "ArduRover 4.7.0-dev"
    # 0.1 → 1550 µs; past the 30 µs dead zone 20 of 470 µs: 4 % of the motor's range
    assert "1550 µs, 4 %" in checks["runtime.cruise_throttle"].reason
    ready, blocking = K.verdict(list(checks.values()))
    assert ready and not blocking
    assert not K.verdict(list(checks.values()), strict=True)[0]


@pytest.mark.parametrize("facts, check_id, level, says", [
    (boat(found=False), "vehicle.found", FAIL, "no autopilot answered"),
    (boat(params={"FRAME_CLASS": 1}, mav_type=10), "vehicle.boat", FAIL, "FRAME_CLASS 1 (rover): not a boat"),
    (boat(params={"FRAME_CLASS": None}), "vehicle.boat", FAIL, "not reported"),
    (boat(autopilot="px4"), "vehicle.firmware", FAIL, "autopilot px4, not ArduPilot"),
    (boat(mav_type=2), "vehicle.firmware", FAIL, "no rover or boat"),
    (boat(version=(3, 6, 12)), "vehicle.firmware", WARN, "older than 4.0.0"),
    (boat(version=None), "vehicle.firmware", WARN, "version not reported"),
    (boat(system_id=255), "vehicle.system_id", FAIL, "the runtime's own id"),
    (boat(gps_fix_type=1, satellites=0), "position.gps_fix", FAIL, "no 3D GPS fix"),
    (boat(global_position_ok=False), "position.global", FAIL, "no global position"),
    (boat(home_ok=False), "position.home", WARN, "home is not set"),
    (boat(armable=False, prearm_texts=("PreArm: EKF3 waiting for GPS config data",)), "position.armable", FAIL,
     "'PreArm: EKF3 waiting for GPS config data'"),
    (boat(params={"MAV_GCS_SYSID": 254}), "runtime.gcs_sysid", FAIL, "MAV_GCS_SYSID is 254: ArduRover ignores"),
    (boat(params={"RC_OVERRIDE_TIME": 0.0}), "runtime.override_timeout", FAIL, "ignores RC overrides"),
    (boat(params={"RC_OVERRIDE_TIME": -1.0}), "runtime.override_timeout", WARN, "never times out"),
    (boat(params={"FS_GCS_ENABLE": 1, "FS_ACTION": 1}), "runtime.gcs_failsafe", WARN,
     "does RTL (else HOLD) (FS_ACTION 1)"),
    (boat(params={"FS_GCS_ENABLE": 1, "FS_ACTION": 3}), "runtime.gcs_failsafe", WARN,
     "does SmartRTL (else RTL, else HOLD) (FS_ACTION 3)"),
    (boat(params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 10.0}), "runtime.gcs_failsafe", WARN, "11.5 s"),
    (boat(params={"RC1_TRIM": 900}), "runtime.rc_ranges", FAIL, "RC1 min/trim/max 1000/900/2000"),
    (boat(params={"RC3_DZ": 500}), "runtime.rc_ranges", FAIL, "RC3 dead zone 500 µs covers"),
    (boat(params={"RC3_MAX": None}), "runtime.rc_ranges", WARN, "RC3 range not reported"),
    (boat(modes=(0, 1, 3)), "runtime.modes", FAIL, "no HOLD"),
    (boat(params={"RC3_DZ": 60}), "runtime.cruise_throttle", FAIL, "1550 µs lies inside RC3's dead zone (1500 ± 60"),
    (boat(params={"MOT_THR_MAX": 3}), "runtime.cruise_throttle", WARN, "MOT_THR_MAX caps it at 3 %"),
])
def test_each_check_fails_or_warns_on_the_vehicle_that_should(facts, check_id, level, says):
    got = by_id(K.run_checks(facts, Expectations()))[check_id]
    assert got.level == level and says in got.reason, got


def test_pass_paths_the_defaults_do_not_show():
    assert K.check_gcs_failsafe(boat(params={"FS_GCS_ENABLE": 1})).reason == \
        "on a link cut: HOLD after 6.5 s (FS_GCS_TIMEOUT + FS_TIMEOUT)"
    assert K.check_override_timeout(boat(params={"RC_OVERRIDE_TIME": 1.0}), Expectations()).level == PASS
    told = K.check_override_timeout(boat(), Expectations(override_timeout_s=1.0))   # the runtime sets it first
    assert told.level == PASS and "--override-timeout" in told.reason
    assert K.check_rc_ranges(boat(params={"RC1_TRIM": 900}), Expectations(pwm=(1100, 1500, 1900))).level == PASS
    assert K.check_modes(boat(modes=None)).level == PASS                     # firmware that lists no modes
    assert K.check_home(boat(armed=True, armable=False)).level == PASS
    assert K.check_armable(boat(armed=True, armable=False)).reason == "armed"
    assert K.check_gcs_sysid(boat(params={"MAV_GCS_SYSID": None, "SYSID_MYGCS": 255}), Expectations()).reason \
        .startswith("SYSID_MYGCS 255")                                       # the name before ArduPilot 4.7
    assert K.check_system_id(boat(system_id=2), Expectations(target_system=1)).level == FAIL


# ArduPilot's SYS_STATUS with ARMING_CHECK 0 (read from SITL): the pre-arm bit present, not enabled, not
# healthy, so MAVSDK's armable is False (libraries/GCS_MAVLink/GCS.cpp); the vehicle then arms at once.
ARMING_OFF = dict(armable=False, prearm_check_enabled=False)


@pytest.mark.parametrize("facts, level, says", [
    (boat(**ARMING_OFF, params={"ARMING_CHECK": 0}), UNKNOWN,
     "arming checks are off (ARMING_CHECK 0; SYS_STATUS reports the pre-arm check not enabled)"),
    # ArduPilot 4.7 releases: ARMING_SKIPCHK instead (-1 skips every check)
    (boat(**ARMING_OFF, params={"ARMING_CHECK": None, "ARMING_SKIPCHK": -1}), UNKNOWN, "(ARMING_SKIPCHK -1;"),
    (boat(armable=False, prearm_check_enabled=True), FAIL, "pre-arm checks fail after 6 s"),
    (boat(armable=False, prearm_check_enabled=None), FAIL, "pre-arm checks fail"),   # no SYS_STATUS read
    (boat(**ARMING_OFF, armed=True), PASS, "armed"),
])
def test_arming_checks_switched_off_are_unknown_not_a_failure(facts, level, says):
    got = K.check_armable(facts)
    assert got.level == level and says in got.reason, got
    if level == UNKNOWN:
        assert "arming itself is the test" in got.reason and got.fix


def test_an_unknown_is_a_warning_ready_unless_strict():
    checks = K.run_checks(boat(**ARMING_OFF, params={"ARMING_CHECK": 0, **SAFE_BOAT, "RC_OVERRIDE_TIME": 1.0,
                                                       "FS_GCS_ENABLE": 1}), Expectations())
    assert [c.id for c in checks if c.level != PASS] == ["position.armable"]
    assert K.verdict(checks) == (True, [])
    assert [c.id for c in K.verdict(checks, strict=True)[1]] == ["position.armable"]
    assert summary(checks, True) == f"ready for usv-runtime: {len(checks) - 1} passed, 0 warnings, 1 unknown, 0 failed"
    row = next(line for line in table(checks, width=200).splitlines() if line.startswith("position.armable "))
    assert row.split()[1:5] == ["UNKNOWN", "arming", "checks", "are"]
    assert "fix: turn the arming checks back on (ARMING_CHECK 1)" in table(checks, width=200)
    assert summary([Check("a", WARN, "")], False, strict=True) == \
        "NOT ready: 0 passed, 1 warning, 0 failed (--strict: warnings count): a"


OFF = None   # a parameter not reported


@pytest.mark.parametrize("params, level, says", [
    # RCn_OPTION 46: libraries/RC_Channel/RC_Channel.cpp do_aux_function_rc_override_enable
    ({"RC7_OPTION": 46}, PASS, "RC7_OPTION 46: the switch on channel 7 cuts the runtime's overrides when low (under "
                               "1200 µs) and allows them when high (over 1800 µs)"),
    ({"RC7_OPTION": 46, "RC8_OPTION": 46}, PASS, "RC7_OPTION 46, RC8_OPTION 46: the switch on channel 7"),
    ({"RC9_OPTION": 41}, WARN, "no RC override-enable switch (no RCn_OPTION is 46)"),          # 41: ArmDisarm, not 46
    ({"RC3_OPTION": 46}, WARN, "RC3_OPTION 46 is on a channel the runtime steers with"),
    ({f"RC{ch}_OPTION": OFF for ch in range(1, 17)}, UNKNOWN, "RCn_OPTION not reported"),
])
def test_safety_pilot_switch(params, level, says):
    got = K.check_safety_pilot(boat(params=params), Expectations())
    assert got.level == level and says in got.reason, got
    if level == WARN and "no RC" in got.reason:
        assert "RC7_OPTION 46" in got.fix


@pytest.mark.parametrize("options, level, says, fix", [
    (32, PASS, "RC_OPTIONS 32: MAVLink RC overrides are not ignored", ""),      # bit 5 only: ArduRover's default
    (2, FAIL, "RC_OPTIONS 2 has bit 1 (Ignore MAVLink Overrides)", "set RC_OPTIONS 0"),
    (34, FAIL, "ignores every override", "set RC_OPTIONS 32"),                  # 32 + 2
    (OFF, UNKNOWN, "RC_OPTIONS not reported", ""),
])
def test_rc_options_that_ignore_overrides_fail(options, level, says, fix):
    got = K.check_rc_options(boat(params={"RC_OPTIONS": options}))
    assert got.level == level and says in got.reason and got.fix.endswith(fix), got


@pytest.mark.parametrize("params, level, says", [
    # libraries/AC_Fence/AC_Fence.cpp (TYPE bits 2 circle, 4 polygons; ACTION) and Rover/fence.cpp (the breach)
    ({}, WARN, "no geofence (FENCE_ENABLE 0)"),
    ({"FENCE_ENABLE": 1}, PASS, "fence: a 300 m circle round home and the uploaded polygons and circles; on a breach "
                                "ArduRover does RTL (else HOLD) (FENCE_ACTION 1; HOLD beyond 100 m outside)"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 2, "FENCE_ACTION": 2, "FENCE_RADIUS": 80.0}, PASS,
     "fence: a 80 m circle round home; on a breach ArduRover does HOLD (FENCE_ACTION 2;"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 4, "FENCE_ACTION": 6}, PASS,
     "the uploaded polygons and circles (polygons only count once uploaded: the preflight cannot see them); on a "
     "breach ArduRover does LOITER (else HOLD) (FENCE_ACTION 6"),
    ({"FENCE_ENABLE": 1, "FENCE_ACTION": 5}, PASS, "does disarm (FENCE_ACTION 5"),
    ({"FENCE_ENABLE": 1, "FENCE_ACTION": 0}, WARN, "FENCE_ACTION 0 only reports a breach"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 1}, WARN, "FENCE_TYPE 1 has neither a circle (2) nor polygons (4)"),  # max alt
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 2, "FENCE_RADIUS": 1.0}, WARN, "FENCE_RADIUS 1 m is less than FENCE_MARGIN 2 m"),
    ({"FENCE_ENABLE": OFF}, UNKNOWN, "not reported"),
])
def test_fence(params, level, says):
    got = K.check_fence(boat(params=params))
    assert got.level == level and says in got.reason, got


@pytest.mark.parametrize("params, level, says", [
    # Rover/ekf_check.cpp and Rover/defines.h (0 disabled, 1 HOLD, 2 report only)
    ({}, PASS, "HOLD on a bad EKF (variances over 0.8) in the modes that need a position; in MANUAL, where the "
               "runtime steers, it only reports"),
    ({"FS_EKF_ACTION": 2}, WARN, "does a report only (FS_EKF_ACTION 2)"),
    ({"FS_EKF_ACTION": 0}, WARN, "does nothing (disabled) (FS_EKF_ACTION 0)"),
    ({"FS_EKF_THRESH": 0.0}, WARN, "the EKF check is off (FS_EKF_THRESH 0)"),
    ({"FS_EKF_THRESH": 1.0}, PASS, "variances over 1"),                                        # "relaxed": still listed
    ({"FS_EKF_THRESH": 1.5}, WARN, "FS_EKF_THRESH 1.5 is looser"),
    ({"FS_EKF_ACTION": OFF}, UNKNOWN, "not reported"),
])
def test_ekf_failsafe(params, level, says):
    got = K.check_ekf_failsafe(boat(params=params))
    assert got.level == level and says in got.reason, got


@pytest.mark.parametrize("params, level, says", [
    # libraries/AP_BattMonitor/AP_BattMonitor_Params.cpp (0 disables a level; Rover actions 0-5), Rover/failsafe.cpp
    ({}, WARN, "monitored (BATT_MONITOR 4) but no failsafe level is set: a flat battery"),
    ({"BATT_MONITOR": 0}, WARN, "no battery monitor (BATT_MONITOR 0)"),
    ({"BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 2}, PASS, "low (below 10.5 V): HOLD (BATT_FS_LOW_ACT 2)"),
    ({"BATT_LOW_VOLT": 10.5}, WARN, "a low battery is only reported: low below 10.5 V: BATT_FS_LOW_ACT 0"),
    ({"BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 2, "BATT_LOW_TIMER": 0}, WARN,                 # 0 s: voltages off
     "no failsafe level is set (a voltage level is set, but its timer is 0: off)"),
    ({"BATT_CRT_VOLT": 9.9, "BATT_FS_CRT_ACT": 2, "BATT_LOW_TIMER": 0}, WARN, "no failsafe level is set"),
    ({"BATT_CRT_VOLT": 9.9, "BATT_FS_CRT_ACT": 2, "BATT_CRT_TIMER": 0}, WARN, "no failsafe level is set"),  # newer: ms
    ({"BATT_CRT_VOLT": 9.9, "BATT_FS_CRT_ACT": 2, "BATT_CRT_TIMER": 2000}, PASS, "critical (below 9.9 V): HOLD"),
    ({"BATT_LOW_MAH": 800, "BATT_FS_LOW_ACT": 1, "BATT_CRT_MAH": 300, "BATT_FS_CRT_ACT": 5}, PASS,
     "low (under 800 mAh left): RTL (else HOLD) (BATT_FS_LOW_ACT 1); critical (under 300 mAh left): disarm "
     "(BATT_FS_CRT_ACT 5)"),
    ({"BATT_CRT_VOLT": 9.9, "BATT_FS_CRT_ACT": 3}, PASS, "critical (below 9.9 V): SmartRTL (else RTL, else HOLD)"),
    ({"BATT_MONITOR": OFF}, UNKNOWN, "BATT_MONITOR not reported"),
])
def test_battery_failsafe(params, level, says):
    got = K.check_battery_failsafe(boat(params=params))
    assert got.level == level and says in got.reason, got


def test_gcs_failsafe_values_read_as_rover_does():
    """Rover/Rover.cpp gcs_failsafe_check and Rover/failsafe.cpp failsafe_trigger: FS_GCS_ENABLE 2 only
    differs in AUTO; the reaction is FS_GCS_TIMEOUT (5 s) then FS_TIMEOUT (1.5 s)."""
    assert K.check_gcs_failsafe(boat(params={"FS_GCS_ENABLE": 2})).reason == \
        "on a link cut: HOLD after 6.5 s (FS_GCS_TIMEOUT + FS_TIMEOUT)"
    got = K.check_gcs_failsafe(boat(params={"FS_GCS_ENABLE": 1, "FS_ACTION": 6}))
    assert got.level == PASS and got.reason.startswith("on a link cut: LOITER (else HOLD) after 6.5 s")
    assert K.check_gcs_failsafe(boat(params={"FS_GCS_ENABLE": 1, "FS_ACTION": 0})).level == WARN


def test_a_boat_set_up_for_a_safety_pilot_passes_every_vehicle_check():
    checks = K.run_checks(boat(params={**SAFE_BOAT, "RC_OVERRIDE_TIME": 1.0, "FS_GCS_ENABLE": 1}), Expectations())
    assert {c.level for c in checks} == {PASS}, [c for c in checks if c.level != PASS]


def test_another_firmware_gets_no_parameter_checks():
    checks = by_id(K.run_checks(boat(autopilot="px4"), Expectations()))
    assert set(checks) == {"vehicle.found", "vehicle.firmware", "vehicle.system_id", "position.gps_fix",
                           "position.global", "position.home", "position.armable"}
    assert K.recommended_changes(boat(autopilot="px4"), Expectations()) == []


def test_profile_against_the_trained_hulls():
    sitl = VehicleProfile(0.74, 0.05, cruise_throttle=0.1, name="SITL motorboat")
    assert K.check_profile(Expectations(profile=sitl)).level == PASS
    stiff = K.check_profile(Expectations(profile=VehicleProfile(1.6, 2.0)))
    assert stiff.level == WARN and "K 1.60 /(m·rad) (trained 0.2–0.8)" in stiff.reason and "T 2.00 s" in stiff.reason
    slow = by_id(K.run_checks(boat(), Expectations(profile=sitl, cruise_throttle=0.05, cruise_throttle_source="profile")))
    assert slow["runtime.cruise_throttle"].level == FAIL and "(profile) → 1525 µs" in slow["runtime.cruise_throttle"].reason


def _radar(**kw):
    return RadarFacts("usv/radar/scan", **{"scans": 21, "beam_counts": (360,), "rate_hz": 10.0, **kw})


POLICIES = PolicyFacts("models", modules=("goal", "circle", "avoid"), control_period_s=0.2, radar_beams=360)


@pytest.mark.parametrize("radar, level, says", [
    (_radar(), PASS, "10.0 scans/s, 360 beams"),
    (_radar(scans=0, rate_hz=None, beam_counts=(), malformed=3, last_error="not CDR"), FAIL, "3 malformed: not CDR"),
    (_radar(rate_hz=0.5), FAIL, "slower than one per 1 s"),
    (_radar(rate_hz=3.0), WARN, "below the control rate (5 Hz)"),
    (_radar(beam_counts=(180,)), WARN, "180 beams"),
])
def test_radar_rate_and_beams(radar, level, says):
    got = K.check_radar(radar, POLICIES)
    assert got.level == level and says in got.reason, got


def test_policy_files_load_or_fail_naming_the_problem(tmp_path):
    good = load_policy_facts(ROOT / "models")
    assert good.error is None and good.radar_beams == 360 and good.control_period_s == pytest.approx(0.2)
    assert K.check_policies(good).level == PASS
    bad = load_policy_facts(tmp_path)
    assert K.check_policies(bad).level == FAIL and "goal.onnx" in bad.error


def test_recommended_changes_are_what_the_checks_ask_for():
    changes = {c.name: (c.current, c.value) for c in K.recommended_changes(
        boat(params={"MAV_GCS_SYSID": 254, "FS_ACTION": 1}), Expectations())}
    assert changes == {"MAV_GCS_SYSID": (254, 255.0), "RC_OVERRIDE_TIME": (3.0, 1.0), "FS_GCS_ENABLE": (0, 1.0),
                       "FS_ACTION": (1, 2.0)}
    assert K.recommended_changes(boat(params={"RC_OVERRIDE_TIME": 1.0, "FS_GCS_ENABLE": 1}), Expectations()) == []


@pytest.mark.parametrize("conn, url", [
    ("udpin:0.0.0.0:14550", "udpin://0.0.0.0:14550"), ("udp:127.0.0.1:14550", "udpin://127.0.0.1:14550"),
    ("udpout:192.0.2.1:14550", "udpout://192.0.2.1:14550"), ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"), ("/dev/ttyUSB0,57600", "serial:///dev/ttyUSB0:57600"),
    ("/dev/ttyACM0", "serial:///dev/ttyACM0:115200"),
])
def test_connection_strings_of_usv_runtime_become_mavsdk_urls(conn, url):
    assert mavsdk_url(conn) == url


@pytest.mark.parametrize("conn", ["foo:bar", "tcp:127.0.0.1", "tcp:127.0.0.1:99999", "udpin::14550",
                                  "/dev/ttyUSB0,fast", "tcp:127.0.0.1:port"])
def test_connection_strings_mavsdk_cannot_take(conn):
    with pytest.raises(ConnectionStringError):
        mavsdk_url(conn)


class ScriptedRadar:
    """A RadarSubscriber's surface, fed 10 scans/s stamped on the radar's clock, 90 beams."""

    key = "usv/radar/scan"

    def __init__(self, clock):
        self.clock = clock

    def _n(self):
        return int(self.clock() * 10)   # scans so far: one every 0.1 s of the clock

    def latest(self):
        return (type("Scan", (), {"n_beams": 90, "stamp_s": 100 + self._n() / 10})(), self.clock())

    def stats(self):
        n = self._n()
        return {"received": n + 2, "malformed": 2, "duplicates": 0, "out_of_order": 0, "clock_resets": 0,
                "last_error": "not CDR", "stamp_s": 100 + n / 10}


def test_radar_rate_is_counted_on_the_radar_clock():
    now = [0.05]

    def sleep(dt):
        now[0] += dt
    facts = sample_radar(ScriptedRadar(lambda: now[0]), 1.0, 2.0, clock=lambda: now[0], sleep=sleep)
    assert facts.rate_hz == pytest.approx(10.0, rel=0.06) and facts.beam_counts == (90,)
    assert facts.scans == pytest.approx(21, abs=1) and facts.malformed == 0


# ============================================================ the command against the mock
def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


@pytest.fixture
def mock(tmp_path):
    """start(*mock args) → the tcp: connection of a mock ArduRover boat at 5× (stopped after the test)."""
    procs = []

    def start(*args):
        port = free_port(socket.SOCK_STREAM)
        proc = spawn([sys.executable, "-m", "sitl.mock_autopilot", "--hull", "ardurover", "--speedup", "5",
                      "--listen", f"tcpin:127.0.0.1:{port}", *args], tmp_path / f"mock-{port}.log")
        procs.append(proc)
        deadline = time.monotonic() + 15
        while not _listening(port):
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / f"mock-{port}.log").read_text()
            time.sleep(0.05)
        return f"tcp:127.0.0.1:{port}"
    yield start
    for p in procs:
        stop_process(p)


@pytest.fixture(scope="module")
def radar_endpoint():
    """A radar publishing 10 LaserScans/s of 360 beams, stamped with Unix time, on a Zenoh listener."""
    yield from scan_publisher()


def preflight(link, *args, radar=None, timeout=120):
    """usv-preflight in its own process group: (exit code, JSON or None, stderr, what it left running)."""
    zenoh = ["--zenoh-connect", radar] if radar else ["--zenoh-listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}",
                                                      "--radar-timeout", "0.5"]
    before = my_children()
    proc = subprocess.Popen([sys.executable, "-m", "runtime.preflight.cli", "--link", link, *zenoh, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            start_new_session=True)
    out, err = proc.communicate(timeout=timeout)
    left = leftovers(before, pgids=(proc.pid,))
    data = json.loads(out) if "--json" in args and out.strip().startswith("{") else None
    return proc.returncode, data, err if data is not None else out + err, left


def levels(data) -> dict:
    return {c["id"]: c["level"] for c in data["checks"]}


def test_mock_boat_is_ready_with_the_defaults_warnings_and_nothing_is_written(mock, radar_endpoint):
    link = mock()
    code, data, _err, left = preflight(link, "--json", radar=radar_endpoint)
    assert code == 0 and not left, (data, left)
    assert {i for i, lv in levels(data).items() if lv != PASS} == DEFAULT_WARNINGS
    assert [c["name"] for c in data["recommended"]] == ["RC_OVERRIDE_TIME", "FS_GCS_ENABLE"] and data["fixed"] is None
    radar = next(c for c in data["checks"] if c["id"] == "radar")
    # the world publishes at 10 Hz; a loaded machine delivers a little less within the window
    assert "360 beams" in radar["reason"] and 8.0 <= float(radar["reason"].split(" scans/s")[0]) <= 10.5
    code, data, _err, _left = preflight(link, "--json", "--strict", radar=radar_endpoint)
    assert code == 1 and levels(data)["runtime.override_timeout"] == WARN      # still 3 s: nothing was written


def test_fix_writes_the_recommended_parameters_and_reads_them_back(mock, radar_endpoint):
    """On a boat whose owner set up a safety pilot's switch, a fence and a battery failsafe
    (what --fix cannot choose), --fix leaves nothing to warn about."""
    link = mock(*(a for name, value in SAFE_BOAT.items() for a in ("--param", f"{name}={value}")))
    code, data, err, left = preflight(link, "--json", "--fix", "--strict", radar=radar_endpoint)
    assert code == 0 and not left, (err, data)
    assert data["fixed"] == {"RC_OVERRIDE_TIME": {"written": 1.0, "read_back": 1.0, "error": None},
                             "FS_GCS_ENABLE": {"written": 1.0, "read_back": 1.0, "error": None}}
    assert set(levels(data).values()) == {PASS} and data["recommended"] == []
    assert "RC_OVERRIDE_TIME: 3 → 1" in err and "FS_GCS_ENABLE set (read back 1)" in err
    code, _data, table, _left = preflight(link, radar=radar_endpoint)          # a new run reads the stored values
    assert code == 0 and "on a link cut: HOLD after 6.5 s" in table and "ready for usv-runtime" in table


def test_a_parameter_that_refuses_to_be_set_is_named(mock):
    link = mock("--refuse-param", "RC_OVERRIDE_TIME")
    code, data, err, _left = preflight(link, "--json", "--fix")
    assert code == 1
    assert data["fixed"]["RC_OVERRIDE_TIME"]["read_back"] == 3.0 and data["fixed"]["FS_GCS_ENABLE"]["read_back"] == 1.0
    assert "RC_OVERRIDE_TIME NOT set" in err and "it reads 3" in err


def test_a_vehicle_set_up_to_fail_the_runtime_checks(mock):
    link = mock("--param", "FRAME_CLASS=1", "--param", "MAV_GCS_SYSID=254", "--param", "RC_OVERRIDE_TIME=0",
                "--param", "RC1_TRIM=900", "--param", "RC3_DZ=60", "--without-mode", "HOLD")
    code, data, _err, _left = preflight(link, "--json")
    assert code == 1
    got = levels(data)
    for check_id in ("vehicle.boat", "runtime.gcs_sysid", "runtime.override_timeout", "runtime.rc_ranges",
                     "runtime.modes", "runtime.cruise_throttle", "radar"):
        assert got[check_id] == FAIL, (check_id, data["checks"])
    reasons = {c["id"]: c["reason"] for c in data["checks"]}
    assert "FRAME_CLASS 1 (rover)" in reasons["vehicle.boat"] and "no HOLD" in reasons["runtime.modes"]
    assert got["vehicle.firmware"] == PASS                                      # still ArduRover (a ground rover)


def test_a_vehicle_without_position_and_with_the_runtimes_system_id(mock):
    link = mock("--ready-after", "100000", "--sysid", "255")
    code, data, _err, _left = preflight(link, "--json", "--wait", "2")
    got = levels(data)
    assert code == 1 and got["position.gps_fix"] == got["position.global"] == got["position.armable"] == FAIL
    assert got["position.home"] == WARN and got["vehicle.system_id"] == FAIL


def test_another_firmware_and_an_old_arduRover(mock):
    code, data, _err, _left = preflight(mock("--autopilot-type", "12"), "--json")
    assert code == 1 and levels(data)["vehicle.firmware"] == FAIL and "runtime.gcs_sysid" not in levels(data)
    _code, data, _err, _left = preflight(mock("--firmware-version", "3.6.0"), "--json")
    firmware = next(c for c in data["checks"] if c["id"] == "vehicle.firmware")
    assert firmware["level"] == WARN and "ArduRover 3.6.0-dev: older than 4.0.0" in firmware["reason"]


def test_no_vehicle_and_bad_input(tmp_path):
    code, data, _err, _left = preflight(f"udpin:127.0.0.1:{free_port()}", "--json", "--connect-timeout", "1")
    assert code == 1 and levels(data)["vehicle.found"] == FAIL
    for bad in (["--link", "serial:oops"], ["--link", "tcp:127.0.0.1:5760", "--pwm", "2000,1500,1000"],
                ["--link", "tcp:127.0.0.1:5760", "--vehicle", str(tmp_path / "none.yaml")]):
        proc = subprocess.run([sys.executable, "-m", "runtime.preflight.cli", *bad], capture_output=True, text=True,
                              cwd=ROOT, timeout=60)
        assert proc.returncode == 2 and proc.stderr.startswith("usv-preflight: ") and "Traceback" not in proc.stderr
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:   # a UDP port already bound by another program: MAVSDK cannot open it
        code, _data, err, _left = preflight(f"udpin:127.0.0.1:{taken.getsockname()[1]}")
        assert code == 2 and "MAVSDK cannot open udpin://127.0.0.1" in err and "Traceback" not in err
    finally:
        taken.close()


def test_mavsdk_lets_go_of_the_connection_and_leaves_no_process(tmp_path):
    """MAVSDK runs in this process (no mavsdk_server): after a gather, no child process, and the
    runtime can bind the same UDP port at once."""
    before = my_children()
    port = free_port()
    mock = spawn([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{port}", "--speedup", "5"],
                 tmp_path / "mock.log")
    try:
        facts = gather_vehicle(f"udpin://127.0.0.1:{port}", 10.0, 5.0)
        assert facts.found and facts.params["FRAME_CLASS"] == 2
        assert facts.prearm_check_enabled is True and facts.armable                # SYS_STATUS read directly
        assert my_children() == before | {mock.pid}
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.close()
    finally:
        stop_process(mock)
    assert not leftovers(before)


# ============================================================ usv-runtime runs the same checks
def test_usv_runtime_refuses_a_failed_check_unless_told_to_fly_anyway(mock, tmp_path):
    link = mock("--param", "MAV_GCS_SYSID=254")
    port = link.rsplit(":", 1)[1]
    args = [sys.executable, "-m", "runtime.app", "--mission", "examples/buoys.yaml", "--link", f"tcp:127.0.0.1:{port}",
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}", "--radar-timeout", "1",
            "--log", str(tmp_path / "run.jsonl")]
    proc = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "preflight FAILED: runtime.gcs_sysid: MAV_GCS_SYSID is 254" in proc.stdout
    assert "preflight failed (runtime.gcs_sysid, radar): refusing to start" in proc.stdout
    assert "vehicle system 1 found" not in proc.stdout                        # the runtime never opened its link
    record = next(json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines() if "preflight" in line)
    assert {c["id"] for c in record["preflight"]["checks"] if c["level"] == FAIL} == {"runtime.gcs_sysid", "radar"}
    proc = subprocess.run([*args, "--fly-despite-failed-preflight"], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert "flying anyway (--fly-despite-failed-preflight)" in proc.stdout and "vehicle system 1 found" in proc.stdout
    assert proc.returncode == 3 and "no radar scan" in proc.stdout            # then the runner's own refusal


def test_a_mavsdk_call_that_never_returns_does_not_hold_the_process():
    """MAVSDK's asyncio plugins run their blocking calls in the loop's default executor; one that
    never returns (get_all_params through a router that drops the answers) must be abandoned at
    its timeout, and the process must still exit: a subprocess times the whole of it."""
    import subprocess
    import sys
    import time
    script = ("import asyncio, threading, time\n"
              "from runtime.preflight.mavsdk_client import _run\n"
              "async def stuck():\n"
              "    loop = asyncio.get_running_loop()\n"
              "    try:\n"
              "        await asyncio.wait_for(loop.run_in_executor(None, threading.Event().wait), 0.5)\n"
              "    except asyncio.TimeoutError:\n"
              "        return 'timed out'\n"
              "print(_run(stuck()))\n")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0 and proc.stdout.strip() == "timed out", proc.stderr
    assert time.monotonic() - t0 < 10


# ============================================================ a dead or refused link
def _closed_tcp_port() -> int:
    """A loopback TCP port nothing listens on (bound, then closed: a connect is refused)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_a_refused_tcp_connection_is_named_as_such():
    from runtime.preflight.mavsdk_client import tcp_refusal
    port = _closed_tcp_port()
    assert tcp_refusal(f"tcpout://127.0.0.1:{port}") == "connection refused"
    listening = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listening.bind(("127.0.0.1", 0))
    listening.listen(1)
    try:   # something listens: the link opens, so it is not the link that failed
        assert tcp_refusal(f"tcpout://127.0.0.1:{listening.getsockname()[1]}") == ""
    finally:
        listening.close()
    assert tcp_refusal("udpin://127.0.0.1:14550") == ""
    refused = K.check_found(boat(found=False, refused="connection refused", waited_s=3.0))
    assert refused.level == FAIL and refused.reason.startswith("connection refused on tcpout://127.0.0.1:5770")
    assert "no autopilot answered" not in refused.reason
    silent = K.check_found(boat(found=False, waited_s=3.0))
    assert silent.reason == "no autopilot answered on tcpout://127.0.0.1:5770 within 3 s (--connect-timeout)"


class SilentRadar:
    """A RadarSubscriber's surface on which no scan ever arrives."""

    key = "usv/radar/scan"

    def latest(self):
        return None

    def stats(self):
        return {"received": 0, "malformed": 0, "duplicates": 0, "out_of_order": 0, "clock_resets": 0,
                "last_error": None, "stamp_s": None}


def test_no_vehicle_stops_the_radar_wait_at_once():
    """MAVSDK on a UDP port nobody sends to: the gather ends at the connect timeout, not at the
    radar's 30 s, and the radar is not judged."""
    from runtime.preflight.run import Waits, gather
    t0 = time.monotonic()
    vehicle, radar = gather(f"udpin://127.0.0.1:{free_port()}", SilentRadar(),
                            Waits(connect_s=1.0, ready_s=30.0, radar_s=30.0, radar_window_s=2.0))
    took = time.monotonic() - t0
    assert not vehicle.found and radar is None
    assert 0.9 <= took < 5.0, took


def _runtime(*args, timeout=90):
    """usv-runtime on examples/buoys.yaml: (exit code, stdout + stderr, wall seconds)."""
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", "examples/buoys.yaml",
                           "--zenoh-listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}", *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    return proc.returncode, proc.stdout + proc.stderr, time.monotonic() - t0


@pytest.mark.parametrize("fly_anyway", [False, True])
def test_usv_runtime_on_a_dead_or_refused_link_fails_within_the_connect_timeout(fly_anyway):
    """The radar's own 30 s (the default --radar-timeout) is not waited; the verdict names the
    cause and offers no --fly-despite-failed-preflight: there is no boat to fly."""
    extra = ["--fly-despite-failed-preflight"] if fly_anyway else []
    port = _closed_tcp_port()
    code, out, wall = _runtime("--link", f"tcp:127.0.0.1:{port}", "--connect-timeout", "2", *extra)
    assert code == 3 and wall < 20, (wall, out)
    assert f"connection refused on tcpout://127.0.0.1:{port}" in out and "no autopilot answered" not in out, out
    assert f"refusing to start: no vehicle on --link tcp:127.0.0.1:{port}" in out
    assert "radar" not in out and "--fly-despite-failed-preflight" not in out and "flying anyway" not in out
    udp = free_port()
    code, out, wall = _runtime("--link", f"udpin:127.0.0.1:{udp}", "--connect-timeout", "2", *extra)
    assert code == 3 and wall < 20, (wall, out)
    assert f"no autopilot answered on udpin://127.0.0.1:{udp} within 2 s (--connect-timeout)" in out, out
    assert "radar" not in out and "--fly-despite-failed-preflight" not in out and "flying anyway" not in out


def test_usv_runtime_names_usv_preflight_for_a_parameter_fix(mock):
    """usv-runtime has no --fix: the fix of a parameter names usv-preflight's, with this link."""
    link = mock()
    code, out, _wall = _runtime("--link", link, "--radar-timeout", "1")
    assert code == 3, out                                                     # the radar fails: no world
    assert f"(fix: set RC_OVERRIDE_TIME 1 (usv-preflight --link {link} --fix))" in out, out
    assert "(fix: set FS_GCS_ENABLE 1 and FS_ACTION 2 (HOLD) (usv-preflight --link" in out
    assert " (--fix)" not in out
