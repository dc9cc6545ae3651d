"""SITL-in-the-loop: the whole chain over real sockets.

The embedded mission (mock ArduRover autopilot + world simulator as separate processes, UDP
MAVLink, Zenoh on loopback, ONNX policies). The same runtime against ArduRover SITL:
tests/test_sitl_*.py.
"""

import json
import subprocess
import sys

import pytest


def run_runtime(args, timeout_s):
    return subprocess.run([sys.executable, "-m", "runtime.app", *args], capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.mark.slow
def test_embedded_multi_buoy_mission_completes(tmp_path):
    proc = run_runtime(["--mission", "examples/buoys.yaml", "--speedup", "8", "--out-dir", str(tmp_path),
                        "--override-timeout", "1"], 300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    run = tmp_path / "latest"   # the run's own folder
    events = [json.loads(line) for line in (run / "mission-log.jsonl").read_text().splitlines()]
    texts = [e["event"] for e in events if "event" in e]
    # the mock autopilot took the PARAM_SET over UDP: read back, the 1 s needs no warning
    assert "RC_OVERRIDE_TIME set to 1 s on the vehicle (was 3 s; stored in its parameters)" in texts
    assert any(t.startswith("RC_OVERRIDE_TIME 1 s: a link cut releases") for t in texts)
    assert not any("warning: RC_OVERRIDE_TIME" in t for t in texts)
    assert any("buoy B1 inspected" in t for t in texts) and any("buoy B2 inspected" in t for t in texts)
    assert "home reached" in texts
    assert texts.index(next(t for t in texts if "B1 inspected" in t)) < texts.index(
        next(t for t in texts if "B2 inspected" in t)) < texts.index("home reached")
    assert any("-> avoid" in t for t in texts), "the scripted encounters never engaged the avoidance module"
    ticks = [e for e in events if "module" in e]
    assert {"circle", "goal", "avoid"} <= {t["module"] for t in ticks}
    # every avoidance tick names the radar target track it was started for, and that track is
    # in the tick's tracks: a confirmed vessel with its CPA and TCPA
    avoiding = [t for t in ticks if t["module"] == "avoid"]
    assert avoiding and all(t["avoid_track"] for t in avoiding)
    for t in avoiding:
        if t["avoid_track"] != "untracked":
            (track,) = [k for k in t["tracks"] if k["track_id"] == t["avoid_track"]]
            assert track["status"] in ("confirmed", "coasting") and track["buoy_index"] is None
            assert {"cpa_m", "tcpa_s", "course_rad", "speed_mps", "x_m", "y_m"} <= set(track)
    assert any(t.startswith("avoiding T") for t in texts)
    # the control period is the policies' 0.2 s on the vehicle clock
    dts = [b["t"] - a["t"] for a, b in zip(ticks, ticks[1:]) if a["module"] == b["module"] != "blind"]
    assert 0.19 <= sorted(dts)[len(dts) // 2] <= 0.21
    figures = json.loads((run / "mission-figures.json").read_text())
    assert figures["exit_code"] == 0 and figures["outcome"] == "complete" and set(figures["closest_approach_m"]) == {"O1", "O2"}
    assert all(v is not None for v in figures["closest_approach_m"].values()), "an encounter never spawned"
    # no contact with any vessel or buoy: surface outside R_usv of the own ship (true tracks)
    assert figures["contacts"] == [], (figures["closest_approach_m"], figures["closest_buoy_m"])
    assert min(figures["closest_buoy_m"].values()) >= 1.0
    assert (run / "mission.png").read_bytes()[:4] == b"\x89PNG"


def test_invalid_mission_sends_nothing_and_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("buoys:\n  - id: B1\n    position: {x: 1}\n")
    proc = run_runtime(["--mission", str(bad), "--link", "udpin:127.0.0.1:9"], 60)
    assert proc.returncode == 2 and "position.y" in proc.stderr and "nothing sent" in proc.stderr

