"""Missions flown by ``usv-runtime`` on ArduRover SITL, judged by the world simulator's truth.

Each test starts its own SITL (a free instance, ``sitl_support.SITL_SPEEDUP``), ``usv-sim-world``
on SERIAL1 (5762 + 10·I) with ``--record`` and the runtime on SERIAL0 (the link-cut test: on a
UDP SERIAL2 through a fault proxy), with the bare command: no steering flags, no vehicle
profile — the runtime identifies the boat's steering in flight. Skipped, with the
reason, when no ArduRover SITL is found (``ARDUROVER_SITL`` / ``ARDUROVER_DEFAULTS``).

Each test's timeout is set with room for a loaded CI machine.
"""

from __future__ import annotations

import json
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from runtime import constants as C
from runtime.embedded import free_port
from sitl.fault_proxy import FaultProxy
from sitl_support import ROOT, assert_no_leftovers, fly_on_sitl, my_children, report, require_sitl

pytestmark = pytest.mark.sitl

ONE_BUOY = "buoys:\n  - id: B1\n    position: {x: 0.0, y: 25.0}\n"


@pytest.fixture
def children_before():
    require_sitl()
    return my_children()


def _assert_completed(run, buoy_ids):
    texts = run.events
    assert run.code == 0, run.diagnosis()
    inspected = [next((i for i, t in enumerate(texts) if t.startswith(f"buoy {b} inspected")), None) for b in buoy_ids]
    assert None not in inspected, (dict(zip(buoy_ids, inspected)), run.diagnosis())
    assert inspected == sorted(inspected), "buoys inspected out of order"
    assert "home reached" in texts and texts.index("home reached") > inspected[-1], run.diagnosis()


@pytest.mark.timeout(300)
def test_runtime_flies_one_buoy_on_ardurover_sitl(tmp_path, capsys, children_before):
    """One buoy 25 m north; ~25 s wall."""
    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    run = fly_on_sitl(tmp_path, mission)
    _assert_completed(run, ["B1"])
    report(capsys, "one buoy", run)
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


@pytest.mark.timeout(420)
def test_example_mission_with_both_encounters_on_sitl(tmp_path, capsys, children_before):
    """examples/buoys.yaml with the head-on and right-crossing vessels of
    examples/scenario_multi_buoy.yaml; ~60 s wall."""
    run = fly_on_sitl(tmp_path, ROOT / "examples" / "buoys.yaml", ROOT / "examples" / "scenario_multi_buoy.yaml",
                      wall_timeout_s=360)
    _assert_completed(run, ["B1", "B2"])
    xt = report(capsys, "examples/buoys.yaml + scenario_multi_buoy.yaml", run)
    obstacles, buoys = run.closest()
    assert set(obstacles) == {"O1", "O2"} and all(v is not None for v in obstacles.values()), \
        f"an encounter never spawned: {obstacles}"
    assert run.contacts() == [], (obstacles, buoys)
    assert min(buoys.values()) >= C.SAFETY_RADIUS_M and min(obstacles.values()) >= C.SAFETY_RADIUS_M
    assert any("-> avoid" in t for t in run.events), "the encounters never engaged the avoidance module"
    assert xt["rms_m"] is not None, "no steady orbit flown"
    assert_no_leftovers(children_before, run)


@pytest.mark.timeout(300)
def test_counter_clockwise_buoy_on_sitl(tmp_path, capsys, children_before):
    """``direction: ccw``: flown counter-clockwise by the runtime's count and by the truth; ~30 s wall."""
    mission = tmp_path / "ccw.yaml"
    mission.write_text(ONE_BUOY.replace("}\n", "}\n    direction: ccw\n"))
    run = fly_on_sitl(tmp_path, mission)
    _assert_completed(run, ["B1"])
    report(capsys, "ccw buoy", run)
    inspected = next(t for t in run.events if t.startswith("buoy B1 inspected"))
    assert inspected.endswith(", ccw)"), inspected       # no "warning: ccw was requested"
    swept = run.swept_rad("B1", within_m=5.0 + 2.0)
    assert swept >= 0.9 * 2 * math.pi, f"the true track swept {swept:+.2f} rad round B1 (ccw is +)"
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)


class VehicleClockCut(FaultProxy):
    """The fault proxy cutting the link (both ways) for ``cut_s`` of the *vehicle's* clock, read
    from the autopilot's own packets (time_boot_ms), from when :meth:`start_cut` is called."""

    def __init__(self, listen, forward, cut_s: float):
        super().__init__(listen, forward)
        self.cut_s, self.vehicle_s, self.cut_from = cut_s, None, None
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True

    def _admit(self, data: bytes, direction: str) -> None:
        if direction == "to_runtime":
            try:
                for msg in self._parser.parse_buffer(data) or ():
                    if hasattr(msg, "time_boot_ms"):
                        self.vehicle_s = max(self.vehicle_s or 0.0, msg.time_boot_ms / 1000.0)
            except Exception:
                pass
        super()._admit(data, direction)

    def start_cut(self) -> None:
        self.cut_from = self.vehicle_s

    def is_cut(self, t=None) -> bool:
        return (self.cut_from is not None and self.vehicle_s is not None
                and self.cut_from <= self.vehicle_s < self.cut_from + self.cut_s)


@pytest.mark.timeout(300)
def test_link_cut_mid_orbit_on_sitl(tmp_path, capsys, children_before):
    """A 5 s (vehicle clock) cut of the runtime's link, both ways, half way round the orbit: the
    runtime waits, recovers and completes the mission. SITL speaks UDP on SERIAL2
    (``--serial2 udpclient:``) to an in-process :class:`sitl.fault_proxy.FaultProxy`; ~30 s wall."""
    p_proxy, p_runtime = free_port(), free_port()
    proxy = VehicleClockCut(("127.0.0.1", p_proxy), ("127.0.0.1", p_runtime), cut_s=5.0).start()
    seen = {"offset": 0, "cut_tick": None}

    def cut_mid_orbit(log_path):
        if seen["cut_tick"] is not None or not log_path.exists():
            return
        with open(log_path) as f:
            f.seek(seen["offset"])
            lines = f.readlines()
        if lines and not lines[-1].endswith("\n"):
            lines.pop()
        seen["offset"] += sum(len(ln.encode()) for ln in lines)
        for line in lines:
            tick = json.loads(line)
            if tick.get("phase") == "circle" and abs(tick.get("theta_total") or 0.0) >= math.pi:
                proxy.start_cut()
                seen["cut_tick"] = tick
                return

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, runtime_args=("--override-timeout", "1"), during=cut_mid_orbit,
                          link=(f"udpin:127.0.0.1:{p_runtime}", {2: f"udpclient:127.0.0.1:{p_proxy}"}))
    finally:
        proxy.close()
    assert seen["cut_tick"] is not None, "the orbit never got half way round: no cut\n" + run.diagnosis()
    _assert_completed(run, ["B1"])
    report(capsys, f"5 s link cut at θ_total {seen['cut_tick']['theta_total']:+.2f} rad", run)
    assert proxy.stats["to_runtime"]["cut"] > 0 and proxy.stats["to_vehicle"]["cut"] > 0, proxy.summary()
    assert proxy.vehicle_s >= proxy.cut_from + proxy.cut_s, "the cut never ended"
    texts = run.events
    lost = next((i for i, t in enumerate(texts) if t.startswith("vehicle link lost")), None)
    back = next((i for i, t in enumerate(texts) if t.startswith("vehicle link back")), None)
    assert lost is not None and back is not None and lost < back, run.diagnosis()
    assert back < texts.index(next(t for t in texts if t.startswith("buoy B1 inspected"))), \
        "the cut came after the orbit was complete"
    assert run.contacts() == [], run.closest()
    assert_no_leftovers(children_before, run)

