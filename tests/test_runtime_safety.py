"""usv-runtime's safety behaviour against the mock autopilot over real sockets.

This test plays the radar (a Zenoh publisher it controls), so it can go silent; the
vehicle is the mock ArduRover autopilot in its own process, so it can be frozen
(SIGSTOP) to lose its heartbeat. The runtime's JSON-lines log is the observation.
"""

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from runtime.embedded import free_port
from runtime.laserscan import encode_laserscan
from runtime.radar_input import open_session


def read_log(path):
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass  # a line being written
    return out


def wait_event(path, text, timeout_s, publish=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if publish:
            publish()
        if any(text in r.get("event", "") for r in read_log(path)):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_blind_heartbeat_loss_and_sigterm(tmp_path):
    mission = tmp_path / "far.yaml"
    mission.write_text("buoys:\n  - id: FAR\n    position: {x: 0.0, y: 400.0}\n")
    log = tmp_path / "log.jsonl"
    p_rt, z = free_port(), free_port(socket.SOCK_STREAM)
    mock = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{p_rt}",
                             "--speedup", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    session = open_session(listen=[f"tcp/127.0.0.1:{z}"])
    pub = session.declare_publisher("usv/radar/scan")
    stamp = [0.0]

    def publish():   # stamped with Unix time, as a ROS radar driver does (not the vehicle clock)
        stamp[0] = max(time.time(), stamp[0] + 1e-3)
        pub.put(encode_laserscan(np.full(360, 10.0), 0.0, 2 * math.pi / 360, 0.0, 10.0, stamp[0]))

    rt = subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link",
                           f"udpin:127.0.0.1:{p_rt}", "--zenoh-connect", f"tcp/127.0.0.1:{z}", "--arm",
                           "--log", str(log), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert wait_event(log, "armed", 30, publish), read_log(log)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:          # flying normally
            publish()
            time.sleep(0.05)
        ticks = [r for r in read_log(log) if r.get("module") == "circle"]
        assert ticks and ticks[-1]["throttle_pwm"] > 1500

        # 1. radar silent for > 1 s of vehicle time: blind, throttle neutral, rudder amidships
        assert wait_event(log, "radar stale", 5)
        time.sleep(0.5)
        blind = [r for r in read_log(log) if r.get("module") == "blind"]
        assert blind and all(r["throttle_pwm"] == 1500 and r["steering_pwm"] == 1500 for r in blind)
        assert wait_event(log, "radar back", 5, publish)

        # 2. vehicle heartbeat lost (autopilot frozen): overrides stop, mission kept
        n_ticks = len([r for r in read_log(log) if "module" in r])
        os.kill(mock.pid, signal.SIGSTOP)
        try:
            assert wait_event(log, "vehicle link lost", 6, publish)
            frozen = len([r for r in read_log(log) if "module" in r])
            time.sleep(1.0)
            assert len([r for r in read_log(log) if "module" in r]) == frozen  # nothing commanded meanwhile
        finally:
            os.kill(mock.pid, signal.SIGCONT)
        assert wait_event(log, "vehicle link back", 10, publish)
        assert wait_event(log, "vehicle still in MANUAL and armed: carrying on", 5, publish)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            publish()
            time.sleep(0.05)
        after = [r for r in read_log(log) if r.get("module") == "circle"]
        assert len(after) > n_ticks - len(blind) and after[-1]["buoy_index"] == 0  # same mission, resumed

        # 3. SIGTERM: overrides released, HOLD confirmed, exit 128 + 15
        rt.send_signal(signal.SIGTERM)
        out, _ = rt.communicate(timeout=15)
        assert rt.returncode == 143, out
        assert any("overrides released, HOLD confirmed" in r.get("event", "") for r in read_log(log))
    finally:
        if rt.poll() is None:
            rt.kill()
        mock.send_signal(signal.SIGINT)
        mock.wait(10)
        session.close()


class NanPolicy:
    """A policy file stand-in whose output is not a number."""

    control_period_s = 0.2
    image_size_px = 64

    def run(self, feeds):
        return np.array([[np.nan]], np.float32)


def test_non_finite_policy_output_gives_neutral_rudder_and_a_fault(tmp_path):
    from runtime.app import build_parser
    from runtime.runner import MissionRunner
    from runtime.settings import EXIT_MISSION_TIMEOUT, RunSettings
    from runtime.link import LinkConfig, VehicleLink
    from runtime.mission import load_mission

    mission = tmp_path / "m.yaml"
    mission.write_text("buoys:\n  - id: B1\n    position: {x: 0.0, y: 100.0}\n")
    port = free_port()
    mock = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{port}",
                             "--speedup", "4"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = VehicleLink(f"udpin:127.0.0.1:{port}", LinkConfig())
    args = build_parser().parse_args(["--mission", str(mission), "--quiet", "--max-mission-time", "3"])
    log = open(tmp_path / "log.jsonl", "w")
    nan = NanPolicy()
    runner = MissionRunner(RunSettings.from_args(args), load_mission(mission), {"circle": nan, "goal": nan, "avoid": nan}, link,
                           radar=None, status=None, log=log)
    try:
        assert runner.run() == EXIT_MISSION_TIMEOUT    # stopped by --max-mission-time, not by a crash
    finally:
        runner.shutdown()
        log.close()
        link.close()
        mock.send_signal(signal.SIGINT)
        mock.wait(10)
    assert runner.faults and "returned nan" in runner.faults[0]
    ticks = [r for r in read_log(tmp_path / "log.jsonl") if r.get("module") == "circle"]
    assert ticks and all(r["rudder"] == 0.0 and r["steering_pwm"] == 1500 for r in ticks)
