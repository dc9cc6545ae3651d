"""Runtime latency and memory (issue 5 targets), measured side by side in one run.

    python bench/bench_runtime.py [--ticks 2000] [--seconds 20]

A. One control tick with the avoidance module active, in process: decode a 360-beam
   LaserScan (CDR bytes), mask the target buoy, detect, encode the radar image, build the
   local-frame motion vector, run the ONNX policy, convert and send the RC override over
   a real UDP socket. For the shipped avoidance model's image size and, when torch is
   installed, a freshly initialised 256×256 model. Target: median ≤ 3 ms, p99 ≤ 10 ms.
B. Across processes on loopback: this script plays the vehicle (pymavlink over UDP,
   vehicle clock = wall clock) and the radar (Zenoh publisher, 10 Hz); ``usv-runtime``
   runs as its own process between them with an obstacle in view, so every tick runs the
   avoidance policy. Latency = RC override received − newest scan published before it.
   Target: p99 ≤ 15 ms. Also the runtime process's peak resident memory (target ≤ 300 MB).
C. The tick of A with its record handed to the mission recorder (runtime/recording): to an
   MCAP file, and to an MCAP file and the live server with a viewer that reads nothing, beside
   the same tick without them; ticks paced ``--pace-ms`` apart (the runtime's are 200 ms apart),
   the conditions taking turns in blocks of 20 ticks on one run. A second plain row shows the
   machine's own noise in p99 (A/A). Also printed: the cost of ``put`` itself (all the recording
   does on the tick's thread) and how many ticks the writer thread worked during.
   Target: p99 within 0.2 ms of the plain tick, and nothing dropped.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from runtime import conventions as cv  # noqa: E402
from runtime.embedded import free_port  # noqa: E402
from runtime.decide import BoatState, DecideAndEncode, DecideConfig, MissionPlan, RadarScan  # noqa: E402
from runtime.laserscan import decode_laserscan, encode_laserscan  # noqa: E402
from runtime.policy import default_models_dir, load_policies, load_policy  # noqa: E402

MAV = mavutil.mavlink




def obstacle_ranges(n_beams=360, distance_m=2.5, radius_m=0.75):
    """A circle dead ahead: d·cos δ − sqrt(R² − d² sin² δ) where a beam meets it."""
    ang = np.arange(n_beams) * 2 * math.pi / n_beams
    delta = np.remainder(ang + math.pi, 2 * math.pi) - math.pi
    disc = radius_m**2 - (distance_m * np.sin(delta)) ** 2
    hit = (disc >= 0) & (np.cos(delta) > 0)
    return np.where(hit, distance_m * np.cos(delta) - np.sqrt(np.where(hit, disc, 0.0)), 10.0)


def pct(values, q):
    return float(np.percentile(values, q)) if values else float("nan")


START_WAIT_S = 90.0
"""B: wall seconds the runtime may take to start steering (its preflight waits on the vehicle)."""


# ------------------------------------------------------------------------- A. in process
class AvoidTicks:
    """The tick of A, resumable: :meth:`run` times ``n`` more ticks of one ongoing run (the decide
    unit and its tracks carry on), so conditions can take turns in blocks on the same run."""

    def __init__(self, avoid_policy):
        self.policy = avoid_policy
        plan = MissionPlan.of([(0.0, 5000.0)], (0.0, 0.0))  # far: the boat never reaches it here
        # the default trigger, on tracks: the boat reports 2 m/s north but stays where it is, and a
        # return held 2.5 m dead ahead is a still target it is closing on (CPA 0, inside the imminent
        # range), so the avoidance policy steers every tick and the tracker runs on every scan
        self.unit = DecideAndEncode(plan, DecideConfig(image_size_px=avoid_policy.image_size_px))
        self.plan, self.k = plan, 0
        self.put_us: list[float] = []
        """Each recorder.put call's own cost, microseconds: all the recording does on the tick's thread."""
        self.spans: list[tuple[float, float]] = []
        """(start, end) perf_counter seconds of each timed tick."""
        self.out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{free_port()}", source_system=255)
        self.payload = encode_laserscan(obstacle_ranges(), 0.0, 2 * math.pi / 360, 0.0, 10.0, 1.0)

    def run(self, ticks: int, recorder=None, pace_s: float = 0.0) -> list[float]:
        times = []
        while len(times) < ticks:
            k, self.k = self.k, self.k + 1
            t0 = time.perf_counter()
            scan = decode_laserscan(self.payload)
            boat = BoatState(0.2 * k, 0.0, 0.0, math.pi / 2, 0.0, 2.0, 0.0)
            cmd = self.unit.update(boat, RadarScan(boat.t_s, scan.ranges_m, scan.angles_rad, scan.range_max_m))
            if cmd.module != "avoid":   # a track is confirmed on its third scan (docs/runtime.md)
                assert k < 50, f"tick {k}: module {cmd.module}, expected avoid"
                continue
            rudder = float(self.policy.run(cmd.inputs).reshape(-1)[0])
            steer = cv.normalised_to_pwm(cv.rudder_to_steering(rudder), 1000, 1500, 2000)
            self.out.mav.rc_channels_override_send(1, 1, steer, 65535, 1550, 65535, 65535, 65535, 65535, 65535)
            record = {"t": boat.t_s, "x": boat.x_m, "y": boat.y_m, "heading": boat.heading_rad, "phase": cmd.phase,
                      "module": cmd.module, "buoy_index": cmd.buoy_index, "theta_total": cmd.theta_total_rad,
                      "rudder": rudder, "steering_pwm": steer, "throttle_pwm": 1550, "scan_stamp": scan.stamp_s,
                      "min_range": cmd.min_range_m, "tracks": [t.as_dict() for t in cmd.tracks]}
            if recorder is not None:
                runner = SimpleNamespace(step=SimpleNamespace(decide=self.unit), link=SimpleNamespace(
                    cfg=SimpleNamespace(cruise_throttle=0.1), telemetry=SimpleNamespace(lat_deg=22.25, lon_deg=113.53)),
                    scan_used=scan, plan=self.plan)
                t_put = time.perf_counter()
                recorder.put(record, SimpleNamespace(decision=cmd, module=cmd.module, throttle=1.0), runner)
                self.put_us.append((time.perf_counter() - t_put) * 1e6)
            if k >= 50:  # warm-up excluded
                t1 = time.perf_counter()
                times.append((t1 - t0) * 1e3)
                self.spans.append((t0, t1))
            if pace_s:
                time.sleep(pace_s)
        return times

    def close(self) -> None:
        self.out.close()


def tick_latency(avoid_policy, ticks: int, recorder=None, pace_s: float = 0.0) -> list[float]:
    """``ticks`` timed ticks of A on a fresh run."""
    bench = AvoidTicks(avoid_policy)
    try:
        return bench.run(ticks, recorder, pace_s)
    finally:
        bench.close()


def stalled_viewer(port: int) -> socket.socket:
    """A Foxglove client that joins the live view and then reads nothing."""
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
              b"Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n")
    time.sleep(0.3)
    return s


BLOCK_TICKS = 20
"""C: the conditions take turns in blocks of this many ticks, so the machine's drift (a shared,
noisy machine: the plain tick's median moves by a millisecond over a minute) falls on all alike."""


def recording_rows(policy, ticks: int, pace_s: float) -> list[tuple[str, list[float], dict | None]]:
    """C: the plain tick, with an MCAP recording, and with the recording and a stalled live viewer,
    interleaved in blocks of :data:`BLOCK_TICKS` on one run."""
    from runtime.recording import MissionRecorder

    names = ["tick (paced), no recording", "tick (paced), no recording again (the noise: A/A)",
             "tick (paced), --record", "tick (paced), --record + --foxglove, viewer reads nothing"]
    times: list[list[float]] = [[] for _ in names]
    bench = AvoidTicks(policy)
    with tempfile.TemporaryDirectory() as d:
        recorders = [None, None, MissionRecorder(Path(d) / "bench.mcap"),
                     MissionRecorder(Path(d) / "bench2.mcap", live="127.0.0.1:0")]
        viewer = stalled_viewer(recorders[3].live_port)
        writer_busy: list[tuple[float, float]] = []
        for r in recorders[2:]:
            r._write_item = _timed_writer(r._write_item, writer_busy)
        bench.run(1)   # warm-up, not timed
        try:
            while len(times[0]) < ticks:
                for i, recorder in enumerate(recorders):
                    times[i] += bench.run(min(BLOCK_TICKS, ticks - len(times[i])), recorder, pace_s)
        finally:
            counts = [None, None] + [r.close() for r in recorders[2:]]
            viewer.close()
            bench.close()
    put = np.array(bench.put_us)
    busy = np.array(writer_busy).reshape(-1, 2)
    overlapped = sum(bool(np.any((busy[:, 0] < end) & (busy[:, 1] > start))) for start, end in bench.spans)
    print(f"recorder.put on the tick's thread: median {np.median(put):.0f} µs, p99 {np.percentile(put, 99):.0f} µs "
          f"over {len(put)} calls; ticks during which the writer thread worked: {overlapped} of {len(bench.spans)}")
    return list(zip(names, times, counts))


def _timed_writer(write_item, busy: list):
    """The recorder's writer step, its (start, end) perf_counter seconds appended to ``busy``."""
    def timed(item):
        t0 = time.perf_counter()
        write_item(item)
        busy.append((t0, time.perf_counter()))
    return timed


def fresh_avoid_model(size_px: int, folder: Path):
    try:
        from export.to_onnx import export_policy, fresh_checkpoint
    except Exception as e:  # torch missing
        print(f"(no {size_px}px case: {e})")
        return None
    ckpt = folder / f"avoid{size_px}.pt"
    fresh_checkpoint(ckpt, "avoid", seed=0, image_size_px=size_px, global_step=0)
    onnx_path = folder / "avoid.onnx"
    export_policy(ckpt, onnx_path, parity_samples=50)
    return load_policy(onnx_path, "avoid")


# ------------------------------------------------------------------------- B. across processes
class BenchVehicle(threading.Thread):
    """Heartbeat, position and attitude at 20 Hz on the wall clock; records RC override arrivals."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.stop = threading.Event()
        self.overrides: list[float] = []
        self.mode, self.armed, self.t0 = 0, True, time.monotonic()   # armed by its operator

    def run(self):
        last = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - last >= 0.05:
                last = now
                boot = int((now - self.t0) * 1000)
                base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_SURFACE_BOAT, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                             self.mode, MAV.MAV_STATE_ACTIVE)
                self.conn.mav.global_position_int_send(boot, int(22.25e7), int(113.53e7), 0, 0, 200, 0, 0, 0)
                self.conn.mav.attitude_send(boot, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            msg = self.conn.recv_match(blocking=True, timeout=0.002)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "RC_CHANNELS_OVERRIDE" and msg.chan1_raw not in (0, 65535):
                self.overrides.append(time.monotonic())
            elif kind == "COMMAND_LONG" and msg.command == MAV.MAV_CMD_DO_SET_MODE:
                self.mode = int(msg.param2)


def rss_mb(pid: int) -> float:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def cross_process(seconds: float):
    import zenoh

    from runtime.radar_input import open_session

    work = Path(tempfile.mkdtemp(prefix="usv-bench-"))
    mission = work / "far.yaml"
    mission.write_text("buoys:\n  - id: FAR\n    position: {x: 0.0, y: 500.0}\n")
    mav_port, z_port = free_port(), free_port(socket.SOCK_STREAM)
    vehicle = BenchVehicle(mav_port)
    vehicle.start()
    session = open_session(listen=[f"tcp/127.0.0.1:{z_port}"])
    pub = session.declare_publisher("usv/radar/scan")
    proc = subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link",
                             f"udpin:127.0.0.1:{mav_port}", "--zenoh-connect", f"tcp/127.0.0.1:{z_port}", "--quiet",
                             "--log", str(work / "runtime.jsonl"),
                             "--max-mission-time", str(seconds * 3),
                             # the bench's vehicle is no ArduRover: it reports no parameters and no GPS
                             # fix, so the preflight's checks fail (flown anyway) and nothing is read
                             # from it that would wait for an answer
                             "--fly-despite-failed-preflight", "--position-timeout", "3",
                             "--pwm", "1000,1500,2000", "--rudder-filter", "0", "--steering-lag", "0.8"],
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    ranges = obstacle_ranges()
    published: list[float] = []
    peak_rss = 0.0
    t_first = time.monotonic()
    t_end, steering = t_first + START_WAIT_S, False   # the window opens at the first override
    k = 0
    while time.monotonic() < t_end and proc.poll() is None:
        if not steering and vehicle.overrides:
            t_end, steering = time.monotonic() + seconds, True
        stamp = time.monotonic() - vehicle.t0
        payload = encode_laserscan(ranges, 0.0, 2 * math.pi / 360, 0.0, 10.0, stamp)
        published.append(time.monotonic())
        pub.put(payload)
        k += 1
        if k % 10 == 0:
            peak_rss = max(peak_rss, rss_mb(proc.pid))
        time.sleep(max(0.0, t_first + 0.1 * k - time.monotonic()))  # 10 Hz
    err = ""
    if proc.poll() is None:
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    else:
        err = proc.stderr.read()
    vehicle.stop.set()
    vehicle.join(2)
    session.close()
    pub_arr = np.array(published)
    lat = []
    for t in vehicle.overrides:
        i = np.searchsorted(pub_arr, t) - 1
        if i >= 0:
            lat.append((t - pub_arr[i]) * 1e3)
    import json
    ages = [r["scan_age_ms"] for r in map(json.loads, (work / "runtime.jsonl").read_text().splitlines())
            if r.get("scan_age_ms") is not None] if (work / "runtime.jsonl").exists() else []
    if ages:
        print(f"(runtime side: scan received -> tick start, median {statistics.median(ages):.2f} ms, "
              f"p99 {pct(ages, 99):.2f} ms over {len(ages)} ticks)")
    return lat[10:], peak_rss, err


def print_recording_rows(rows) -> None:
    base = pct(rows[0][1], 99)
    print(f"{'figure':60s} {'n':>6s} {'median':>9s} {'p99':>9s} {'Δp99':>8s} {'dropped':>8s} {'target':>14s}")
    for i, (name, t, counts) in enumerate(rows):
        d = pct(t, 99) - base
        ok = "" if counts is None else ("Δp99 ≤0.2 ms " + ("ok" if d <= 0.2 and not counts["dropped"] else "MISSED"))
        dropped = "" if counts is None else str(counts["dropped"])
        print(f"{name:60s} {len(t):6d} {statistics.median(t):8.2f}ms {pct(t, 99):8.2f}ms "
              f"{'' if i == 0 else f'{d:+.2f}ms':>8s} {dropped:>8s} {ok:>14s}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--pace-ms", type=float, default=20.0, help="pause between the ticks of C")
    ap.add_argument("--only-recording", action="store_true", help="run C only")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    shipped = load_policies(default_models_dir())["avoid"]
    print_recording_rows(recording_rows(shipped, args.ticks, args.pace_ms / 1e3))
    if args.only_recording:
        return 0
    rows = [(f"tick, avoid active, shipped model ({shipped.image_size_px}x{shipped.image_size_px})",
             tick_latency(shipped, args.ticks))]
    with tempfile.TemporaryDirectory() as d:
        big = fresh_avoid_model(256, Path(d))
        if big is not None:
            rows.append(("tick, avoid active, 256x256 model (fresh weights)", tick_latency(big, args.ticks)))
    lat, rss, err = cross_process(args.seconds)
    print(f"{'figure':60s} {'n':>6s} {'median':>9s} {'p99':>9s} {'target':>16s}")
    for name, t in rows:
        ok = "ok" if statistics.median(t) <= 3 and pct(t, 99) <= 10 else "MISSED"
        print(f"{name:60s} {len(t):6d} {statistics.median(t):8.2f}ms {pct(t, 99):8.2f}ms {'≤3 / ≤10 ms ' + ok:>16s}")
    if lat:
        ok = "ok" if pct(lat, 99) <= 15 else "MISSED"
        print(f"{'scan published -> RC override on the wire (2 processes)':60s} {len(lat):6d} "
              f"{statistics.median(lat):8.2f}ms {pct(lat, 99):8.2f}ms {'p99 ≤15 ms ' + ok:>16s}")
    else:
        print("scan -> override: no overrides received; runtime said:\n" + err[-2000:])
    print(f"{'usv-runtime peak resident memory':60s} {'':6s} {rss:8.1f}MB {'':9s} "
          f"{'≤300 MB ' + ('ok' if rss <= 300 else 'MISSED'):>16s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
