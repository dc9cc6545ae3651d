"""The embedded simulator's runs: a folder of their own each, a ``latest`` link, no temporary
folder left behind, an interrupted run marked as such, and the simulators' own errors
reported at once (real processes; the temporary directory is the test's own)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.embedded import new_run_dir, point_latest
from runtime.run_report import chart_title

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "examples" / "buoys.yaml"
SCENARIO = ROOT / "examples" / "scenario_multi_buoy.yaml"


def runtime_cmd(out, *flags):
    return [sys.executable, "-m", "runtime.app", "--mission", str(MISSION), "--out-dir", str(out), "--quiet", *flags]


def private_tmp(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    return tmp, dict(os.environ, TMPDIR=str(tmp))


def leftovers(tmp):
    return sorted(p.name for p in tmp.glob("usv-embedded-*"))


def wait_for_event(log: Path, text: str, proc, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and any(text == json.loads(ln).get("event") for ln in log.read_text().splitlines()
                                if ln.endswith("}")):
            return True
        time.sleep(0.1)
    return False


def test_run_folders_are_never_reused_and_latest_points_at_the_newest(tmp_path):
    t = 1798086612.0   # 2026-12-24 04:30:12 UTC
    first, second = new_run_dir(tmp_path / "out", t), new_run_dir(tmp_path / "out", t)
    (tmp_path / "out" / "20261224T043012Z-3").mkdir()   # taken by someone else
    third, fourth = new_run_dir(tmp_path / "out", t), new_run_dir(tmp_path / "out", t + 1)
    assert [p.name for p in (first, second, third, fourth)] == [
        "20261224T043012Z", "20261224T043012Z-2", "20261224T043012Z-4", "20261224T043013Z"]
    latest = tmp_path / "out" / "latest"
    point_latest(first)
    (first / "a").write_text("first")
    point_latest(second)
    assert os.readlink(latest) == "20261224T043012Z-2" and latest.resolve() == second.resolve()
    assert (first / "a").read_text() == "first"       # the older run is kept
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")) == []


def test_the_chart_title_names_an_interrupted_run():
    assert chart_title(MISSION, 0).endswith(": complete")
    assert "INTERRUPTED by SIGINT (exit 130)" in chart_title(MISSION, 130)
    assert "INTERRUPTED by SIGTERM (exit 143)" in chart_title(MISSION, 143)
    assert "NOT COMPLETE (exit 3)" in chart_title(MISSION, 3)


def test_the_world_simulator_checks_a_scenario_and_starts_nothing(tmp_path):
    def world(*args):
        return subprocess.run([sys.executable, "-m", "sitl.world_sim", *args], capture_output=True, text=True,
                              timeout=60, cwd=ROOT)

    ok = world("--check", "--scenario", str(SCENARIO))
    assert ok.returncode == 0 and ok.stdout == ok.stderr == ""
    bad = tmp_path / "bad.yaml"
    bad.write_text(SCENARIO.read_text().replace("mission: buoys.yaml", f"mission: {MISSION}")
                   .replace("speed_mps: 1.0", "speed_mps: -1.0", 1))
    refused = world("--check", "--scenario", str(bad))
    assert refused.returncode == 2 and "obstacles[0].speed_mps" in refused.stderr
    assert world("--scenario", str(SCENARIO)).returncode == 2   # without --check a vehicle link is required


def test_a_bad_scenario_is_refused_at_once_naming_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SCENARIO.read_text().replace("mission: buoys.yaml", f"mission: {MISSION}")
                   .replace("radius_m: 0.75", "radius_m: -0.75", 1))
    tmp, env = private_tmp(tmp_path)
    t0 = time.monotonic()
    proc = subprocess.run(runtime_cmd(tmp_path / "out", "--scenario", str(bad)), capture_output=True, text=True,
                          timeout=60, env=env, cwd=ROOT)
    took = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    assert "obstacles[0].radius_m: expected a positive number of metres, got -0.75" in proc.stderr
    assert "radar" not in proc.stderr                 # no preflight: nothing was started
    assert took < 10, took                            # it used to wait out the 30 s radar check
    assert not (tmp_path / "out").exists() and leftovers(tmp) == []


def test_a_simulator_failing_after_start_ends_the_run_with_its_own_message(tmp_path):
    # valid on its own, refused only once the vehicle's home places it: 110 km away
    late = tmp_path / "far.yaml"
    late.write_text(f"mission: {MISSION}\nobstacles:\n  - id: F1\n    start: {{lat: 23.25, lon: 113.53}}\n"
                    "    course_deg: 0\n    speed_mps: 0\n")
    tmp, env = private_tmp(tmp_path)
    t0 = time.monotonic()
    proc = subprocess.run(runtime_cmd(tmp_path / "out", "--scenario", str(late)), capture_output=True,
                          text=True, timeout=90, env=env, cwd=ROOT)
    took = time.monotonic() - t0
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "the world simulator (usv-sim-world) exited with code 2" in proc.stderr
    assert "obstacles[0].start: expected within 10000 m of the origin" in proc.stderr
    assert "preflight" not in proc.stdout + proc.stderr
    assert took < 20, took                            # not the 30 s radar wait
    run = (tmp_path / "out" / "latest").resolve()
    figures = json.loads((run / "mission-figures.json").read_text())
    assert figures["exit_code"] == 2 and figures["outcome"] == "incomplete"
    assert "expected within 10000 m" in (run / "world.log").read_text()
    assert leftovers(tmp) == []


@pytest.mark.slow
def test_interrupted_and_failed_runs_keep_their_own_folders(tmp_path):
    out = tmp_path / "out"
    tmp, env = private_tmp(tmp_path)

    def fly_until_armed(*flags, log=None):
        rt = subprocess.Popen(runtime_cmd(out, *flags), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env, cwd=ROOT)
        try:
            assert wait_for_event(log or out / "latest" / "mission-log.jsonl", "armed", rt, 90), rt.communicate()
        except BaseException:
            rt.kill()
            raise
        time.sleep(1.0)
        return rt

    # Ctrl-C: exit 130, marked interrupted, its files complete
    rt = fly_until_armed()
    rt.send_signal(signal.SIGINT)
    _stdout, _stderr = rt.communicate(timeout=30)
    assert rt.returncode == 130, _stderr
    first = (out / "latest").resolve()
    figures = json.loads((first / "mission-figures.json").read_text())
    assert figures["exit_code"] == 130 and figures["outcome"] == "interrupted"
    assert "INTERRUPTED by SIGINT" in figures["outcome_detail"]
    assert (first / "mission.png").read_bytes()[:4] == b"\x89PNG"
    assert (first / "mission.mcap").stat().st_size > 1000 and (first / "mission-log.jsonl").stat().st_size > 0
    assert f"run folder {out / first.name}" in _stdout
    # one count of the interrupted run: the runtime's summary, the figures file and usv-replay agree
    records = [json.loads(ln) for ln in (first / "mission-log.jsonl").read_text().splitlines()]
    summary = next(r for r in records if "exit_code" in r)["summary"]
    replayed = json.loads(subprocess.run([sys.executable, "-m", "runtime.recording.replay", str(first / "mission.mcap"),
                                          "--json", "--png", str(tmp_path / "r.png")], capture_output=True, text=True,
                                         timeout=120, cwd=ROOT).stdout)
    assert summary["mission_time_s"] == figures["mission_time_s"] == replayed["mission_time_s"] is not None
    assert summary["module_switches"] == figures["module_switches"] == replayed["module_switch_count"]
    kept = {p.name: p.read_bytes() for p in first.iterdir()}
    assert leftovers(tmp) == []

    # SIGTERM, with --log and --record named: those files, the rest in a new folder
    log, rec = tmp_path / "own-log.jsonl", tmp_path / "own.mcap"
    rt = fly_until_armed("--log", str(log), "--record", str(rec), log=log)
    rt.send_signal(signal.SIGTERM)
    rt.communicate(timeout=30)
    assert rt.returncode == 143
    second = (out / "latest").resolve()
    assert second != first and second.parent == first.parent
    assert log.stat().st_size > 0 and rec.stat().st_size > 1000
    assert not (second / "mission-log.jsonl").exists() and not (second / "mission.mcap").exists()
    figures = json.loads((second / "mission-figures.json").read_text())
    assert figures["outcome"] == "interrupted" and figures["exit_code"] == 143
    assert figures["log"] == str(log) and figures["recording"] == str(rec)
    assert {p.name: p.read_bytes() for p in first.iterdir()} == kept   # the first run untouched
    assert leftovers(tmp) == []

    # the world simulator dies mid-run: the runtime ends at once, naming it
    rt = fly_until_armed()
    world = subprocess.run(["pgrep", "-P", str(rt.pid), "-f", "sitl.world_sim"], capture_output=True,
                           text=True).stdout.split()
    assert len(world) == 1
    os.kill(int(world[0]), signal.SIGKILL)
    t0 = time.monotonic()
    _stdout, _stderr = rt.communicate(timeout=60)
    took = time.monotonic() - t0
    assert rt.returncode == 3, _stderr
    assert "the world simulator (usv-sim-world) was killed by SIGKILL" in _stderr
    assert took < 8, took        # the watch's 0.2 s, then the vehicle released and the chart drawn
    third = (out / "latest").resolve()
    figures = json.loads((third / "mission-figures.json").read_text())
    assert third not in (first, second) and figures["outcome"] == "incomplete" and figures["exit_code"] == 3
    assert leftovers(tmp) == []
