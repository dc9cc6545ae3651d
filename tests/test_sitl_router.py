"""A mission flown on ArduRover SITL through a real MAVLink router, with a second ground station.

The companion-computer set-up of docs/companion-computer.md: SITL's SERIAL2 (a UDP client, as
a serial port on a boat) feeds MAVProxy (system 255, its own HEARTBEAT and stream-rate
requests), which sends the vehicle's traffic to two UDP outputs: the runtime's and a second
ground station's (:class:`sitl_support.SecondGcs`, system 255 component 190 as QGroundControl:
HEARTBEAT at 1 Hz, PARAM_REQUEST_LIST, stream and message-interval requests, COMMAND_LONGs that
leave the mode alone). Skipped, with the reason, without ArduRover SITL or MAVProxy.
"""

from __future__ import annotations

import pytest

from runtime.embedded import free_port
from sitl_support import (SecondGcs, assert_no_leftovers, fly_on_sitl, leftovers, my_children, report,
                          require_mavproxy, require_sitl, start_router, stop_router)

pytestmark = pytest.mark.sitl

ONE_BUOY = "buoys:\n  - id: B1\n    position: {x: 0.0, y: 25.0}\n"
MANUAL, HOLD, INITIALISING = 0, 4, 16
MAV_RESULT_ACCEPTED = 0
MAV_CMD_SET_MESSAGE_INTERVAL = 511


@pytest.fixture
def children_before():
    require_sitl()
    require_mavproxy()
    return my_children()


@pytest.mark.timeout(210)
def test_mission_through_mavproxy_with_a_second_gcs(tmp_path, capsys, children_before):
    """One buoy through MAVProxy, a second GCS asking for every parameter again as the runtime
    starts reading its own: exit 0, no contact, the RC ranges the vehicle reports, no mode the
    runtime did not ask for, no bad data; ~35 s wall."""
    p_router_in = free_port()
    # --streamrate=-1: MAVProxy's default (REQUEST_DATA_STREAM, all streams at 4 Hz, every 15 s)
    # would bring the runtime's 25 Hz position and attitude down to 4 Hz (docs/companion-computer.md)
    router = start_router(f"udpin:127.0.0.1:{p_router_in}", 2, tmp_path, streamrate=-1)
    gcs = SecondGcs(router.outputs[1]).start()
    flood = {"requested_at": None}

    def second_list_when_runtime_starts(log_path):
        router.check_alive()
        if flood["requested_at"] is None and gcs.vehicle is not None and log_path.exists() \
                and "mission_start" in log_path.read_text():
            gcs.request_params()     # the PARAM_VALUE flood while the runtime reads RCn_MIN/TRIM/MAX
            flood["requested_at"] = gcs.boot_s

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, during=second_list_when_runtime_starts, wall_timeout_s=150,
                          link=(f"udpin:127.0.0.1:{router.outputs[0]}", {2: f"udpclient:127.0.0.1:{p_router_in}"}))
    finally:
        gcs.close()
        stop_router(router)
    texts = run.events
    assert run.code == 0, run.diagnosis()
    inspected = next((i for i, t in enumerate(texts) if t.startswith("buoy B1 inspected")), None)
    assert inspected is not None and "home reached" in texts[inspected:], run.diagnosis()
    assert run.contacts() == [], run.closest()

    # the second GCS was really there: heard the vehicle, got every parameter, its commands answered
    assert gcs.vehicle == (1, 1) and gcs.sent["HEARTBEAT"] >= 10, gcs.sent
    assert gcs.param_count and len(gcs.params) == gcs.param_count, (len(gcs.params), gcs.param_count)
    assert gcs.acks.get(MAV_CMD_SET_MESSAGE_INTERVAL) == MAV_RESULT_ACCEPTED, gcs.acks
    assert gcs.counts.get("AUTOPILOT_VERSION"), (gcs.acks, gcs.sent)
    assert flood["requested_at"] is not None, "the runtime's log never showed its mission start"
    flood_s = [b for b in gcs.param_times if b is not None and b >= flood["requested_at"]]
    # (UDP under load drops some of it; a GCS asks for the missing ones by index)
    assert len(flood_s) >= gcs.param_count // 2, f"the second list hardly came: {len(flood_s)} PARAM_VALUE"

    # the runtime read the RC ranges the vehicle reports (as the second GCS received them)
    for ch in (1, 3):
        want = tuple(int(round(gcs.params[f"RC{ch}_{k}"])) for k in ("MIN", "TRIM", "MAX"))
        assert f"RC{ch} range {want} µs from the vehicle" in texts, [t for t in texts if "range" in t]
    rc_read_s = [e["t"] for e in run.log if str(e.get("event", "")).startswith("RC1 range")]
    # the vehicle's mode changed only as the runtime asked: MANUAL to fly, HOLD at the end
    assert [m for _b, m in gcs.modes if m != INITIALISING] == [MANUAL, HOLD], gcs.modes
    assert not [t for t in texts if "did not enter" in t or "did not confirm" in t], texts
    summary = next(e for e in run.log if "exit_code" in e)
    figures = summary["mavlink"]
    assert figures["bad_data"] == 0, figures
    # MAVProxy forwards the vehicle's traffic to every output and an output's only to the vehicle:
    # what reached the second GCS (and so the runtime, on an output alike) all came from system 1
    assert {s for s, _c in gcs.sources} == {1}, gcs.sources
    # the runtime's SET_MESSAGE_INTERVAL (25 Hz) still holds on the shared channel at the end
    position_hz = gcs.rate_hz("GLOBAL_POSITION_INT")
    assert position_hz >= 20.0, f"GLOBAL_POSITION_INT at {position_hz:.1f} Hz through the router"

    report(capsys, "one buoy through MAVProxy + a second GCS", run)
    with capsys.disabled():
        print(f"[sitl]   router: {' '.join(router.command[1:])}\n"
              f"[sitl]   second GCS: sent {gcs.sent}, heard {gcs.sources}, {len(gcs.params)} of {gcs.param_count} parameters, acks {gcs.acks}; "
              f"second list {len(flood_s)} PARAM_VALUE at {flood_s[0]:.1f}–{flood_s[-1]:.1f} s vehicle, RC ranges read at "
              f"{', '.join(f'{t:.1f}' for t in rc_read_s)} s; GLOBAL_POSITION_INT "
              f"{position_hz:.1f} Hz at the end; other_systems_ignored "
              f"{figures['other_systems_ignored']}, bad_data {figures['bad_data']}", flush=True)
    assert not leftovers(pids=(router.proc.pid,)), "MAVProxy left running"
    assert_no_leftovers(children_before, run)
