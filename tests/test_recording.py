"""Mission recordings (MCAP), the live view (Foxglove WebSocket) and ``usv-replay``.

The embedded mission's recording is read back with the ``mcap`` reader and held against the
mission's own log and figures; the live server is joined by a WebSocket client speaking
the Foxglove WebSocket protocol; damaged recordings, unwritable paths, a port in use, a disk that
fills mid-mission and a viewer that reads nothing are each tried.
"""

import asyncio
import json
import math
import shutil
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from runtime import conventions as cv
from runtime.laserscan import decode_laserscan, encode_laserscan
from runtime.recording import topics as T
from runtime.recording.recorder import MissionRecorder, RecordingError
from runtime.recording.replay import main as replay_main
from runtime.recording.replay import module_switches, read_recording

ROOT = Path(__file__).resolve().parents[1]
ORIGIN = (22.25, 113.53)


def decoder(schema):
    """The protobuf class of an MCAP schema (a FileDescriptorSet, as foxglove-sdk writes it)."""
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def read_all(path):
    """{topic: [decoded message, …]}: JSON as dicts, protobuf as messages."""
    out, classes = {}, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):   # as written
            if channel.message_encoding == "json":
                value = json.loads(message.data)
            else:
                cls = classes.setdefault(schema.name, decoder(schema))
                value = cls.FromString(message.data)
            out.setdefault(channel.topic, []).append(value)
    return out


# ------------------------------------------------------------ a synthetic run through the recorder
def fake_runner():
    scan = decode_laserscan(encode_laserscan(np.linspace(2.0, 10.0, 360), 0.0, 2 * math.pi / 360, 0.0, 10.0, 3.0))
    state = NS(avoiding=False, reference=(1.0, 2.0, 0.5))
    return NS(plan=NS(orbit_radius_m=np.array([5.0, 4.0])), step=NS(decide=NS(state=state)),
              link=NS(cfg=NS(cruise_throttle=0.1)), scan_used=scan)


TRACK = {"track_id": "T1", "status": "confirmed", "x_m": 3.0, "y_m": 8.0, "vx_mps": 0.0, "vy_mps": -1.0,
         "speed_mps": 1.0, "course_rad": -math.pi / 2, "range_m": 8.5, "cpa_m": 0.4, "tcpa_s": 4.0, "buoy_index": None}


def feed(recorder, ticks=30, world=True):
    """A short mission: start, ticks (avoiding from the tenth on), one inspection, a summary."""
    runner = fake_runner()
    recorder.put({"t": 0.0, "mission_start": {"mission": "m.yaml", "origin": list(ORIGIN), "home_xy": [0.0, 0.0],
                                              "buoy_ids": ["B1", "B2"], "buoy_xy": [[0.0, 60.0], [50.0, 90.0]]}},
                 None, runner)
    for k in range(ticks):
        avoiding = 10 <= k < 20
        runner.step.decide.state.avoiding = avoiding
        runner.scan_used = NS(**{**vars(runner.scan_used), "stamp_s": 0.2 * k}) if k else runner.scan_used
        module = "avoid" if avoiding else "circle"
        act = NS(decision=NS(inputs={"radar_image": np.full((1, 1, 64, 64), k, np.uint8)}), module=module, throttle=1.0)
        recorder.put({"t": 0.2 * k, "x": 0.5 * k, "y": 1.0 * k, "heading": 0.1 * k, "phase": "circle" if k < 25 else "home",
                      "module": module, "buoy_index": 0 if k < 25 else None, "theta_total": 0.1 * k, "rudder": 0.2,
                      "scan_stamp": 0.2 * k, "min_range": 5.0, "tracks": [TRACK] if avoiding else []}, act, runner)
        if k == 10:
            recorder.put({"t": 0.2 * k, "event": "circle -> avoid: vessel T1"})
    recorder.put({"summary": {"switches": []}, "exit_code": 0})
    if world:
        recorder.put_world({"obstacles": [{"id": "O1", "radius_m": 0.75, "closest_approach": {"surface_m": 2.5},
                                           "track": [[0.2 * k, 3.0, 10.0 - 0.2 * k] for k in range(30)]}],
                            "buoys": [{"id": "B1", "closest_approach": {"surface_m": 4.0}}]})


def synthetic_recording(path: Path) -> Path:
    recorder = MissionRecorder(path)
    feed(recorder)
    assert recorder.close()["dropped"] == 0
    return path


def test_a_recording_holds_every_channel_with_the_values_handed_in(tmp_path):
    got = read_all(synthetic_recording(tmp_path / "r.mcap"))
    assert set(T.RUNTIME_TOPICS + T.WORLD_TOPICS) <= set(got)
    assert len(got[T.STATUS]) == len(got[T.POSE]) == len(got[T.FIX]) == len(got[T.SCAN]) == 30
    assert len(got[T.RADAR_IMAGE]) == 10 and got[T.RADAR_IMAGE][0].encoding == "mono8"
    assert got[T.RADAR_IMAGE][0].data == bytes([10]) * 64 * 64    # the first avoiding tick's image
    fix, status = got[T.FIX][7], got[T.STATUS][7]
    lat, lon = cv.enu_to_geodetic(status["x"], status["y"], *ORIGIN)
    assert fix.latitude == pytest.approx(lat, abs=1e-9) and fix.longitude == pytest.approx(lon, abs=1e-9)
    tf = got[T.POSE][7]
    assert (tf.parent_frame_id, tf.child_frame_id) == (T.MISSION_FRAME, T.BOAT_FRAME)
    assert 2 * math.atan2(tf.rotation.z, tf.rotation.w) == pytest.approx(0.7)
    assert tf.translation.x == pytest.approx(3.5) and tf.translation.y == pytest.approx(7.0)
    assert status["throttle"] == pytest.approx(0.1)
    assert list(got[T.SCAN][0].ranges) == pytest.approx(np.linspace(2.0, 10.0, 360))
    scene = got[T.SCENE]
    assert {e.id for e in scene[0].entities} == {"buoy/B1", "buoy/B2", "home"}
    # the locked reference appears when avoidance starts and is deleted when it ends
    assert [e.id for u in scene[1:] for e in u.entities] == ["avoid_reference"]
    assert [d.id for u in scene[1:] for d in u.deletions] == ["avoid_reference"]
    assert got[T.MISSION][0]["mission_start"]["orbit_radius_m"] == [5.0, 4.0]
    assert [m.message for m in got[T.LOG]] == ["circle -> avoid: vessel T1"]
    labels = [t.text for u in got[T.TRACKS_SCENE] for e in u.entities for t in e.texts]
    assert labels and all(lab == "T1 CPA 0.4 m TCPA 4.0 s" for lab in labels)
    assert len(got[T.WORLD_TRUTH]) == 30 and got[T.WORLD_RECORD][0]["obstacles"]["O1"]["surface_m"] == 2.5


def test_replay_summarises_a_recording_and_draws_its_chart(tmp_path, capsys):
    path = synthetic_recording(tmp_path / "r.mcap")
    assert module_switches(read_recording(path)) == [(pytest.approx(2.0), "circle", "avoid"),
                                                     (pytest.approx(4.0), "avoid", "circle")]
    assert replay_main([str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["inspected"] == [{"buoy": "B1", "t": pytest.approx(5.0)}]
    assert s["closest_approach_m"] == {"O1": 2.5} and s["closest_radar_track_m"] == {"T1": 8.5}
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("damage", ["truncated", "corrupt", "not mcap", "missing"])
def test_a_damaged_recording_gives_usv_replay_a_clear_error(tmp_path, damage):
    data = synthetic_recording(tmp_path / "r.mcap").read_bytes()
    bad = tmp_path / "bad.mcap"
    if damage == "truncated":
        bad.write_bytes(data[:40])   # inside its header: nothing to recover (longer cuts: test_recording_recovery.py)
    elif damage == "corrupt":
        bad.write_bytes(data[:200] + bytes(b ^ 0x5A for b in data[200:-200]) + data[-200:])
    elif damage == "not mcap":
        bad.write_text('{"t": 0.0}\n')
    proc = subprocess.run([sys.executable, "-m", "runtime.recording.replay", str(bad)], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.startswith(f"usv-replay: ") and str(bad) in proc.stderr and "Traceback" not in proc.stderr
    assert any(w in proc.stderr for w in ("truncated", "corrupt", "cannot read")), proc.stderr


# ------------------------------------------------------------ bad input at start-up
def run_runtime(args, timeout_s=60):
    return subprocess.run([sys.executable, "-m", "runtime.app", "--mission", "examples/buoys.yaml", *args],
                          capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)


@pytest.mark.parametrize("record", ["/nonexistent-folder/r.mcap", "/dev/full"])
def test_a_recording_path_that_cannot_be_written_refuses_to_start(record):
    t0 = time.monotonic()
    proc = run_runtime(["--link", "udpin:127.0.0.1:9", "--record", record])
    assert proc.returncode == 2 and f"cannot write the recording {record}" in proc.stderr, proc.stderr
    assert "nothing sent to the vehicle" in proc.stderr and time.monotonic() - t0 < 30


def test_a_port_in_use_refuses_to_start_the_live_view():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = run_runtime(["--link", "udpin:127.0.0.1:9", "--foxglove", f"127.0.0.1:{port}"])
        embedded = run_runtime(["--foxglove", f"127.0.0.1:{port}", "--speedup", "8"])
    for p in (proc, embedded):
        assert p.returncode == 2 and f"cannot serve the live view on 127.0.0.1:{port}" in p.stderr, p.stderr
        assert "in use" in p.stderr
    assert "embedded simulator at" not in embedded.stdout   # refused before the simulators start
    assert run_runtime(["--link", "udpin:127.0.0.1:9", "--foxglove", "8765"]).returncode == 2


class FillingFile:
    """A file on a disk that fills after ``room`` bytes."""

    def __init__(self, room: int):
        self.room, self.data = room, bytearray()
        self.pos = 0

    def write(self, b):
        if len(self.data) + len(b) > self.room:
            raise OSError(28, "No space left on device")
        self.data[self.pos:self.pos + len(b)] = b
        self.pos += len(b)
        return len(b)

    def seek(self, offset, whence=0):
        self.pos = offset if whence == 0 else (self.pos + offset if whence == 1 else len(self.data) + offset)
        return self.pos

    def tell(self):
        return self.pos

    def flush(self):
        pass

    def close(self):
        pass


def test_a_disk_that_fills_mid_mission_stops_the_recording_once_and_nothing_else():
    said = []
    recorder = MissionRecorder(file=FillingFile(room=40_000), out=said.append)
    t0 = time.perf_counter()
    for _ in range(20):
        feed(recorder, ticks=30, world=False)
        time.sleep(0.01)
    handing_s = time.perf_counter() - t0 - 20 * 0.01
    counts = recorder.close()
    assert counts["error"] and "No space left on device" in counts["error"] and "the mission goes on" in counts["error"]
    assert said == [counts["error"]]                  # said once
    assert counts["written"] + counts["dropped"] == counts["queued"] + counts["dropped"] == 20 * 33
    assert handing_s < 0.5


# ------------------------------------------------------------ the live view
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
"""What the Foxglove app offers: foxglove-sdk 0.30 answers the first, earlier servers the second."""

async def foxglove_client(port: int, expect: set, feed_records, timeout_s: float = 20.0) -> dict:
    """Join the live view as Foxglove does, subscribe to every channel, count messages per topic."""
    import websockets

    counts: dict[str, int] = {}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels, fed, deadline = {}, False, time.monotonic() + timeout_s
        while time.monotonic() < deadline and not (fed and expect <= set(counts)):
            try:
                frame = await asyncio.wait_for(ws.recv(), 1.0)
            except asyncio.TimeoutError:
                frame = None
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    new = {c["id"]: c["topic"] for c in msg["channels"]}
                    channels.update(new)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": cid, "channelId": cid} for cid in new]}))
            elif isinstance(frame, bytes) and frame[0] == 0x01:   # message data: sub id, log time, payload
                sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
                counts[channels[sub_id]] = counts.get(channels[sub_id], 0) + 1
            if expect <= set(channels.values()) and not fed:
                await asyncio.sleep(0.3)   # the subscriptions settle
                feed_records()
                fed = True
    return counts


def test_the_live_view_serves_every_channel_to_a_foxglove_client():
    recorder = MissionRecorder(live="127.0.0.1:0")
    try:
        expect = set(T.RUNTIME_TOPICS + T.WORLD_TOPICS)
        counts = asyncio.run(foxglove_client(recorder.live_port, expect, lambda: feed(recorder)))
    finally:
        recorder.close()
    assert expect <= set(counts), expect - set(counts)
    assert counts[T.STATUS] == 30 and counts[T.RADAR_IMAGE] == 10


def test_a_viewer_that_reads_nothing_never_slows_the_hand_off():
    recorder = MissionRecorder(live="127.0.0.1:0")
    stalled = socket.create_connection(("127.0.0.1", recorder.live_port))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                    b"Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n")
    time.sleep(0.3)
    put, times = recorder.put, []

    def timed_put(*args):
        t0 = time.perf_counter()
        put(*args)
        times.append(time.perf_counter() - t0)

    recorder.put = timed_put
    try:
        for _ in range(40):   # 40 × 33 records, the radar image and scan in each tick: far past the backlog
            feed(recorder, world=False)
            time.sleep(0.005)
    finally:
        counts = recorder.close()
        stalled.close()
    assert counts["dropped"] == 0 and counts["written"] == 40 * 33
    # never waits on the socket (a blocked send would hold a put for the writer's whole backlog);
    # at worst on the interpreter lock the writer thread holds (5 ms slices). Loose bounds: a shared
    # machine; bench/bench_runtime.py measures the hand-off's cost
    assert np.median(times) < 5e-4 and max(times) < 0.05, (np.median(times), max(times))


def test_the_shipped_layout_shows_only_topics_the_runtime_writes():
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    strings = []

    def walk(v):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(k), walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)
        elif isinstance(v, str) and v.startswith("/") and not v.startswith(("/move_base", "/clicked", "/initialpose")):
            strings.append(v.split(".")[0])

    walk(layout["configById"])
    known = set(T.RUNTIME_TOPICS + T.WORLD_TOPICS)
    assert strings and set(strings) <= known, set(strings) - known
    assert {T.SCAN, T.RADAR_IMAGE, T.FIX, T.LOG, T.STATUS, T.SCENE} <= set(strings)
    panels = set(layout["configById"])

    def leaves(node):
        return {node} if isinstance(node, str) else leaves(node["first"]) | leaves(node["second"])

    assert leaves(layout["layout"]) == panels


# ------------------------------------------------------------ a whole mission
@pytest.mark.slow
def test_an_embedded_missions_recording_matches_its_outcome(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "runtime.app", "--mission", "examples/buoys.yaml",
                           "--speedup", "8", "--out-dir", str(tmp_path), "--quiet"], capture_output=True, text=True,
                          timeout=400, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    run = tmp_path / "latest"   # the run's own folder
    path = run / "mission.mcap"
    got = read_all(path)
    assert set(T.RUNTIME_TOPICS + T.WORLD_TOPICS) <= set(got), set(T.RUNTIME_TOPICS + T.WORLD_TOPICS) - set(got)
    log = [json.loads(line) for line in (run / "mission-log.jsonl").read_text().splitlines()]
    ticks = [r for r in log if "module" in r]
    events = [r["event"] for r in log if "event" in r]
    assert [s["t"] for s in got[T.STATUS]] == [r["t"] for r in ticks]          # every tick, none dropped
    assert [m.message for m in got[T.LOG]] == events                           # every event
    assert len(got[T.RADAR_IMAGE]) == sum(r["module"] == "avoid" for r in ticks) > 0
    # the module switches and inspections a replay finds are the runtime's own
    rec = read_recording(path)
    summary = got[T.SUMMARY][0]["summary"]
    own = [(t, a, b) for t, a, b, _why in summary["switches"] if a != "-" and b != "hold"]
    mine = module_switches(rec)
    assert [(a, b) for _t, a, b in mine] == [(a, b) for _t, a, b in own]
    # the switch is stamped with the pose's time, the tick with the vehicle clock's: within a tick
    assert all(abs(t - u) < 0.2 for (t, _a, _b), (u, _c, _d) in zip(mine, own))
    assert {"goal", "circle", "avoid"} <= {b for _t, _a, b in own}
    figures = json.loads((run / "mission-figures.json").read_text())
    out = subprocess.run([sys.executable, "-m", "runtime.recording.replay", str(path), "--json",
                          "--png", str(tmp_path / "replay.png")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert [i["buoy"] for i in s["inspected"]] == ["B1", "B2"]
    assert sum("inspected" in e for e in events) == 2
    assert s["closest_approach_m"] == pytest.approx(figures["closest_approach_m"])   # the world's truth
    assert s["closest_buoy_m"] == pytest.approx(figures["closest_buoy_m"])
    assert s["orbit_cross_track"]["rms_m"] == pytest.approx(figures["orbit_cross_track"]["rms_m"], rel=1e-9)
    assert s["mission_time_s"] == pytest.approx(figures["mission_time_s"])
    truth_ids = {v["id"] for sample in got[T.WORLD_TRUTH] for v in sample["obstacles"]}
    assert truth_ids == set(figures["closest_approach_m"]) == {"O1", "O2"}
    # the truth was recorded live, as the world published it: written among the ticks, not after
    # the summary; one sample per scan the world published (10 Hz), none lost on the way
    with open(path, "rb") as f:
        order = [channel.topic for _s, channel, _m in make_reader(f).iter_messages(log_time_order=False)]
    assert order.index(T.WORLD_TRUTH) < order.index(T.STATUS, len(order) // 2) < order.index(T.SUMMARY)
    stamps = [sample["t"] for sample in got[T.WORLD_TRUTH]]
    assert stamps == sorted(stamps) and np.allclose(np.diff(stamps), 0.1, atol=0.051)
    assert (tmp_path / "replay.png").read_bytes()[:4] == b"\x89PNG"
    assert shutil.disk_usage(tmp_path).free > 0 and path.stat().st_size < 5 * 2**20
