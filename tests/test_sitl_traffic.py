"""Traffic with behaviour on ArduRover SITL: cases of the scenario library (examples/scenarios/)
flown by the bare ``usv-runtime`` command, avoidance on radar target tracks, judged by the
world simulator's truth. Skipped, with the reason, when no ArduRover SITL is found."""

from __future__ import annotations

import pytest

from sitl_support import ROOT, assert_no_leftovers, fly_on_sitl, my_children, report, require_sitl

pytestmark = pytest.mark.sitl

SCENARIOS = ROOT / "examples" / "scenarios"


@pytest.fixture
def children_before():
    require_sitl()
    return my_children()


@pytest.mark.timeout(420)
def test_a_port_side_crossing_vessel_that_gives_way_is_stood_on_for(tmp_path, capsys, children_before):
    """Left crossing, the vessel gives way as rule 15 asks: the boat stands on (rule 17(a)): it
    starts no avoidance but for the crossing vessel as a stand-on one; no contact; the mission
    completes. (Turn directions are judged by ``bench/bench_sitl_encounters.py``.)"""
    run = fly_on_sitl(tmp_path, SCENARIOS / "missions" / "one_buoy.yaml", SCENARIOS / "left_crossing_give_way.yaml")
    report(capsys, "left crossing, vessel gives way", run)
    assert run.code == 0, run.diagnosis()
    assert "home reached" in run.events
    assert run.contacts() == [], run.closest()
    gave_way = [e for e in run.record.get("events", []) if "give_way" in str(e) or "gives way" in str(e)]
    assert gave_way, run.record.get("events")
    # the boat never started avoidance for it as a give-way vessel would (it is the stand-on one)
    assert not any(e.startswith("avoiding") and "crossing port" not in e for e in run.events), run.events
    assert_no_leftovers(children_before, run)


@pytest.mark.timeout(420)
def test_a_head_on_vessel_met_while_leaving_an_inspected_buoy_is_avoided_by_its_track(tmp_path, capsys,
                                                                                     children_before):
    """The vessel meets the boat as it leaves B1: avoidance starts on its track, whatever the
    nearer buoy; no contact with the vessel or either buoy; the mission completes."""
    run = fly_on_sitl(tmp_path, SCENARIOS / "missions" / "two_buoys.yaml", SCENARIOS / "head_on_leaving_buoy.yaml")
    report(capsys, "head-on vessel leaving a buoy", run)
    assert run.code == 0, run.diagnosis()
    assert run.contacts() == [], run.closest()
    assert any(e.startswith("avoiding T") for e in run.events), run.events
    assert_no_leftovers(children_before, run)
