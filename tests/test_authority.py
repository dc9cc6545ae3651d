"""Who is in charge of the boat (runtime/authority.py): the pure rules, then the runtime against
the mock autopilot over real sockets, with a second ground station that takes the boat over
and the vehicle's own GCS failsafe.

The vehicle side is observed in the mock autopilot's own telemetry log (``--log``, a .tlog of
every message it sent and received, stamped by the mock): the runtime's overrides against the
HEARTBEAT in which the vehicle first reported the new mode.
"""

import json
import math
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from runtime.authority import (HOLD, MANUAL, Authority, Cause, OverrideEcho, Resume, after_link_loss, attribute)
from runtime.embedded import free_port
from runtime.laserscan import encode_laserscan
from runtime.radar_input import open_session, parse_command
from sitl.fault_proxy import FaultProxy

MAV = mavutil.mavlink
RTL = 11


# --------------------------------------------------------------------------- the pure rules
def test_a_mode_not_asked_for_or_a_disarm_loses_authority_once():
    a = Authority(MANUAL)
    assert a.observe(1.0, MANUAL, True) is None and a.held
    a.note_texts(1.9, ["GCS Failsafe"])
    y = a.observe(2.0, HOLD, True)
    assert y is not None and y.cause is Cause.MODE and y.mode == HOLD and y.text == "GCS Failsafe"
    assert "HOLD" in y.describe() and not a.held
    assert a.observe(2.2, RTL, True) is None, "already yielded: a second change is not a second takeover"
    assert a.resume() is y and a.held
    y2 = a.observe(3.0, MANUAL, False)
    assert y2.cause is Cause.DISARMED and len(a.takeovers) == 2


def test_the_cause_is_the_autopilots_own_words_when_it_gives_them():
    assert attribute(["EKF3 IMU0 is using GPS", "Circle fence breached", "Hold"]) == "Circle fence breached"
    assert attribute(["PreArm: blah", "Battery 1 is low 10.20V used 0 mAh"]) == "Battery 1 is low 10.20V used 0 mAh"
    assert attribute(["AHRS: EKF3 active", "[runtime] vehicle clock went back"]) == "AHRS: EKF3 active"
    assert attribute(["Throttle armed", "[runtime] mode"]) is None, "an unrelated text is no cause"
    assert attribute([]) is None


@pytest.mark.parametrize("mode, armed, said, resume, expected", [
    (MANUAL, True, False, True, Resume.CARRY_ON),           # nothing happened while the link was down
    (MANUAL, True, True, True, Resume.CARRY_ON),
    (HOLD, True, True, True, Resume.AFTER_FAILSAFE),        # the vehicle's own GCS failsafe: the exception
    (HOLD, True, True, False, Resume.YIELD),                # --no-resume-after-failsafe
    (HOLD, True, False, True, Resume.YIELD),                # HOLD, but nobody said failsafe: an operator
    (RTL, True, True, True, Resume.YIELD),                  # a failsafe that chose RTL is not ours to undo
    (MANUAL, False, False, True, Resume.YIELD),             # disarmed meanwhile
    (HOLD, False, True, True, Resume.YIELD),                # FS_ACTION disarm
])
def test_after_a_link_loss(mode, armed, said, resume, expected):
    assert after_link_loss(mode, armed, said, resume) is expected


def test_override_echo_matches_what_was_sent_and_notices_when_it_stops():
    echo = OverrideEcho(ignored_after_s=1.0, latency_s=1.0, min_samples=3)
    t = 0.0
    for k in range(20):                                    # 5 Hz RC_CHANNELS echoing 10 Hz overrides
        t = 0.1 * k
        echo.sent(t, 1500 + k, 1550)
        if k % 2 == 0:
            assert not echo.reported(t + 0.02, 1500 + k, 1550)
    # the safety pilot's switch goes low: RC_CHANNELS show the sticks (1500 / 1500)
    verdicts = []
    for k in range(20, 40):
        t = 0.1 * k
        echo.sent(t, 1500 + k, 1550)
        if k % 2 == 0:
            verdicts.append((round(t - 2.0, 2), echo.reported(t + 0.02, 1500, 1500)))
    first = next(dt for dt, v in verdicts if v)
    assert 1.0 <= first <= 1.21, verdicts            # after 1 s of samples that echo nothing, not before


def test_override_echo_judges_nothing_when_nothing_was_sent():
    echo = OverrideEcho()
    assert not any(echo.reported(t, 1100, 1100) for t in np.arange(0, 5, 0.2))


def test_operator_commands():
    assert parse_command(b"resume") == "resume"
    assert parse_command(b' {"command": "Pause"} ') == "pause"
    for bad in (b"go", b'{"cmd": "resume"}', b"\xff\xfe", b"[1]"):
        with pytest.raises(ValueError):
            parse_command(bad)


# --------------------------------------------------------------------------- against the mock, over sockets
def read_log(path):
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return out


def events(path):
    return [r["event"] for r in read_log(path) if "event" in r]


class Radar:
    """Empty 10 m LaserScans at 10 Hz on a Zenoh listener of its own (Unix-time stamps)."""

    def __init__(self):
        self.endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        self.session = open_session(listen=[self.endpoint])
        self.pub = self.session.declare_publisher("usv/radar/scan")
        self.commands = self.session.declare_publisher("usv/runtime/command")
        self.status: list[dict] = []
        self.sub = self.session.declare_subscriber("usv/runtime/status",
                                                   lambda s: self.status.append(json.loads(s.payload.to_bytes())))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.wait(0.1):
            self.pub.put(encode_laserscan(np.full(360, 10.0), 0.0, 2 * math.pi / 360, 0.0, 10.0, time.time()))

    def close(self):
        self.stop.set()
        self.thread.join()
        self.sub.undeclare()
        self.session.close()


def wait_for(cond, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def tlog_messages(path):
    """(mock wall time, message) of every message the mock sent or received."""
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            return out
        out.append((m._timestamp, m))


def overrides_after_mode(tlog, mode):
    """Of the runtime's RC overrides, those that still steered (a value other than release or
    leave-alone on channel 1 or 3) after the first HEARTBEAT the mock sent in ``mode``."""
    msgs = tlog_messages(tlog)
    t_mode = next(t for t, m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
                  and m.custom_mode == mode)
    steering = [t for t, m in msgs if m.get_type() == "RC_CHANNELS_OVERRIDE" and t > t_mode
                and any(v not in (0, 65535) for v in (m.chan1_raw, m.chan3_raw))]
    released = [t for t, m in msgs if m.get_type() == "RC_CHANNELS_OVERRIDE" and t > t_mode
                and m.chan1_raw == 0 and m.chan3_raw == 0]
    return t_mode, steering, released


def start_mock(tmp_path, outs, *params):
    tlog = tmp_path / "vehicle.tlog"
    args = [sys.executable, "-m", "sitl.mock_autopilot", "--speedup", "2", "--log", str(tlog)]
    for o in outs:
        args += ["--out", o]
    for p in params:
        args += ["--param", p]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), tlog


def start_runtime(tmp_path, link, radar, *extra):
    mission = tmp_path / "far.yaml"
    mission.write_text("buoys:\n  - id: FAR\n    position: {x: 0.0, y: 400.0}\n")
    log = tmp_path / "log.jsonl"
    rt = subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link", link,
                           "--zenoh-connect", radar.endpoint, "--arm", "--log", str(log), "--quiet", *extra],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return rt, log


def stop(proc, sig=subprocess.signal.SIGINT, timeout_s=15):
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def steering_ticks(log):
    return [r for r in read_log(log) if r.get("module") in ("circle", "goal") and (r.get("throttle_pwm") or 0) > 1500]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_second_ground_station_takes_over_and_the_operator_hands_back(tmp_path, capsys):
    """Another GCS puts the boat in HOLD mid-mission: the runtime stops overriding within one tick,
    says so, publishes status while it waits, leaves the operator's MANUAL alone, and goes on
    only on the operator's 'resume'."""
    p_rt, p_gcs = free_port(), free_port()
    mock, tlog = start_mock(tmp_path, [f"udpout:127.0.0.1:{p_rt}", f"udpout:127.0.0.1:{p_gcs}"])
    radar = Radar()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    rt, log = start_runtime(tmp_path, f"udpin:127.0.0.1:{p_rt}", radar)

    def set_mode(mode):
        assert gcs.wait_heartbeat(timeout=5) is not None   # a udpin peer answers whoever it last heard
        gcs.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
                                  0, 0, 0, 0, 0)
    try:
        assert wait_for(lambda: len(steering_ticks(log)) >= 10, 45), events(log)
        set_mode(HOLD)
        assert wait_for(lambda: any(e.startswith("authority lost") for e in events(log)), 5), events(log)
        lost = next(e for e in events(log) if e.startswith("authority lost"))
        assert "HOLD" in lost and "released" in lost, lost
        ticks_at_loss = len(steering_ticks(log))
        time.sleep(2.0)
        # the operator drives by hand: MANUAL selected is not a hand-back
        set_mode(MANUAL)
        time.sleep(3.0)
        assert len(steering_ticks(log)) == ticks_at_loss, "the runtime steered after it lost authority"
        yielded = [s for s in radar.status if s.get("outcome") == "yielded"]
        assert len(yielded) >= 10, "no status while yielded"          # 5 s at 5 Hz × 2
        assert all(not s["authority"]["held"] and s["authority"]["cause"] == "mode changed" for s in yielded)
        assert rt.poll() is None

        t_mode, steering, released = overrides_after_mode(tlog, HOLD)
        assert len(steering) <= 1, (f"{len(steering)} overrides steered after the vehicle reported HOLD "
                                    f"(at most the one tick in flight)")
        assert released and (not steering or released[0] >= steering[-1]), "no release of the channels"
        with capsys.disabled():
            print(f"\n[mock] takeover: {len(steering)} steering override(s) after the HOLD heartbeat, channels "
                  f"released {1e3 * (released[0] - t_mode):.0f} ms (wall, 2x) after it", flush=True)
        manual_again = [t for t, m in tlog_messages(tlog) if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
                        and m.custom_mode == MANUAL and t > t_mode]
        assert manual_again and not [t for t, m in tlog_messages(tlog) if m.get_type() == "RC_CHANNELS_OVERRIDE"
                                     and t > manual_again[0] and m.chan3_raw not in (0, 65535)], \
            "the runtime took the sticks from an operator driving in MANUAL"

        # the operator's console: usv-command sends 'resume' and waits for the status to show it took
        done = subprocess.run([sys.executable, "-m", "runtime.command_cli", "resume", "--zenoh-connect",
                               radar.endpoint, "--wait", "20"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and "resume: done" in done.stdout, done.stdout + done.stderr
        assert any(e.startswith("authority back") for e in events(log)), events(log)
        assert wait_for(lambda: len(steering_ticks(log)) >= ticks_at_loss + 5, 10), "no steering after resume"
    finally:
        stop(rt)
        stop(mock)
        gcs.close()
        radar.close()
    assert rt.returncode == 130
    ev = events(log)
    assert any("overrides released, HOLD confirmed" in e for e in ev), ev   # its own again: it stops as usual


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("resume_after_failsafe", [True, False])
def test_gcs_failsafe_during_a_link_cut(tmp_path, resume_after_failsafe):
    """FS_GCS_ENABLE 1, FS_ACTION 2: a link cut longer than FS_GCS_TIMEOUT puts the vehicle in
    HOLD. Once the link is back the runtime takes MANUAL again and goes on (the one exception),
    or with --no-resume-after-failsafe waits for the operator."""
    p_proxy, p_rt = free_port(), free_port()
    proxy = FaultProxy(("127.0.0.1", p_proxy), ("127.0.0.1", p_rt)).start()
    mock, tlog = start_mock(tmp_path, [f"udpout:127.0.0.1:{p_proxy}"], "FS_GCS_ENABLE=1", "FS_ACTION=2",
                            "FS_GCS_TIMEOUT=2")
    radar = Radar()
    extra = () if resume_after_failsafe else ("--no-resume-after-failsafe",)
    rt, log = start_runtime(tmp_path, f"udpin:127.0.0.1:{p_rt}", radar, "--link-lost-timeout", "30", *extra)
    try:
        assert wait_for(lambda: len(steering_ticks(log)) >= 10, 45), events(log)
        proxy.cut(4.0)    # wall s: 8 s of the mock's clock at 2x, past FS_GCS_TIMEOUT 2 s + FS_TIMEOUT 1.5 s
        assert wait_for(lambda: any(e.startswith("vehicle link back") for e in events(log)), 15), events(log)
        n = len(steering_ticks(log))
        if resume_after_failsafe:
            assert wait_for(lambda: any("GCS failsafe held it in HOLD" in e for e in events(log)), 10), events(log)
            assert wait_for(lambda: len(steering_ticks(log)) >= n + 5, 10), events(log)
        else:
            assert wait_for(lambda: any(e.startswith("authority lost") for e in events(log)), 10), events(log)
            time.sleep(2.0)
            assert len(steering_ticks(log)) == n
    finally:
        stop(rt)
        stop(mock)
        proxy.close()
        radar.close()
    msgs = tlog_messages(tlog)
    assert any(m.get_type() == "STATUSTEXT" and m.text == "GCS Failsafe" for _, m in msgs), "the failsafe never tripped"
    holds = [t for t, m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == HOLD]
    assert holds, "the vehicle never held"
    if not resume_after_failsafe:
        assert not any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == MANUAL
                       for t, m in msgs if t > holds[0]), "the runtime switched the vehicle back by itself"


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_on_takeover_exit_ends_with_its_code_and_leaves_the_vehicle_alone(tmp_path):
    p_rt, p_gcs = free_port(), free_port()
    mock, tlog = start_mock(tmp_path, [f"udpout:127.0.0.1:{p_rt}", f"udpout:127.0.0.1:{p_gcs}"])
    radar = Radar()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    rt, log = start_runtime(tmp_path, f"udpin:127.0.0.1:{p_rt}", radar, "--on-takeover", "exit")
    try:
        assert wait_for(lambda: len(steering_ticks(log)) >= 5, 45), events(log)
        assert gcs.wait_heartbeat(timeout=5) is not None
        gcs.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL,
                                  0, 0, 0, 0, 0)
        rt.wait(15)
    finally:
        stop(rt)
        stop(mock)
        gcs.close()
        radar.close()
    assert rt.returncode == 6, rt.stdout.read()
    summary = next(r for r in read_log(log) if "exit_code" in r)
    assert summary["exit_code"] == 6
    msgs = tlog_messages(tlog)
    t_rtl = next(t for t, m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == RTL)
    # the second GCS sent its one DO_SET_MODE before the vehicle reported RTL: any later one is the runtime's
    later = [m.param2 for t, m in msgs if m.get_type() == "COMMAND_LONG" and m.command == MAV.MAV_CMD_DO_SET_MODE
             and t > t_rtl]
    assert later == [], f"the runtime asked for modes {later} after the vehicle was taken over"


def test_usv_command_says_so_when_no_runtime_answers():
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    session = open_session(listen=[endpoint])       # a Zenoh network with no runtime on it
    try:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "runtime.command_cli", "resume", "--zenoh-connect", endpoint,
                               "--wait", "1.5"], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 1 and "no status from the runtime" in proc.stderr, proc.stderr
        assert time.monotonic() - t0 < 10
    finally:
        session.close()
    bad = subprocess.run([sys.executable, "-m", "runtime.command_cli", "resume", "--wait", "0"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--wait" in bad.stderr


def test_usv_command_reads_the_status_as_the_runtime_writes_it():
    from runtime.command_cli import took_effect
    held = {"authority": {"held": True}}
    yielded = {"authority": {"held": False, "cause": "mode changed"}, "outcome": "yielded"}
    assert took_effect("resume", held) and not took_effect("resume", yielded)
    assert took_effect("pause", yielded) and not took_effect("pause", held)
    assert not took_effect("resume", {}) and not took_effect("pause", {})   # a status with no authority: unknown
