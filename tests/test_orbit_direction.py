"""A buoy that asks for the sense the circle policy does not prefer, flown whole in one
process (sitl/closed_loop.py, shipped policies, our default hull): with the policy's own sense
known from its evaluation in the manifest the buoy starts mirrored; without it the unit mirrors
the policy's world when the orbit is not held, and remembers the preference for later buoys."""

import copy
import json
import math

import numpy as np
import pytest

from runtime.decide import MissionPlan
from sitl_support import largest_sweep_rad


@pytest.fixture(scope="module")
def policies():
    from runtime.policy import load_policies
    return load_policies()


@pytest.fixture(scope="module")
def policies_sense_unknown(policies):
    """The shipped policies, as if the manifest had no evaluation of the circle policy."""
    circle = copy.copy(policies["circle"])
    circle.orbit_sense = None
    return {**policies, "circle": circle}


def test_the_shipped_circle_policys_own_sense_is_read_from_its_evaluation(policies):
    from runtime.policy import default_models_dir
    manifest = json.loads((default_models_dir() / "manifest.json").read_text())
    ppo = [r for r in manifest["modules"]["circle"]["evaluation"]["results"] if r["controller"] == "ppo"]
    shares = [r["metrics"]["ccw_fraction_of_successes"] for r in ppo if "ccw_fraction_of_successes" in r["metrics"]]
    assert shares and max(shares) <= 0.1                # the evaluation: clockwise in >= 90 % of successes
    assert policies["circle"].orbit_sense == "cw"


@pytest.mark.slow
def test_a_ccw_buoy_starts_mirrored_when_the_policys_sense_is_known_and_costs_no_extra_lap(policies):
    from sitl.closed_loop import fly

    times = {}
    for sense in ("cw", "ccw"):
        plan = MissionPlan.of([(0.0, 25.0)], (0.0, 0.0), directions=[sense])
        f = fly(plan, policies, identify_steering=True, max_time_s=300.0)
        events = [e for _, e in f.events]
        assert f.completed, events[-5:]
        assert any(e.startswith("buoy B1 inspected") and e.endswith(f", {sense})") for e in events)
        assert not any("mirrored" in e or "re-approach" in e or "warning" in e for e in events), events
        assert min(f.closest_buoy_m.values()) >= 1.0
        times[sense] = f.mission_time_s
    # mirror symmetry of the default hull: the ccw mission takes the cw mission's time, within 10 %
    assert abs(times["ccw"] - times["cw"]) <= 0.1 * times["cw"], times


@pytest.mark.slow
def test_a_ccw_buoy_is_mirrored_when_not_held_and_inspected_counter_clockwise(policies_sense_unknown):
    from sitl.closed_loop import fly

    plan = MissionPlan.of([(0.0, 25.0)], (0.0, 0.0), directions=["ccw"])
    f = fly(plan, policies_sense_unknown, identify_steering=True, max_time_s=300.0)
    events = [e for _, e in f.events]
    assert f.completed and f.mission_time_s < 150.0, events[-5:]
    assert any("not held ccw: circle policy mirrored" in e or "the wrong way: circle policy mirrored" in e
               for e in events)
    assert any(e.startswith("buoy B1 inspected") and e.endswith(", ccw)") for e in events)
    assert largest_sweep_rad([(x, y) for _t, x, y, _m in f.track], (0.0, 25.0), 5.0 + 1.5) >= 0.95 * 2 * math.pi
    assert min(f.closest_buoy_m.values()) >= 1.0


@pytest.mark.slow
def test_the_sense_flown_on_an_either_buoy_is_remembered_for_a_later_ccw_buoy(policies_sense_unknown):
    from sitl.closed_loop import fly

    plan = MissionPlan.of([(0.0, 25.0), (30.0, 45.0)], (0.0, 0.0), directions=["either", "ccw"])
    f = fly(plan, policies_sense_unknown, identify_steering=True, max_time_s=400.0)
    events = [e for _, e in f.events]
    first = next(e for e in events if e.startswith("buoy B1 inspected"))
    assert f.completed and first.endswith(", cw)")          # the policy's own sense
    assert any(e.startswith("buoy B2 inspected") and e.endswith(", ccw)") for e in events)
    # B2 starts mirrored: no wrong-way lap and no re-approach are needed there
    after_b1 = events[events.index(first) + 1:]
    assert not any("mirrored" in e or "re-approach" in e for e in after_b1), after_b1
    assert np.isfinite(f.mission_time_s)
