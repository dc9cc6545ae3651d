"""The world simulator: the pure core by hand, then the shell over real MAVLink and Zenoh sockets."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from runtime.conventions import enu_to_geodetic
from runtime.laserscan import decode_laserscan
from runtime.radar_input import open_session, to_jsonable
from sitl.scenario import parse_scenario
from sitl.world_sim import EXIT_BAD_INPUT, EXIT_VEHICLE, OwnPose, World, main

MAV = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]
NORTH, EAST = math.pi / 2, 0.0


def world(*obstacles, buoys=(), start=0.0, **top):
    data = {"obstacles": list(obstacles), **top}
    if buoys:
        data["buoys"] = [{"id": f"B{i + 1}", "position": {"x": x, "y": y}} for i, (x, y) in enumerate(buoys)]
    return World(parse_scenario(data, "test.yaml").resolve(), start_time_s=start)


def head_on(**over):
    item = {"id": "O1", "encounter": "head_on", "trigger": {"x": 0.0, "y": 20.0, "radius_m": 2.0},
            "distance_m": 10.5, "speed_mps": 1.0}
    item.update(over)
    return item


# ============================================================================ the core
def test_constant_velocity_obstacle_where_hand_computation_puts_it():
    w = world({"id": "C1", "start": {"x": 10.0, "y": 0.0}, "course_deg": 270.0, "speed_mps": 1.0}, start=5.0)
    own = OwnPose(0.0, 0.0, EAST)
    w.advance(5.0, own)
    np.testing.assert_allclose(w.obstacle("C1").xy, [10.0, 0.0], atol=1e-12)
    w.advance(8.0, own)                                   # 3 s west at 1 m/s
    np.testing.assert_allclose(w.obstacle("C1").xy, [7.0, 0.0], atol=1e-12)
    ranges = w.scan(own)
    assert ranges[0] == pytest.approx(7.0 - 0.75)          # dead ahead (bow east), surface distance
    assert ranges[180] == pytest.approx(10.0)              # nothing astern: range_max


def test_constant_obstacle_course_is_compass():
    w = world({"id": "C1", "start": {"x": 0.0, "y": 0.0}, "course_deg": 45.0, "speed_mps": math.sqrt(2)})
    w.advance(2.0, OwnPose(50.0, 50.0, NORTH))
    np.testing.assert_allclose(w.obstacle("C1").xy, [2.0, 2.0], atol=1e-12)   # north-east


def test_trigger_fires_once_and_spawns_on_the_hand_computed_collision_course():
    w = world(head_on())
    assert w.advance(0.0, OwnPose(0.0, 10.0, NORTH, 0.0, 2.0)) == []
    assert not w.obstacle("O1").active
    assert w.advance(1.0, OwnPose(0.0, 17.5, NORTH, 0.0, 2.0)) == []     # 2.5 m from the trigger: outside
    events = w.advance(2.0, OwnPose(0.0, 20.0, NORTH, 0.0, 2.0))
    assert [e.kind for e in events] == ["trigger"]
    o = w.obstacle("O1")
    np.testing.assert_allclose(o.xy, [0.0, 30.5], atol=1e-9)             # 10.5 m dead ahead
    np.testing.assert_allclose(o.v, [0.0, -1.0], atol=1e-12)             # heading south at 1 m/s
    assert w.advance(3.0, OwnPose(0.0, 21.0, NORTH, 0.0, 2.0)) == []     # still inside: no second firing
    np.testing.assert_allclose(o.xy, [0.0, 29.5], atol=1e-9)
    w.advance(4.0, OwnPose(0.0, 40.0, NORTH, 0.0, 2.0))
    w.advance(5.0, OwnPose(0.0, 20.0, NORTH, 0.0, 2.0))                  # back inside: never again
    assert [e.kind for e in w.events].count("trigger") == 1
    rec = w.record()["obstacles"][0]
    assert rec["trigger"]["fired_at_s"] == 2.0 and rec["trigger"]["spawn_xy"] == pytest.approx([0.0, 30.5])
    assert rec["course_deg"] == pytest.approx(180.0) and rec["start_time_s"] == 2.0


def test_trigger_fires_when_the_path_crosses_it_between_ticks():
    w = world(head_on(trigger={"x": 0.0, "y": 20.0, "radius_m": 1.0}))
    w.advance(0.0, OwnPose(0.0, 15.0, NORTH, 0.0, 2.0))
    assert [e.kind for e in w.advance(1.0, OwnPose(0.0, 25.0, NORTH, 0.0, 2.0))] == ["trigger"]


def test_right_crossing_from_starboard_by_hand():
    # own ship east at 2 m/s from (10, 5); a right-crossing vessel at 2 m/s √8 m away starts at (12, 3)
    w = world(head_on(encounter="right_crossing", trigger={"x": 10.0, "y": 5.0, "radius_m": 1.0},
                      distance_m=math.sqrt(8.0), speed_mps=2.0))
    w.advance(0.0, OwnPose(10.0, 5.0, EAST, 2.0, 0.0))
    o = w.obstacle("O1")
    np.testing.assert_allclose(o.xy, [12.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(o.v, [0.0, 2.0], atol=1e-12)              # heading north


def test_measured_own_speed_has_a_floor_and_an_override():
    w = world(head_on())
    w.advance(0.0, OwnPose(0.0, 20.0, NORTH, 0.0, 0.0))                  # at rest: assumed 0.5 m/s
    assert w.obstacle("O1").trigger["own_speed_assumed_mps"] == 0.5
    w = world(head_on(assumed_own_speed_mps=3.0))
    w.advance(0.0, OwnPose(0.0, 20.0, NORTH, 0.0, 1.0))
    assert w.obstacle("O1").trigger["own_speed_assumed_mps"] == 3.0


def test_impossible_overtaking_is_reported_not_raised():
    w = world(head_on(encounter="overtaking", speed_mps=2.0))
    events = w.advance(0.0, OwnPose(0.0, 20.0, NORTH, 0.0, 2.0))          # same course, same speed
    assert [e.kind for e in events] == ["spawn_failed"] and not w.obstacle("O1").active


def test_scan_of_a_buoy_due_ahead_reads_distance_minus_radius_on_beam_0():
    w = world(buoys=[(0.0, 60.0)])
    own = OwnPose(0.0, 52.0, NORTH)
    w.advance(0.0, own)
    ranges = w.scan(own)
    assert ranges.shape == (360,)
    assert ranges[0] == pytest.approx(8.0 - 0.8)
    assert np.count_nonzero(ranges < 10.0) < 20 and ranges[180] == 10.0
    # bow east: the same buoy (north) is 90° to port, beam 90 (CCW from the bow)
    assert w.scan(OwnPose(0.0, 52.0, EAST))[90] == pytest.approx(7.2)


def test_radar_settings_from_the_scenario():
    w = world(buoys=[(0.0, 10.0)], radar={"beams": 4, "range_m": 20.0})
    np.testing.assert_allclose(w.scan(OwnPose(0.0, 0.0, NORTH)), [9.2, 20.0, 20.0, 20.0])


def test_record_closest_approach_interpolated_between_ticks():
    # own ship still at the origin; a vessel passes 2 m north of it, moving east: CPA at t = 5 s
    w = world({"id": "C1", "start": {"x": -5.0, "y": 2.0}, "course_deg": 90.0, "speed_mps": 1.0},
              buoys=[(0.0, 30.0)])
    own = OwnPose(0.0, 0.0, NORTH)
    kinds = []
    for k in range(40):
        kinds += [e.kind for e in w.advance(0.3 * k, own)]
    assert kinds == ["closest_approach"]                                  # announced once, after it receded
    rec = json.loads(json.dumps(to_jsonable(w.record()), allow_nan=False))
    ca = rec["obstacles"][0]["closest_approach"]
    assert ca["t_s"] == pytest.approx(5.0) and ca["centre_m"] == pytest.approx(2.0)
    assert ca["surface_m"] == pytest.approx(2.0 - 0.75)
    assert ca["object_xy"] == pytest.approx([0.0, 2.0])
    track = rec["obstacles"][0]["track"]
    assert len(track) == 40 and track[10] == pytest.approx([3.0, -2.0, 2.0])   # (t, x, y)
    assert rec["own_track"][0] == pytest.approx([0.0, 0.0, 0.0, NORTH])
    assert rec["buoys"][0]["closest_approach"]["surface_m"] == pytest.approx(30.0 - 0.8)
    assert rec["events"][0]["kind"] == "closest_approach"


def test_time_goes_forward_only():
    w = world()
    w.advance(2.0, OwnPose(0.0, 0.0, NORTH))
    with pytest.raises(ValueError):
        w.advance(1.0, OwnPose(0.0, 0.0, NORTH))


# ============================================================================ the shell
def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


ORIGIN = (22.25, 113.53)


class ScriptedVehicle(threading.Thread):
    """An ArduRover-like boat at 5× real time: HEARTBEAT (type 11, autopilot 3) at 5 Hz wall while
    ``heartbeats`` is set; GLOBAL_POSITION_INT + ATTITUDE every 10 ms wall, time_boot_ms +50 ms
    each (20 Hz of vehicle time); heading east, moving north at ``speed`` m/s; answers the
    HOME_POSITION request."""

    def __init__(self, port: int, boot_ms: int = 100_000, speed: float = 0.2):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                               dialect="ardupilotmega")
        self.boot0_ms = self.boot_ms = boot_ms
        self.speed = speed
        self.heartbeats = threading.Event()
        self.heartbeats.set()
        self.stop = threading.Event()
        self.gcs_ids = set()
        self.rc_seen = 0

    def y_at(self, t_s: float) -> float:
        return self.speed * (t_s - self.boot0_ms / 1000.0)

    def run(self):
        last_hb = 0.0
        next_send = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic()
            if self.heartbeats.is_set() and now - last_hb >= 0.2:
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_SURFACE_BOAT, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, MAV.MAV_STATE_ACTIVE)
                last_hb = now
            if now >= next_send:
                next_send += 0.01
                if next_send < now - 0.1:          # fell far behind (a loaded machine): do not burst
                    next_send = now + 0.01
                self.boot_ms += 50
                lat, lon = enu_to_geodetic(0.0, self.y_at(self.boot_ms / 1000.0), *ORIGIN)
                self.conn.mav.global_position_int_send(self.boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                       0, 0, int(round(self.speed * 100)), 0, 0, 9000)
                self.conn.mav.attitude_send(self.boot_ms, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
            while True:
                msg = self.conn.recv_match(blocking=False)
                if msg is None:
                    break
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    self.gcs_ids.add(msg.get_srcSystem())
                elif kind == "RC_CHANNELS_OVERRIDE":
                    self.rc_seen += 1
                elif kind == "COMMAND_LONG" and msg.command == MAV.MAV_CMD_REQUEST_MESSAGE \
                        and int(msg.param1) == MAV.MAVLINK_MSG_ID_HOME_POSITION:
                    self.conn.mav.home_position_send(int(ORIGIN[0] * 1e7), int(ORIGIN[1] * 1e7), 0, 0, 0, 0,
                                                     [1, 0, 0, 0], 0, 0, 0)
            time.sleep(0.002)


def wait_for(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_world_sim_over_real_sockets(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("buoys:\n  - id: B1\n    position: {x: 0.0, y: 9.0}\n")
    record = tmp_path / "out" / "record.json"
    udp, zport = free_port(socket.SOCK_DGRAM), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    log_out, log_err = open(tmp_path / "stdout.txt", "w+"), open(tmp_path / "stderr.txt", "w+")
    proc = subprocess.Popen([sys.executable, "-m", "sitl.world_sim", "--scenario", str(scenario),
                             "--link", f"udpin:127.0.0.1:{udp}", "--zenoh-listen", endpoint,
                             "--record", str(record), "--connect-timeout", "30"],
                            cwd=ROOT, stdout=log_out, stderr=log_err, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    vehicle = ScriptedVehicle(udp)
    session = open_session(connect=[endpoint])
    scans: list[tuple[float, float, object]] = []        # (wall, vehicle time at receipt, scan)
    lock = threading.Lock()

    def on_sample(sample):
        scan = decode_laserscan(sample.payload.to_bytes())
        with lock:
            scans.append((time.monotonic(), vehicle.boot_ms / 1000.0, scan))

    sub = session.declare_subscriber("usv/radar/scan", on_sample)
    vehicle.start()
    try:
        wait_for(lambda: len(scans) >= 5, 20.0, "the first scans")
        # ---- rate, stamps, the buoy
        with lock:
            n0 = len(scans)
        t_wall0 = time.monotonic()
        time.sleep(2.0)
        with lock:
            window = scans[n0:]
            elapsed = time.monotonic() - t_wall0
        stamps = np.array([s.stamp_s for _, _, s in window])
        assert 35 <= len(window) / elapsed <= 65, len(window) / elapsed          # ≈ 50/s at 5×
        assert np.all(np.abs(stamps * 10 - np.round(stamps * 10)) < 1e-6)         # on the 10 Hz vehicle grid
        steps = np.round(np.diff(stamps) * 10).astype(int)
        assert np.all(steps >= 1) and np.mean(steps == 1) > 0.9                   # ≈ 10 Hz of vehicle time
        for _, vehicle_now, s in window:
            assert vehicle_now - 1.0 <= s.stamp_s <= vehicle_now + 1e-9          # stamp = vehicle time
            assert s.n_beams == 360 and s.range_max_m == 10.0 and s.angles_rad[0] == 0.0
            expected = 9.0 - 0.8 - vehicle.y_at(s.stamp_s)                        # bow east: buoy north, beam 90
            assert s.ranges_m[90] == pytest.approx(expected, abs=0.03)
            assert s.ranges_m[0] == 10.0 and s.ranges_m[270] == 10.0
        assert vehicle.gcs_ids == {254} and vehicle.rc_seen == 0                  # a second GCS, never RC

        # ---- heartbeats stop (positions keep coming): publishing stops within ~2-3 s
        vehicle.heartbeats.clear()
        t_stop = time.monotonic()
        time.sleep(3.5)
        with lock:
            after = [w for w, _, _ in scans if w > t_stop]
        assert after and max(after) - t_stop < 3.0, (after[-1] - t_stop) if after else None
        assert max(after) - t_stop > 1.0                                          # kept going while alive
        assert time.monotonic() - max(after) > 0.5                                # and then nothing
        # ---- heartbeats return: publishing resumes
        vehicle.heartbeats.set()
        t_back = time.monotonic()
        wait_for(lambda: scans[-1][0] > t_back, 3.0, "scans after the heartbeat returned")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
            vehicle.stop.set()
            sub.undeclare()
            session.close()
    log_out.seek(0)
    log_err.seek(0)
    out, err = log_out.read(), log_err.read()
    assert rc == 0, err
    assert "heartbeat lost" in err and "heartbeat back" in err, err
    assert "stopped by SIGINT" in out and "record written" in out, out
    rec = json.loads(record.read_text())
    assert rec["origin_source"] == "vehicle home" and rec["origin"] == pytest.approx(list(ORIGIN))
    assert rec["scans_published"] >= len(scans) - 1 and len(rec["link_outages"]) == 1
    assert rec["link_outages"][0]["resumed_at_s"] is not None
    t, x, y, heading = rec["own_track"][0]
    assert y == pytest.approx(vehicle.y_at(t), abs=0.02) and heading == pytest.approx(NORTH - math.pi / 2, abs=1e-6)
    assert rec["buoys"][0]["id"] == "B1" and rec["buoys"][0]["closest_approach"] is not None
    assert rec["stopped_by"] == "SIGINT"


def test_bad_scenario_exits_2(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("obstacles:\n  - id: O1\n    encounter: tbone\n")
    assert main(["--scenario", str(bad), "--link", "udpin:127.0.0.1:1"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"{bad}:3: obstacles[0].encounter" in err and f"{bad}:2: obstacles[0].trigger" in err


def test_no_vehicle_exits_3(tmp_path, capsys):
    sc = tmp_path / "s.yaml"
    sc.write_text("buoys:\n  - id: B1\n    position: {x: 0, y: 9}\n")
    rc = main(["--scenario", str(sc), "--link", f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
               "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--connect-timeout", "0.3", "--quiet"])
    assert rc == EXIT_VEHICLE and "no vehicle HEARTBEAT" in capsys.readouterr().err


# ============================================================================ the shell's clock, without sockets
class FakeLink:
    """Just what WorldSim.step reads: telemetry, the vehicle clock and the heartbeat age (and asks:
    the telemetry again, after a reboot)."""

    def __init__(self):
        from runtime.link import Telemetry
        self.telemetry = Telemetry()
        self.target_system = 1
        self.hb_age = 0.0
        self.telemetry_requests = 0

    def poll(self):
        return 0

    def send_heartbeat(self):
        pass

    def vehicle_time_s(self):
        return self.telemetry.boot_s

    def heartbeat_age_s(self):
        return self.hb_age

    def request_telemetry(self):
        self.telemetry_requests += 1

    def set(self, t, y=0.0, position=True):
        tel = self.telemetry
        lat, lon = enu_to_geodetic(0.0, y, *ORIGIN)
        if position:
            tel.position_boot_s, tel.lat_deg, tel.lon_deg = t, float(lat), float(lon)
        tel.attitude_boot_s, tel.heading_rad, tel.boot_s = t, NORTH, t


class ListPublisher(list):
    def put(self, payload):
        self.append(decode_laserscan(payload))


def test_shell_clock_grid_stale_poses_and_reboot():
    from sitl.world_sim import WorldSim
    link, pub, warnings = FakeLink(), ListPublisher(), []
    sim = WorldSim(parse_scenario({"buoys": [{"id": "B1", "position": {"x": 0, "y": 9}}]}, "t.yaml"), link, pub,
                   out=lambda s: None, err=warnings.append)
    sim.begin(ORIGIN, "test", 50.03)
    for ms in range(50_030, 51_000, 250):          # 4 Hz telemetry: scans still at 10 Hz, poses carried
        link.set(ms / 1000.0)
        sim.step()
    assert [round(s.stamp_s, 6) for s in pub] == [50.1, 50.2, 50.3, 50.4, 50.5, 50.6, 50.7]
    assert all(s.ranges_m[0] == pytest.approx(8.2, abs=0.02) for s in pub)
    # attitude keeps coming, position stops: no scan from a stale position, a warning once
    n = len(pub)
    for ms in range(51_000, 52_500, 100):
        link.set(ms / 1000.0, position=False)
        sim.step()
    assert len(pub) == n + 5 and sum("skipping scans" in w for w in warnings) == 1   # ≤ 0.5 s carried
    # the vehicle reboots: a warning, stamps follow its clock, the world's time keeps going
    link.set(0.5)
    sim.step()
    link.set(0.6)
    sim.step()
    assert any("went back" in w for w in warnings)
    assert link.telemetry_requests == 1, "a restarted autopilot forgot the rates: asked again, once"
    assert [round(s.stamp_s, 6) for s in pub[-2:]] == [0.5, 0.6]
    assert sim.world.t_s > 51.0
    # heartbeat lost: nothing published
    link.hb_age = 2.5
    n = len(pub)
    link.set(0.9)
    sim.step()
    assert len(pub) == n and any("heartbeat lost" in w for w in warnings)


def test_start_on_way_starts_the_world_when_the_boat_makes_way():
    """--start-on-way 1: a constant vessel (from 20 m east, west at 1 m/s) stays at its start
    while the boat lies at rest, and sets off, from its start, once the boat makes 1 m/s."""
    from sitl.world_sim import WorldSim
    link, pub = FakeLink(), ListPublisher()
    scenario = parse_scenario({"buoys": [{"id": "B1", "position": {"x": 0, "y": 50}}],
                               "obstacles": [{"id": "V1", "start": {"x": 20, "y": 0}, "course_deg": 270,
                                              "speed_mps": 1.0}]}, "t.yaml")
    sim = WorldSim(scenario, link, pub, out=lambda s: None, start_on_way_mps=1.0)
    sim.begin(ORIGIN, "test", 10.0)
    for ms in range(10_000, 20_000, 100):          # 10 s at rest
        link.set(ms / 1000.0)
        sim.step()
    assert sim.world.obstacle("V1").xy[0] == pytest.approx(20.0)   # never moved: the world restarts
    link.telemetry.vy_mps = 2.0                     # under way
    for ms in range(20_000, 25_000, 100):
        link.set(ms / 1000.0)
        sim.step()
    # started at the first scan under way (20.0 s); at the last, 24.9 s, it is 4.9 m on
    assert sim.world.start_time_s == pytest.approx(20.0)
    assert sim.world.obstacle("V1").xy[0] == pytest.approx(20.0 - 4.9, abs=1e-6)
    stamps = [round(s.stamp_s, 6) for s in pub]
    assert stamps == sorted(set(stamps))           # no scan twice
