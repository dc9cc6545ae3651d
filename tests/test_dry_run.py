"""``usv-runtime --dry-run``: the whole start-up and the mission's decisions at the dock, with
nothing that moves the boat — checked on the vehicle's side, in the mock autopilot's own
telemetry log of every message it received."""

import subprocess
import sys

import pytest
from pymavlink import mavutil

from runtime.embedded import free_port
from test_authority import Radar, read_log, start_mock, start_runtime, stop, tlog_messages

MAV = mavutil.mavlink


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_dry_run_decides_and_logs_but_sends_nothing_that_moves_the_boat(tmp_path):
    p_rt = free_port()
    mock, vehicle_tlog = start_mock(tmp_path, [f"udpout:127.0.0.1:{p_rt}"])
    radar = Radar()
    rt, log = start_runtime(tmp_path, f"udpin:127.0.0.1:{p_rt}", radar, "--dry-run", "6")
    try:
        out, _ = rt.communicate(timeout=90)
    finally:
        stop(rt)
        stop(mock)
        radar.close()
    # start_runtime passes --arm: a dry run refuses it, before anything is sent
    assert rt.returncode == 2 and "--dry-run moves nothing" in out, out
    assert not log.exists() or not [r for r in read_log(log) if "module" in r]

    # without --arm
    mock, vehicle_tlog = start_mock(tmp_path, [f"udpout:127.0.0.1:{p_rt}"])
    radar = Radar()
    try:
        mission = tmp_path / "far.yaml"
        log = tmp_path / "dry.jsonl"
        rt = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link",
                             f"udpin:127.0.0.1:{p_rt}", "--zenoh-connect", radar.endpoint, "--log", str(log),
                             "--quiet", "--dry-run", "6"], capture_output=True, text=True, timeout=90)
    finally:
        stop(mock)
        radar.close()
    assert rt.returncode == 0, rt.stdout + rt.stderr
    ticks = [r for r in read_log(log) if "module" in r]
    assert len(ticks) >= 20 and all(r["dry_run"] for r in ticks)          # ~6 s at 5 Hz of decisions
    assert {r["module"] for r in ticks} <= {"circle", "goal", "blind", "no position"}
    assert any(r["steering_pwm"] is not None for r in ticks)               # what it would have sent
    events = [r["event"] for r in read_log(log) if "event" in r]
    assert any(e.startswith("dry run complete") for e in events), events
    # the vehicle's side: no override, no mode change, no arming, from anyone
    msgs = [m for _, m in tlog_messages(vehicle_tlog) if m.get_srcSystem() == 255]
    assert msgs and not [m for m in msgs if m.get_type() == "RC_CHANNELS_OVERRIDE"]
    commands = {m.command for m in msgs if m.get_type() == "COMMAND_LONG"}
    assert not commands & {MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_CMD_COMPONENT_ARM_DISARM}, commands
    assert not [m for m in msgs if m.get_type() in ("SET_MODE", "PARAM_SET")]
