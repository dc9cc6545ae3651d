"""Behaviour under faults (issue 7; docs/faults.md): whole missions over real sockets.

Every test flies the runtime against the mock autopilot and the world simulator in their
own processes (the embedded simulator, or :class:`runtime.embedded.EmbeddedWorld` driven
by the test where the test must kill or restart a process), with the fault-injecting
proxy on the MAVLink link or the radar fault model in the world simulator. What is
asserted comes from the runtime's JSON-lines log and the world simulator's own record of
closest approaches (computed from the true positions, not from anything the runtime
believes).
"""

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime import constants as C
from runtime.embedded import EmbeddedWorld, default_scenario

pytestmark = [pytest.mark.faults, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "examples" / "buoys.yaml"
SPEEDUP = 5.0


def read_log(path):
    out = []
    if not Path(path).exists():
        return out
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass   # a line cut short by a kill
    return out


def events(records):
    return [(r.get("t"), r["event"]) for r in records if "event" in r]


def ticks(records):
    return [r for r in records if "module" in r]


def fly_embedded(tmp_path, *flags, mission=MISSION, timeout_s=400):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--out-dir", str(out),
                           "--quiet", *flags], capture_output=True, text=True, timeout=timeout_s)
    run = out / "latest"   # the run's own folder
    figures = json.loads((run / "mission-figures.json").read_text()) if (run / "mission-figures.json").exists() else {}
    return proc, figures, read_log(run / "mission-log.jsonl")


def assert_no_contact(figures):
    closest = {**figures["closest_approach_m"], **figures["closest_buoy_m"]}
    assert figures["contacts"] == [], closest
    assert all(v is None or v >= C.SAFETY_RADIUS_M for v in closest.values()), closest


def one_buoy_mission(tmp_path):
    path = tmp_path / "one_buoy.yaml"
    path.write_text("buoys:\n  - id: B1\n    position: {x: 0.0, y: 40.0}\nhome: {x: 0.0, y: 0.0}\n")
    return path


# ----------------------------------------------------------------------------- lossy, late links
@pytest.mark.parametrize("drop", [0.1, 0.3])
def test_mission_completes_over_a_lossy_late_link(tmp_path, drop):
    spec = f"drop={drop},delay_ms=100,jitter_ms=50,seed=1"
    proc, figures, log = fly_embedded(tmp_path, "--link-faults", spec)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert_no_contact(figures)
    assert "fault proxy:" in proc.stdout and "dropped" in proc.stdout       # the faults were really there
    texts = [e for _, e in events(log)]
    assert any("B1 inspected" in e for e in texts) and any("B2 inspected" in e for e in texts)
    assert any("home reached" in e for e in texts)


# ----------------------------------------------------------------------------- a 5 s link cut
def test_link_cut_stops_commanding_and_the_mission_goes_on_from_where_it_was(tmp_path):
    mission = one_buoy_mission(tmp_path)
    proc, figures, log = fly_embedded(tmp_path, "--link-faults", "cut=30+5", mission=mission)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert_no_contact(figures)
    ev = events(log)
    lost = [t for t, e in ev if "vehicle link lost" in e]
    back = [t for t, e in ev if "vehicle link back" in e]
    assert len(lost) == 1 and len(back) == 1, ev
    # stopped commanding: no tick (so no override) between the loss and the return
    records = log
    i_lost = next(i for i, r in enumerate(records) if "vehicle link lost" in r.get("event", ""))
    i_back = next(i for i, r in enumerate(records) if "vehicle link back" in r.get("event", ""))
    assert not any("module" in r for r in records[i_lost:i_back])
    before = [r for r in records[:i_lost] if "module" in r][-1]
    after = [r for r in records[i_back:] if "module" in r][0]
    # the mission resumed where it was: same phase and buoy, θ_total kept — or restarted by
    # eq. 11 only if the boat drifted off the orbit band meanwhile
    assert (after["phase"], after["buoy_index"]) == (before["phase"], before["buoy_index"])
    if before["phase"] == "circle" and after["theta_total"] == 0.0 and before["theta_total"] != 0.0:
        d = math.hypot(after["x"] - 0.0, after["y"] - 40.0) - C.ORBIT_RADIUS_M
        assert abs(d) > C.ORBIT_TOLERANCE_M
    else:
        assert abs(after["theta_total"] - before["theta_total"]) < 1.0
    # nobody changed the mode meanwhile: the runtime goes on without switching it
    assert any("vehicle still in MANUAL and armed: carrying on" in e for _, e in ev), ev
    assert not any(e.startswith("authority lost") for _, e in ev), ev


# ----------------------------------------------------------------------------- autopilot restart
def start_runtime(sim, mission, log, *extra):
    return subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link", sim.link,
                             "--zenoh-connect", sim.zenoh_endpoint, "--arm", "--log", str(log), "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for_event(log, text, timeout_s, proc=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(text in e for _, e in events(read_log(log))):
            return True
        if proc is not None and proc.poll() is not None:
            return any(text in e for _, e in events(read_log(log)))
        time.sleep(0.1)
    return False


def test_autopilot_restart_is_detected_and_the_mission_goes_on(tmp_path):
    mission = one_buoy_mission(tmp_path)
    sim = EmbeddedWorld(default_scenario(mission, tmp_path), tmp_path, SPEEDUP).start()
    log = tmp_path / "log.jsonl"
    rt = start_runtime(sim, mission, log)
    try:
        assert wait_for_event(log, "armed", 60, rt), read_log(log)[-5:]
        time.sleep(3.0)                                   # ~15 s of vehicle time on the way to B1
        before = ticks(read_log(log))[-1]
        sim.restart_mock(kill=True)                      # a crash: heartbeat gap, time_boot_ms from 0
        assert wait_for_event(log, "autopilot restarted", 30, rt), events(read_log(log))[-8:]
        assert wait_for_event(log, "re-armed", 60, rt), events(read_log(log))[-8:]
        time.sleep(3.0)
        records = read_log(log)
        i_restart = next(i for i, r in enumerate(records) if "autopilot restarted" in r.get("event", ""))
        after = ticks(records[i_restart:])
        assert len(after) > 5
        assert all(r["throttle_pwm"] > 1500 for r in after[-5:])      # steering the mission again
        assert (after[-1]["phase"], after[-1]["buoy_index"]) == (before["phase"], before["buoy_index"])
        t = [r["t"] for r in ticks(records)]
        assert all(b > a for a, b in zip(t, t[1:]))                    # the mission clock never went back
    finally:
        rt.send_signal(signal.SIGTERM)
        try:
            rt.communicate(timeout=20)
        finally:
            sim.stop()
    assert rt.returncode == 143


# ----------------------------------------------------------------------------- runtime killed, --resume
def test_runtime_killed_mid_mission_resumes_from_its_log(tmp_path):
    sim = EmbeddedWorld(default_scenario(MISSION, tmp_path), tmp_path, SPEEDUP).start()
    log = tmp_path / "log.jsonl"
    rt = start_runtime(sim, MISSION, log)
    try:
        assert wait_for_event(log, "B1 inspected", 180, rt), events(read_log(log))[-8:]
        time.sleep(1.0)
        rt.kill()                                          # SIGKILL: no shutdown, no summary
        rt.wait()
        first = read_log(log)
        last_tick = ticks(first)[-1]
        assert last_tick["buoy_index"] == 1
        time.sleep(1.0)                                    # the autopilot drops the overrides meanwhile (3 s)
        rt = start_runtime(sim, MISSION, log, "--resume")
        out, _ = rt.communicate(timeout=240)
    finally:
        if rt.poll() is None:
            rt.kill()
        sim.stop()
    assert rt.returncode == 0, out[-3000:]
    records = read_log(log)
    starts = [r["mission_start"] for r in records if "mission_start" in r]
    assert len(starts) == 2 and starts[1]["resumed"] and starts[1]["origin"] == starts[0]["origin"]
    assert starts[1]["home_xy"] == starts[0]["home_xy"]
    i_resume = next(i for i, r in enumerate(records) if "resuming the interrupted mission" in r.get("event", ""))
    resumed = ticks(records[i_resume:])
    assert resumed and all(r["buoy_index"] >= 1 for r in resumed)      # B1 not flown again
    texts = [e for _, e in events(records[i_resume:])]
    assert any("B2 inspected" in e for e in texts) and any("home reached" in e for e in texts)
    assert records[-1].get("exit_code") == 0


def test_resume_refuses_another_missions_log(tmp_path):
    log = tmp_path / "log.jsonl"
    log.write_text(json.dumps({"t": 0.0, "mission_start": {"mission_sha256": "0" * 64, "origin": [22.0, 113.0],
                                                           "home_xy": [0, 0]}}) + "\n")
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", str(MISSION), "--link", "udpin:127.0.0.1:9",
                           "--log", str(log), "--resume"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "another mission" in proc.stderr and "Traceback" not in proc.stderr


# ----------------------------------------------------------------------------- radar faults
def test_radar_faults_blind_rule_and_no_contact(tmp_path):
    spec = "dropout=0.2,freeze=0.01+2,nan=0.01+1.5,spurious=0.005+0.3,beams=100+720,seed=2"
    proc, figures, log = fly_embedded(tmp_path, "--radar-faults", spec)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert_no_contact(figures)
    tk = ticks(log)
    steering = [r for r in tk if r["module"] != "blind"]
    # the documented blind rule: no steering tick on a scan older than 1 s of vehicle time. The
    # world simulator stamps scans on the vehicle clock, so the age is the tick's time minus
    # the scan's own stamp (a tick's time may run up to one period ahead of the last telemetry)
    ages = [r["t"] - r["scan_stamp"] for r in steering]
    assert max(ages) <= 1.0 + 0.2, max(ages)
    blind = [r for r in tk if r["module"] == "blind"]
    assert blind, "the fault settings should have produced at least one blind spell"
    assert all(r["throttle_pwm"] == 1500 and r["steering_pwm"] == 1500 for r in blind)
    summary = log[-1]
    assert summary["radar"]["malformed"] > 0          # the all-NaN scans were refused, not read as a clear sea


def test_a_killed_embedded_runtime_takes_its_simulators_with_it(tmp_path):
    """SIGKILL leaves no shutdown code to run: the children must still go (no orphan autopilot)."""
    out = tmp_path / "out"
    rt = subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(MISSION), "--out-dir", str(out),
                           "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_for_event(out / "latest" / "mission-log.jsonl", "armed", 60, rt)
        children = subprocess.run(["pgrep", "-P", str(rt.pid)], capture_output=True, text=True).stdout.split()
        assert len(children) >= 2                       # the mock autopilot and the world simulator
    finally:
        rt.kill()
        rt.wait()
    deadline = time.monotonic() + 10
    alive = children
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if Path(f"/proc/{p}").exists()
                 and "Z" not in Path(f"/proc/{p}/stat").read_text().split()[2]]
        time.sleep(0.2)
    assert alive == [], f"simulator processes outlived the runtime: {alive}"
