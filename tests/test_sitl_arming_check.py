"""A boat with its arming checks switched off (ARMING_CHECK 0) flies on ArduRover SITL.

ArduPilot then reports the pre-arm check in SYS_STATUS as present but not enabled and never
healthy (libraries/GCS_MAVLink/GCS.cpp), so MAVSDK's "armable" reads false although the
vehicle arms at once. The preflight must call that unknown (a warning), not wait for it and not
refuse: ``usv-runtime`` with the bare command flies a one-buoy mission to completion.
"""

from __future__ import annotations

import pytest

from sitl_support import assert_no_leftovers, fly_on_sitl, my_children, report, require_sitl

pytestmark = pytest.mark.sitl

ONE_BUOY = "buoys:\n  - id: B1\n    position: {x: 0.0, y: 25.0}\n"
PREFLIGHT_WALL_MAX_S = 60.0
"""Half the run's --position-timeout (120 s): the preflight must not wait for a health bit that never comes."""


@pytest.mark.timeout(300)
def test_a_boat_with_arming_checks_off_flies_a_mission(tmp_path, capsys):
    require_sitl()
    before = my_children()
    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    run = fly_on_sitl(tmp_path, mission, sitl_params={"ARMING_CHECK": 0})
    report(capsys, "one buoy, ARMING_CHECK 0", run)
    assert run.code == 0, run.diagnosis()
    texts = run.events
    inspected = next((i for i, t in enumerate(texts) if t.startswith("buoy B1 inspected")), None)
    assert inspected is not None and "home reached" in texts[inspected:], run.diagnosis()
    record = next(e["preflight"] for e in run.log if "preflight" in e)
    armable = next(c for c in record["checks"] if c["id"] == "position.armable")
    assert armable["level"] == "unknown" and "ARMING_CHECK 0" in armable["reason"], armable
    assert "arming itself is the test" in armable["reason"]
    assert not [c["id"] for c in record["checks"] if c["level"] == "fail"], record
    assert record["wall_s"] < PREFLIGHT_WALL_MAX_S, record["wall_s"]
    with capsys.disabled():
        print(f"[sitl] ARMING_CHECK 0: preflight {record['wall_s']:.1f} s wall, position.armable {armable['level']}",
              flush=True)
    assert "preflight warning (unknown): position.armable" in (tmp_path / "runtime.log").read_text()
    assert_no_leftovers(before, run)
