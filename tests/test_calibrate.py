"""usv-calibrate against the mock autopilot over real sockets: the profile it measures on
each hull preset against the preset's own parameters, and its failures (no vehicle, a boat
that stops answering, bad arguments) with their exit codes and no profile left behind."""

import signal
import subprocess
import sys
import time

import pytest
import yaml

from runtime.children import stop_process
from runtime.embedded import free_port


def mock(port, hull, speedup=2):
    return subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{port}",
                             "--speedup", str(speedup), "--hull", hull], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def calibrate(port, out, *extra, timeout=180):
    return subprocess.run([sys.executable, "-m", "runtime.calibrate", "--link", f"udpin:127.0.0.1:{port}", "--arm",
                           "--out", str(out), *extra], capture_output=True, text=True, timeout=timeout)


def stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)      # a mock frozen by a test must be able to answer SIGINT
    stop_process(proc, timeout_s=10.0)


@pytest.mark.slow
@pytest.mark.parametrize("hull,k_range,t_range", [
    # ours: sitl/vessel.py's VesselParams defaults K 0.35, T 0.8 (the fit allows for the mock's
    # ArduRover-like 30 µs steering dead zone, RC1_DZ, read from the vehicle)
    ("ours", (0.28, 0.42), (0.5, 1.1)),
    # ardurover: SIM_Sailboat's turning circle, K = 2·(35°·π/180)/(1.8·sin 35°)/(π/2) = 0.75 for small
    # steering; yaw lag 0.08 s (plus the link's delay)
    ("ardurover", (0.55, 0.95), (0.0, 0.3)),
])
def test_the_profile_measured_on_each_hull_is_that_hull(tmp_path, hull, k_range, t_range):
    port = free_port()
    proc = mock(port, hull)
    try:
        result = calibrate(port, tmp_path / "v.yaml")
    finally:
        stop(proc)
    assert result.returncode == 0, result.stdout + result.stderr
    profile = yaml.safe_load((tmp_path / "v.yaml").read_text())
    assert k_range[0] <= profile["rudder_gain_per_m"] <= k_range[1], profile
    assert t_range[0] <= profile["yaw_time_constant_s"] <= t_range[1], profile
    assert profile["cruise_throttle"] == 0.1
    assert 1.8 <= profile["cruise_speed_mps"] <= 2.2     # both presets make ≈ 2 m/s at 1550 µs (sqrt(0.2·49) = 3.1 on
    assert "usv-calibrate --link" in profile["measured"]  # ardurover before the dead zone: 1520 µs → 2.0 m/s)
    # the manoeuvre shown as it goes: the straight run, then the zig-zag's switches counting up to 8
    lines = result.stdout.splitlines()
    assert any("straight run:" in ln for ln in lines), result.stdout
    switches = [int(ln.split("switch ")[1].split(" of")[0]) for ln in lines if "zig-zag:" in ln]
    assert switches and switches == sorted(switches) and 4 <= switches[-1] <= 8, switches


def test_no_vehicle_is_exit_3_within_the_timeout(tmp_path):
    t0 = time.monotonic()
    result = calibrate(free_port(), tmp_path / "v.yaml", "--connect-timeout", "2", timeout=60)
    assert result.returncode == 3 and "no vehicle HEARTBEAT within 2 s" in result.stderr
    assert time.monotonic() - t0 < 30 and not (tmp_path / "v.yaml").exists()


@pytest.mark.slow
def test_a_boat_that_stops_answering_mid_manoeuvre_is_exit_4_and_no_profile(tmp_path):
    port = free_port()
    proc = mock(port, "ours")
    try:
        run = subprocess.Popen([sys.executable, "-m", "runtime.calibrate", "--link", f"udpin:127.0.0.1:{port}", "--arm",
                                "--out", str(tmp_path / "v.yaml")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
        deadline = time.monotonic() + 60
        out = ""
        while "straight run" not in out and time.monotonic() < deadline:
            out += run.stdout.readline()
        time.sleep(1.0)
        proc.send_signal(signal.SIGSTOP)              # the vehicle freezes: no telemetry any more
        stdout, stderr = run.communicate(timeout=60)
    finally:
        stop(proc)
    assert run.returncode == 4, out + stdout + stderr
    assert "no telemetry from the vehicle" in stderr and not (tmp_path / "v.yaml").exists()


@pytest.mark.parametrize("flags,message", [
    (["--steering", "2"], "--steering expects"),
    (["--switches", "1"], "--switches expects"),
    (["--out", "/nonexistent/dir/v.yaml"], "does not exist"),
])
def test_bad_arguments_are_exit_2(tmp_path, flags, message):
    result = calibrate(9, tmp_path / "v.yaml", *flags, timeout=60)
    assert result.returncode == 2 and message in result.stderr
