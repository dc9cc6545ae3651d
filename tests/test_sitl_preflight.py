"""``usv-preflight`` against ArduRover SITL (motorboat frame), through MAVSDK.

A fresh SITL boat with ArduRover's shipped defaults is ready with exactly the warnings those
defaults earn (RC_OVERRIDE_TIME 3 s, GCS failsafe off, no RC override-enable switch, no fence, no
battery failsafe level); ``--fix`` writes the two parameters it can choose and reads them back,
leaving the three that need the owner's values. A SITL set up to fail (MAV_GCS_SYSID 254) fails
that check, while its safety pilot's switch, fence and battery failsafe pass. No process is
left behind.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from sitl.ardurover import ArduRoverSitl
from sitl_support import ROOT, SITL_SPEEDUP, leftovers, my_children, require_sitl, scan_publisher

pytestmark = pytest.mark.sitl


@pytest.fixture
def radar_endpoint():
    """A radar publishing 10 LaserScans/s of 360 beams, stamped with Unix time, on a Zenoh listener."""
    yield from scan_publisher()


def run_preflight(link, radar, *args):
    before = my_children()
    proc = subprocess.Popen([sys.executable, "-m", "runtime.preflight.cli", "--link", link, "--zenoh-connect", radar,
                             "--json", "--wait", "90", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, start_new_session=True)
    out, err = proc.communicate(timeout=240)
    assert not leftovers(before, pgids=(proc.pid,)), "usv-preflight left a process behind"
    assert out.strip().startswith("{"), err[-2000:]
    return proc.returncode, json.loads(out), err


def report(capsys, name, data, wall_s):
    with capsys.disabled():
        print(f"\n[sitl] preflight {name}: exit {data['exit_code']} in {wall_s:.1f} s wall; "
              + "; ".join(f"{c['id']} {c['level']}" for c in data["checks"] if c["level"] != "pass")
              + f"; firmware: {next(c['reason'] for c in data['checks'] if c['id'] == 'vehicle.firmware')}", flush=True)


DEFAULT_WARNINGS = {"runtime.override_timeout", "runtime.gcs_failsafe", "runtime.safety_pilot", "failsafe.fence",
                    "failsafe.battery"}
OWNERS_CHOICES = {"runtime.safety_pilot", "failsafe.fence", "failsafe.battery"}
"""The warnings --fix leaves: a switch channel, a fence radius and a battery voltage are the owner's to choose."""
SAFE_BOAT = {"RC7_OPTION": 46, "FENCE_ENABLE": 1, "FENCE_TYPE": 2, "FENCE_ACTION": 2, "BATT_LOW_VOLT": 10.5,
             "BATT_FS_LOW_ACT": 2}


@pytest.mark.timeout(400)
def test_sitl_boat_is_ready_with_arduRovers_default_warnings_and_fix_writes_two(tmp_path, radar_endpoint, capsys):
    require_sitl()
    with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path) as sitl:
        t0 = time.monotonic()
        code, data, err = run_preflight(sitl.serial0, radar_endpoint)
        report(capsys, "fresh SITL", data, time.monotonic() - t0)
        levels = {c["id"]: c["level"] for c in data["checks"]}
        assert code == 0, data["checks"]
        assert {i for i, lv in levels.items() if lv != "pass"} == DEFAULT_WARNINGS
        assert set(levels.values()) == {"pass", "warn"}
        reasons = {c["id"]: c["reason"] for c in data["checks"]}
        assert reasons["vehicle.boat"] == "FRAME_CLASS 2 (boat)" and reasons["vehicle.firmware"].startswith("ArduRover 4.")
        assert reasons["runtime.gcs_sysid"].startswith("MAV_GCS_SYSID 255")   # 4.7's name; SYSID_MYGCS before it
        assert "MANUAL and HOLD among the vehicle's 14 modes" == reasons["runtime.modes"]
        t0 = time.monotonic()
        code, data, err = run_preflight(sitl.serial0, radar_endpoint, "--fix")
        report(capsys, "--fix", data, time.monotonic() - t0)
        assert code == 0, (err[-2000:], data["checks"])
        assert data["fixed"] == {"RC_OVERRIDE_TIME": {"written": 1.0, "read_back": 1.0, "error": None},
                                 "FS_GCS_ENABLE": {"written": 1.0, "read_back": 1.0, "error": None}}
        assert {c["id"] for c in data["checks"] if c["level"] != "pass"} == OWNERS_CHOICES
    assert not leftovers(pgids=(sitl.pgid,))


@pytest.mark.timeout(300)
def test_sitl_set_up_to_ignore_the_runtimes_overrides_fails(tmp_path, radar_endpoint, capsys):
    require_sitl()
    with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path, params={"MAV_GCS_SYSID": 254, **SAFE_BOAT}) as sitl:
        t0 = time.monotonic()
        code, data, _err = run_preflight(sitl.serial0, radar_endpoint)
        report(capsys, "MAV_GCS_SYSID 254, a safety pilot, fence and battery failsafe", data, time.monotonic() - t0)
    gcs = next(c for c in data["checks"] if c["id"] == "runtime.gcs_sysid")
    assert code == 1 and gcs["level"] == "fail" and "MAV_GCS_SYSID is 254" in gcs["reason"]
    reasons = {c["id"]: (c["level"], c["reason"]) for c in data["checks"]}
    assert reasons["runtime.safety_pilot"] == ("pass", "RC7_OPTION 46: the switch on channel 7 cuts the runtime's "
                                               "overrides when low (under 1200 µs) and allows them when high (over "
                                               "1800 µs)")
    assert reasons["failsafe.fence"][0] == "pass" and "a 300 m circle round home" in reasons["failsafe.fence"][1]
    assert "ArduRover does HOLD (FENCE_ACTION 2" in reasons["failsafe.fence"][1]
    assert reasons["failsafe.battery"][0] == "pass" and "low (below 10.5 V): HOLD" in reasons["failsafe.battery"][1]
    assert {c["name"] for c in data["recommended"]} >= {"MAV_GCS_SYSID"}
