"""A mission flown on ArduRover SITL through a real MAVLink router, with a second ground station.

The companion-computer set-up of docs/companion-computer.md: SITL's SERIAL2 (a UDP client, as
a serial port on a boat) feeds MAVProxy (system 255, its own HEARTBEAT; ``--streamrate=-1``), which sends the vehicle's traffic to two UDP outputs: the runtime's and a second
ground station's (:class:`sitl_support.SecondGcs`, system 255 component 190 as QGroundControl:
HEARTBEAT at 1 Hz, PARAM_REQUEST_LIST, stream and message-interval requests, COMMAND_LONGs that
leave the mode alone). Two more tests pin down what ArduPilot does behind such a router: its
GCS failsafe and its shared stream rates. Skipped, with the reason, without ArduRover SITL or
MAVProxy.
"""

from __future__ import annotations

import time

import pytest

import sitl_support
from runtime.embedded import free_port
from sitl_support import (SecondGcs, assert_no_leftovers, fly_on_sitl, leftovers, my_children, report,
                          require_mavproxy, require_sitl, start_router, stop_router)

pytestmark = pytest.mark.sitl

ONE_BUOY = "buoys:\n  - id: B1\n    position: {x: 0.0, y: 25.0}\n"
MANUAL, HOLD, INITIALISING = 0, 4, 16
MAV_RESULT_ACCEPTED = 0
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ROUTER_SPEEDUP = 2.0


@pytest.fixture
def children_before():
    require_sitl()
    require_mavproxy()
    return my_children()


@pytest.mark.timeout(210)
def test_mission_through_mavproxy_with_a_second_gcs(tmp_path, capsys, children_before, monkeypatch):
    """One buoy through MAVProxy (``--streamrate=-1``), a second GCS asking for every parameter
    again and again while the runtime reads its own: exit 0, no contact, the RC ranges the vehicle
    reports, no mode the runtime did not ask for, no bad data, its 25 Hz position kept; SITL at
    2x, ~60 s wall (~30 s of it the runtime's preflight)."""
    # every wall millisecond MAVProxy (Python, on a shared CI machine) holds a packet is SITL_SPEEDUP
    # vehicle milliseconds: at 5x the mission failed in 3 of 6 runs (the buoy tracked as a moving
    # vessel), the same mission on a direct link did not
    monkeypatch.setattr(sitl_support, "SITL_SPEEDUP", ROUTER_SPEEDUP)
    p_router_in = free_port()
    # --streamrate=-1: MAVProxy's default (REQUEST_DATA_STREAM, all streams at 4 Hz, every 15 s)
    # would bring the runtime's 25 Hz position and attitude down to 4 Hz (docs/companion-computer.md)
    router = start_router(f"udpin:127.0.0.1:{p_router_in}", 2, tmp_path, streamrate=-1)
    gcs = SecondGcs(router.outputs[1]).start()
    flood = {"requested_at": None, "last_wall": 0.0}

    def lists_while_runtime_starts(log_path):
        """PARAM_REQUEST_LIST every 3 s from the runtime's start (its preflight too) to MANUAL
        confirmed: PARAM_VALUE floods all the while it reads RCn_MIN/TRIM/MAX."""
        router.check_alive()
        text = log_path.read_text() if log_path.exists() else ""
        if gcs.vehicle is None or "MANUAL confirmed" in text:
            return
        if time.monotonic() - flood["last_wall"] >= 3.0:
            gcs.request_params()
            flood["last_wall"] = time.monotonic()
            if flood["requested_at"] is None:
                flood["requested_at"] = gcs.boot_s

    mission = tmp_path / "one.yaml"
    mission.write_text(ONE_BUOY)
    try:
        run = fly_on_sitl(tmp_path, mission, during=lists_while_runtime_starts, wall_timeout_s=150,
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
    assert flood["requested_at"] is not None, "no parameter list requested while the runtime started"
    flood_s = [b for b in gcs.param_times if b is not None and b >= flood["requested_at"]]

    # the runtime read the RC ranges the vehicle reports (as the second GCS received them)
    for ch in (1, 3):
        want = tuple(int(round(gcs.params[f"RC{ch}_{k}"])) for k in ("MIN", "TRIM", "MAX"))
        assert f"RC{ch} range {want} µs from the vehicle" in texts, [t for t in texts if "range" in t]
    rc_read_s = [e["t"] for e in run.log if str(e.get("event", "")).startswith("RC1 range")]
    assert len(rc_read_s) == 1 and flood_s and flood_s[0] <= rc_read_s[0] <= flood_s[-1], \
        ("the RC ranges were not read during the flood", rc_read_s, flood_s[:1], flood_s[-1:])
    # the vehicle's mode changed only as the runtime asked: MANUAL to fly, HOLD at the end
    assert [m for _b, m in gcs.modes if m != INITIALISING] == [MANUAL, HOLD], gcs.modes
    assert not [t for t in texts if "did not enter" in t or "did not confirm" in t], texts
    summary = next(e for e in run.log if "exit_code" in e)
    figures = summary["mavlink"]
    assert figures["bad_data"] == 0, figures
    # MAVProxy forwards the vehicle's line to every output and an output's traffic only to the
    # vehicle: nothing from a 255 (the runtime, MAVProxy, this GCS) reached an output. (ArduPilot
    # itself routes the world simulator's packets, system 254 on SERIAL1, out of SERIAL2.)
    assert 1 in {s for s, _c in gcs.sources} and 255 not in {s for s, _c in gcs.sources}, gcs.sources
    # the runtime's SET_MESSAGE_INTERVAL (25 Hz) still holds on the shared channel at the end
    position_hz = gcs.rate_hz("GLOBAL_POSITION_INT")
    assert position_hz >= 20.0, f"GLOBAL_POSITION_INT at {position_hz:.1f} Hz through the router"

    report(capsys, "one buoy through MAVProxy + a second GCS", run)
    with capsys.disabled():
        print(f"[sitl]   router: {' '.join(router.command[1:])}\n"
              f"[sitl]   second GCS: sent {gcs.sent}, heard {gcs.sources}, {len(gcs.params)} of {gcs.param_count} parameters, acks {gcs.acks}; "
              f"{gcs.sent['PARAM_REQUEST_LIST'] - 1} more lists: {len(flood_s)} PARAM_VALUE at {flood_s[0]:.1f}–{flood_s[-1]:.1f} s vehicle, RC ranges read at "
              f"{', '.join(f'{t:.1f}' for t in rc_read_s)} s; GLOBAL_POSITION_INT "
              f"{position_hz:.1f} Hz at the end; other_systems_ignored "
              f"{figures['other_systems_ignored']}, bad_data {figures['bad_data']}", flush=True)
    assert not leftovers(pids=(router.proc.pid,)), "MAVProxy left running"
    assert_no_leftovers(children_before, run)


def _cut_after_arming(tmp_path, params: dict, own_system: int, router_heartbeat_hz: float | None,
                      after_cut_s: float = 15.0) -> tuple[float, SecondGcs]:
    """SITL (``params``) behind MAVProxy; a runtime stand-in (pymavlink, system ``own_system``)
    on one output sends HEARTBEAT and neutral RC overrides, MANUAL and arming, then falls
    silent (its link cut) for ``after_cut_s`` of the vehicle clock; a second GCS (255) on the
    other watches. Returns (vehicle clock at the cut, the second GCS)."""
    from pymavlink import mavutil

    from sitl.ardurover import ArduRoverSitl

    mav = mavutil.mavlink
    with ArduRoverSitl(speedup=5.0, workdir=tmp_path / "sitl", params=params) as sitl:
        router = start_router(sitl.serial0, 2, tmp_path, heartbeat_hz=router_heartbeat_hz, streamrate=-1)
        own = mavutil.mavlink_connection(f"udpin:127.0.0.1:{router.outputs[0]}", source_system=own_system,
                                         source_component=190)
        gcs = SecondGcs(router.outputs[1]).start()
        try:
            gcs.wait_vehicle(30.0)
            cut_at, last_rc, last_hb, deadline = None, 0.0, 0.0, time.monotonic() + 90.0
            while time.monotonic() < deadline:
                router.check_alive()
                now = time.monotonic()
                if cut_at is None and own.clients and now - last_rc >= 0.1:
                    own.mav.rc_channels_override_send(1, 1, 1500, 65535, 1500, *[65535] * 5)
                    last_rc = now
                    if now - last_hb >= 1.0:
                        own.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
                        own.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, MANUAL, 0, 0, 0, 0, 0)
                        own.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                        last_hb = now
                msg = own.recv_match(type="HEARTBEAT", blocking=True, timeout=0.02)
                if cut_at is None and msg is not None and msg.get_srcSystem() == 1 and msg.custom_mode == MANUAL \
                        and msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and gcs.boot_s is not None:
                    cut_at = gcs.boot_s      # from here on the stand-in sends nothing
                if cut_at is not None and gcs.boot_s - cut_at >= after_cut_s:
                    break
            assert cut_at is not None, f"never armed in MANUAL; vehicle said {gcs.texts[-5:]}"
        finally:
            gcs.close()
            own.close()
            stop_router(router)
    return cut_at, gcs


@pytest.mark.timeout(240)
def test_gcs_failsafe_through_a_router_counts_every_heartbeat_from_mygcs(tmp_path, capsys, children_before):
    """ArduPilot's GCS failsafe (FS_GCS_ENABLE 1, FS_ACTION 2: HOLD) watches HEARTBEAT and RC
    overrides from any system MAV_GCS_SYSID names, on any link: with the runtime, MAVProxy and
    the second GCS all system 255, cutting the runtime's output never trips it; with the
    runtime on a system id of its own (250) and MAV_GCS_SYSID 250, the same cut puts the vehicle
    in HOLD after FS_GCS_TIMEOUT + FS_TIMEOUT (5 + 1.5 s); ~40 s wall."""
    fs = {"FS_GCS_ENABLE": 1, "FS_ACTION": 2, "RC_OVERRIDE_TIME": 1}
    shared_at, shared = _cut_after_arming(tmp_path / "shared-255", {**fs, "MAV_GCS_SYSID": 255}, 255, None)
    assert [m for _b, m in shared.modes if m != INITIALISING] == [MANUAL], (shared.modes, shared.texts[-5:])

    own_at, own = _cut_after_arming(tmp_path / "own-250", {**fs, "MAV_GCS_SYSID": 250}, 250, None)
    hold = [b for b, m in own.modes if m == HOLD]
    assert hold, f"no HOLD within 15 s of the cut: {own.modes}; vehicle said {own.texts[-5:]}"
    timeout_s = own.params["FS_GCS_TIMEOUT"] + own.params["FS_TIMEOUT"]
    assert timeout_s - 0.5 <= hold[0] - own_at <= timeout_s + 1.5, (hold[0] - own_at, timeout_s)
    with capsys.disabled():
        print(f"\n[sitl] GCS failsafe through MAVProxy: runtime 255 (= MAVProxy, second GCS): no failsafe in "
              f"{shared.boot_s - shared_at:.1f} s of cut; runtime 250 = MAV_GCS_SYSID: HOLD {hold[0] - own_at:.1f} s "
              f"after the cut (FS_GCS_TIMEOUT + FS_TIMEOUT {timeout_s:g} s), vehicle said "
              f"{[t for t in own.texts if 'ailsafe' in t]}", flush=True)
    assert_no_leftovers(children_before)


@pytest.mark.timeout(180)
def test_mavproxy_stream_requests_reset_the_runtimes_rates_unless_mav_options_4(tmp_path, capsys, children_before):
    """ArduPilot keeps one set of message rates per serial port: MAVProxy's default stream
    requests (all streams at 4 Hz, every 15 s) bring a 25 Hz SET_MESSAGE_INTERVAL of
    GLOBAL_POSITION_INT down to 4 Hz for every program on the router; with MAV1_OPTIONS 4
    (ignore REQUEST_DATA_STREAM on SERIAL0) the 25 Hz stays; ~45 s wall."""
    from pymavlink import mavutil

    from sitl.ardurover import ArduRoverSitl

    mav = mavutil.mavlink
    with ArduRoverSitl(speedup=5.0, workdir=tmp_path / "sitl") as sitl:
        router = start_router(sitl.serial0, 2, tmp_path)      # MAVProxy's defaults: --streamrate=4
        asker = mavutil.mavlink_connection(f"udpin:127.0.0.1:{router.outputs[0]}", source_system=255,
                                           source_component=190)
        gcs = SecondGcs(router.outputs[1], streams={}, intervals={}).start()
        rates = {}
        try:
            gcs.wait_vehicle(30.0)
            for phase in ("default", "MAV1_OPTIONS 4"):
                if phase != "default":
                    asker.mav.param_set_send(1, 1, b"MAV1_OPTIONS", 4, mav.MAV_PARAM_TYPE_INT16)
                t_end, last = time.monotonic() + 19.0, -1e9     # MAVProxy asks again within 15 s
                while time.monotonic() < t_end:
                    router.check_alive()
                    if asker.clients and time.monotonic() - last >= 1.0:   # as the runtime: 25 Hz
                        asker.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                        if last < 0:
                            asker.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 40000, 0, 0, 0, 0, 0)
                        last = time.monotonic()
                    asker.recv_match(blocking=True, timeout=0.05)
                rates[phase] = gcs.rate_hz("GLOBAL_POSITION_INT", last_s=10.0)
        finally:
            gcs.close()
            asker.close()
            stop_router(router)
    with capsys.disabled():
        print("\n[sitl] GLOBAL_POSITION_INT asked at 25 Hz through MAVProxy --streamrate=4: "
              + ", ".join(f"{k} {v:.1f} Hz" for k, v in rates.items()), flush=True)
    assert 3.0 <= rates["default"] <= 5.0, rates
    assert rates["MAV1_OPTIONS 4"] >= 22.0, rates
    assert_no_leftovers(children_before)
