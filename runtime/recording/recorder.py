"""The mission recorder: every record the runtime logs, as MCAP (``--record``) and on a live
Foxglove WebSocket server (``--foxglove``), with standard schemas (:mod:`runtime.recording.topics`).

The tick only hands a record to a bounded queue (:meth:`MissionRecorder.put`, non-blocking;
a full queue drops the record and counts it); a writer thread builds the messages and logs
them to both sinks. A write error mid-mission (a full disk, a pulled card) is reported once and
stops the MCAP file; the mission and the live view go on. The live server keeps a bounded
backlog per viewer and drops a slow viewer's oldest messages: it never waits for one.
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
import sys
import threading
import time
from pathlib import Path

import foxglove
import numpy as np
import zenoh
from foxglove import channels as fc
from foxglove.mcap import MCAPWriteOptions

from runtime import conventions as cv
from runtime.radar_input import DEFAULT_TRUTH_KEY, encode_status, open_session
from runtime.recording import messages as msg
from runtime.recording import topics as T

QUEUE_SIZE = 2048
"""Records waiting for the writer: ~200 s of ticks with their events at 5 Hz."""
MIN_FREE_BYTES = 64 * 2**20
"""Refuse to start a recording on a disk with less free space (a mission writes ~2 MB per 10 min)."""
CHUNK_BYTES = 256 * 2**10
"""MCAP chunk size: what a power cut can lose (~60 s of a mission)."""
BACKLOG_MESSAGES = 256
"""Messages the live server keeps per viewer before it drops that viewer's oldest."""
WRITE_DELAY_S = 0.005
"""The writer starts on a tick's records this long after they arrive, when the tick is over:
building messages in Python holds the interpreter lock, which the tick must not wait for."""
WRITER_NICENESS = 10
"""The writer thread's scheduling niceness (Linux): on a busy CPU the tick runs first."""


class RecordingError(ValueError):
    """A recording or live view that cannot start (path not writable, disk full, port in use)."""


class _GuardedFile:
    """The MCAP's file (write, seek, flush: what ``foxglove.open_mcap`` needs): keeps the first
    write error, after which every call fails at once."""

    def __init__(self, f):
        self.f, self.error = f, None

    def _guard(self, call, *args):
        if self.error is not None:
            raise OSError(self.error)
        try:
            return call(*args)
        except OSError as e:
            self.error = e
            raise

    def write(self, data) -> int:
        return self._guard(self.f.write, data)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._guard(self.f.seek, offset, whence)

    def tell(self) -> int:
        return self._guard(self.f.tell)

    def flush(self) -> None:
        self._guard(self.f.flush)

    def close(self) -> None:
        try:
            self.f.close()
        except OSError:
            pass


def parse_host_port(spec: str) -> tuple[str, int]:
    """``HOST:PORT`` (IPv6 in brackets) → (host, port); :class:`RecordingError` otherwise."""
    host, sep, port = str(spec).rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise RecordingError(f"--foxglove expects HOST:PORT, e.g. 127.0.0.1:8765, got {spec!r}")
    return host, int(port)


def _open_file(path: Path):
    path = Path(path)
    if not path.parent.is_dir():
        raise RecordingError(f"cannot write the recording {path}: folder {path.parent} does not exist")
    try:
        f = open(path, "wb")
    except OSError as e:
        raise RecordingError(f"cannot write the recording {path}: {e.strerror or e}") from None
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    if free is not None and free < MIN_FREE_BYTES and path.is_file():
        f.close()
        raise RecordingError(f"cannot record to {path}: {free / 2**20:.0f} MB free on its disk "
                             f"(at least {MIN_FREE_BYTES // 2**20} MB needed)")
    return f


class MissionRecorder:
    """Records one run (``path``: MCAP file) and serves it live (``live``: ``HOST:PORT``).

    Start-up problems raise :class:`RecordingError` before anything is sent to the vehicle."""

    def __init__(self, path: Path | None = None, live: str | None = None, queue_size: int = QUEUE_SIZE,
                 out=None, file=None):
        self.path, self.out = (None if path is None else Path(path)), out or _stderr
        self.context = foxglove.Context()
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.queued = self.dropped = self.written = 0
        self.error: str | None = None
        """The write error that stopped the MCAP file, if one did."""
        self._file = self._writer = self.server = None
        self._closed = False
        self._mapping: tuple[float, float] | None = None   # (unix s, mission s) of the first timed record
        self._last_unix = time.time()
        self._origin = None
        self._last_scan_stamp = self._last_reference = None
        self.truth_samples = 0
        """World truth samples recorded live (:meth:`put_truth`)."""
        try:
            if self.path is not None or file is not None:
                self._open_mcap(file if file is not None else _open_file(self.path))
            if live is not None:
                host, port = parse_host_port(live)
                try:
                    self.server = foxglove.start_server(name="usv-runtime", host=host, port=port, context=self.context,
                                                        message_backlog_size=BACKLOG_MESSAGES)
                except RuntimeError as e:
                    raise RecordingError(f"cannot serve the live view on {host}:{port}: "
                                         f"{str(e).removeprefix('FoxgloveError: ')}") from None
        except BaseException:
            self.out = lambda _text: None   # the start-up error says it all
            self._close_sinks()
            if self.path is not None and file is None and self.path.is_file():
                self.path.unlink(missing_ok=True)   # no empty recording left behind
            raise
        self._channels()
        self._thread = threading.Thread(target=self._run, name="usv-recorder", daemon=True)
        self._thread.start()

    def _open_mcap(self, f) -> None:
        self._file = _GuardedFile(f)
        try:
            self._writer = foxglove.open_mcap(self._file, context=self.context,
                                              writer_options=MCAPWriteOptions(chunk_size=CHUNK_BYTES,
                                                                              profile="usv-runtime",
                                                                              compression_threads=0))
            self._writer.flush()   # the header on the disk now: a full disk fails here, not mid-mission
        except (OSError, RuntimeError) as e:
            raise RecordingError(f"cannot write the recording {self.path or 'file'}: "
                                 f"{getattr(self._file.error, 'strerror', None) or e}") from None
        if self._file.error is not None:
            raise RecordingError(f"cannot write the recording {self.path or 'file'}: "
                                 f"{self._file.error.strerror or self._file.error}")

    @property
    def live_port(self) -> int | None:
        return None if self.server is None else self.server.port

    def _channels(self) -> None:
        ctx = self.context
        self.ch = {T.FIX: fc.LocationFixChannel(T.FIX, context=ctx), T.POSE: fc.FrameTransformChannel(T.POSE, context=ctx),
                   T.SCAN: fc.LaserScanChannel(T.SCAN, context=ctx),
                   T.RADAR_IMAGE: fc.RawImageChannel(T.RADAR_IMAGE, context=ctx),
                   T.SCENE: fc.SceneUpdateChannel(T.SCENE, context=ctx),
                   T.TRACKS_SCENE: fc.SceneUpdateChannel(T.TRACKS_SCENE, context=ctx),
                   T.LOG: fc.LogChannel(T.LOG, context=ctx),
                   T.WORLD_OBSTACLES: fc.SceneUpdateChannel(T.WORLD_OBSTACLES, context=ctx)}
        for topic, schema in ((T.STATUS, T.STATUS_SCHEMA), (T.TRACKS, T.TRACKS_SCHEMA), (T.MISSION, T.RECORD_SCHEMA), (T.SUMMARY, T.RECORD_SCHEMA),
                              (T.WORLD_TRUTH, T.RECORD_SCHEMA), (T.WORLD_RECORD, T.RECORD_SCHEMA)):
            self.ch[topic] = foxglove.Channel(topic, schema=schema, context=ctx)

    # ------------------------------------------------------------ the tick's side
    def put(self, record: dict, act=None, runner=None) -> None:
        """Hand one log record to the writer (never blocks). ``act``: the tick's
        :class:`runtime.control.Actuation`; ``runner``: the :class:`runtime.runner.MissionRunner`
        whose scan, avoidance reference, plan and link the record is read with."""
        if self._closed:
            return
        extras = None
        if act is not None and runner is not None:
            d, state = act.decision, runner.step.decide.state
            image = d.inputs.get("radar_image") if d is not None and act.module == "avoid" else None
            tel = getattr(runner.link, "telemetry", None)
            extras = {"scan": getattr(runner, "scan_used", None), "image": None if image is None else image.copy(),
                      "reference": state.reference if state.avoiding else None,
                      "throttle": act.throttle * runner.link.cfg.cruise_throttle,
                      "fix": None if tel is None or tel.lat_deg is None else (tel.lat_deg, tel.lon_deg)}
        elif runner is not None and "mission_start" in record and runner.plan is not None:
            extras = {"orbit_radius_m": [float(r) for r in runner.plan.orbit_radius_m]}
        self._enqueue((record, extras))

    def _enqueue(self, item) -> None:
        try:
            self.queue.put_nowait(item)
            self.queued += 1
        except queue.Full:
            self.dropped += 1

    def put_truth(self, payload: bytes) -> None:
        """One sample of the embedded world's truth as ``usv-sim-world`` publishes it each scan
        (JSON, :data:`runtime.radar_input.DEFAULT_TRUTH_KEY`); called on a Zenoh thread."""
        self._enqueue(({"truth": payload}, None))

    def put_world(self, world_record: dict) -> None:
        """The embedded world's record at the end of the run: its closest approaches, and its
        vessels' tracks where no truth came live (:meth:`put_truth`)."""
        self._enqueue(({"world": world_record}, None))

    # ------------------------------------------------------------ the writer thread
    def _run(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WRITER_NICENESS)
        except (AttributeError, OSError):
            pass
        while True:
            item = self.queue.get()
            time.sleep(WRITE_DELAY_S)   # let the tick that handed it finish
            while item is not None:
                self._write_item(item)
                try:
                    item = self.queue.get_nowait()
                except queue.Empty:
                    break
            if item is None:
                return

    def _write_item(self, item) -> None:
        try:
            self._write(*item)
            self.written += 1
        except Exception as e:   # a bad record must not end the recording of the rest
            self._fail(f"a record could not be recorded: {type(e).__name__}: {e}", stop=False)
        if self._file is not None and self._file.error is not None:
            self._fail(f"recording {self.path or 'file'} stopped: {self._file.error.strerror or self._file.error}; "
                       "the mission goes on")

    def _fail(self, text: str, stop: bool = True) -> None:
        if self.error is None:
            self.error = text
            self.out(text)
        if stop and self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except Exception:
                pass

    def _unix(self, t) -> float:
        """Recording time of mission time ``t``: the wall clock at the first timed record, moved on
        by the mission clock (a simulator at --speedup N records on the vehicle's time)."""
        if t is not None and math.isfinite(t):
            if self._mapping is None:
                self._mapping = (time.time(), float(t))
            self._last_unix = self._mapping[0] + float(t) - self._mapping[1]
        elif self._mapping is None:
            self._last_unix = time.time()
        return self._last_unix

    def _log(self, topic: str, message, unix_s: float) -> None:
        ns = int(unix_s * 1e9)
        if isinstance(message, dict):
            try:   # the C encoder; a non-finite number (no JSON) takes the slow path, to null
                data = json.dumps(message, allow_nan=False, default=_plain, separators=(",", ":")).encode()
            except (ValueError, TypeError):
                try:
                    data = encode_status(message)
                except TypeError:
                    data = json.dumps(message, default=str).encode()
            self.ch[topic].log(data, log_time=ns)
        else:
            self.ch[topic].log(message, log_time=ns)

    def _write(self, record: dict, extras: dict | None) -> None:
        unix = self._unix(record.get("t"))
        if "module" in record:
            self._tick(unix, record, extras or {})
        elif "event" in record:
            self._log(T.LOG, msg.log_message(unix, str(record["event"])), unix)
        elif "mission_start" in record:
            start = dict(record["mission_start"], **(extras or {}))
            self._origin = start.get("origin")
            self._log(T.MISSION, dict(record, mission_start=start), unix)
            self._log(T.SCENE, msg.mission_scene(unix, start), unix)
        elif "summary" in record:
            self._log(T.SUMMARY, record, unix)
        elif "truth" in record:
            self._truth(json.loads(record["truth"]))
        elif "world" in record:
            self._world(record["world"])

    def _tick(self, unix: float, record: dict, extras: dict) -> None:
        self._log(T.STATUS, dict(record, throttle=extras.get("throttle")), unix)
        x, y, heading = record.get("x"), record.get("y"), record.get("heading")
        if x is not None and y is not None and heading is not None:
            self._log(T.POSE, msg.boat_transform(unix, x, y, heading), unix)
            if extras.get("fix") is not None:   # the autopilot's own fix
                self._log(T.FIX, msg.location_fix(unix, *extras["fix"]), unix)
            elif self._origin is not None:
                self._log(T.FIX, msg.location_fix(unix, *cv.enu_to_geodetic(x, y, *self._origin)), unix)
        scan = extras.get("scan")
        if scan is not None and record.get("scan_stamp") is not None and scan.stamp_s != self._last_scan_stamp:
            self._last_scan_stamp = scan.stamp_s
            self._log(T.SCAN, msg.laser_scan(unix, scan), unix)
        if extras.get("image") is not None:
            self._log(T.RADAR_IMAGE, msg.radar_image(unix, extras["image"]), unix)
        reference = extras.get("reference")
        if reference != self._last_reference:
            self._last_reference = reference
            self._log(T.SCENE, msg.reference_scene(unix, reference), unix)
        if record.get("phase") is not None:
            tracks = record.get("tracks") or []
            self._log(T.TRACKS, {"t": record.get("t"), "scan_stamp": record.get("scan_stamp"), "frame": "local ENU",
                                 "tracks": tracks}, unix)
            self._log(T.TRACKS_SCENE, msg.tracks_scene(unix, tracks), unix)

    def _truth(self, sample: dict) -> None:
        unix = self._unix(sample.get("t"))
        self._log(T.WORLD_TRUTH, sample, unix)
        self._log(T.WORLD_OBSTACLES, msg.truth_scene(unix, sample.get("obstacles", [])), unix)
        self.truth_samples += 1

    def _world(self, world: dict) -> None:
        """The closest approaches, and the simulated vessels' true tracks, each sample at its own
        time, when they were not recorded live."""
        if not self.truth_samples:
            samples: dict[float, list] = {}
            for o in world.get("obstacles", []):
                for row in o.get("track", []):
                    samples.setdefault(round(float(row[0]), 1), []).append(
                        {"id": o.get("id"), "x": float(row[1]), "y": float(row[2]),
                         "radius_m": o.get("radius_m", 0.75)})
            for t in sorted(samples):
                self._truth({"t": t, "obstacles": samples[t]})
        closest = {"obstacles": {o.get("id"): o.get("closest_approach") for o in world.get("obstacles", [])},
                   "buoys": {b.get("id"): b.get("closest_approach") for b in world.get("buoys", [])},
                   "scenario": world.get("scenario"), "end_time_s": world.get("end_time_s")}
        self._log(T.WORLD_RECORD, closest, self._unix(world.get("end_time_s")))

    # ------------------------------------------------------------ the end
    def close(self, timeout_s: float = 10.0) -> dict:
        """Write what is queued, finish the file, stop the server; the recording's counts."""
        if not self._closed:
            self._closed = True
            try:
                self.queue.put(None, timeout=timeout_s)
            except queue.Full:
                pass
            self._thread.join(timeout_s)
            self._close_sinks()
        return {"path": None if self.path is None else str(self.path), "queued": self.queued,
                "written": self.written, "dropped": self.dropped, "error": self.error}

    def _close_sinks(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except Exception as e:
                if self.error is None:
                    self.error = f"recording {self.path or 'file'} could not be finished: {e}"
                    self.out(self.error)
        if self._file is not None:
            self._file.close()
        if self.server is not None:
            self.server.stop()
            self.server = None


def open_recording(path: Path | None, live: str | None) -> MissionRecorder | None:
    """The run's recorder (``--record``, ``--foxglove``), or None when neither is asked for;
    :class:`RecordingError` when one cannot start."""
    if path is None and live is None:
        return None
    recorder = MissionRecorder(path, live)
    where = [f"recording to {path}"] if path is not None else []
    where += [f"live view on ws://{live.rpartition(':')[0]}:{recorder.live_port} (Foxglove: open connection)"] if live else []
    print(f"usv-runtime: {'; '.join(where)}")
    return recorder


class TruthFeed:
    """The embedded world's truth into a recorder as it is published: a Zenoh session of its own
    joined to ``endpoint``, subscribed to ``key``; :meth:`close` ends it."""

    def __init__(self, recorder: MissionRecorder, endpoint: str, key: str = DEFAULT_TRUTH_KEY):
        self.session = open_session([endpoint])
        self.subscriber = self.session.declare_subscriber(key, self._on_sample)
        self.recorder = recorder

    def _on_sample(self, sample) -> None:
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                self.recorder.put_truth(sample.payload.to_bytes())
        except Exception:   # never an exception on the Zenoh thread; the end record still has the tracks
            pass

    def close(self) -> None:
        try:
            self.subscriber.undeclare()
        finally:
            self.session.close()


def close_recording(recorder: MissionRecorder | None) -> None:
    """Finish the recording and say what it holds."""
    if recorder is None:
        return
    c = recorder.close()
    if c["path"] is not None:
        print(f"usv-runtime: recorded {c['written']} records to {c['path']}"
              + (f" ({c['dropped']} dropped: the writer fell behind)" if c["dropped"] else "")
              + (f"; {c['error']}" if c["error"] else ""))


def _plain(o):
    """numpy scalars and arrays for :func:`json.dumps`."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _stderr(text: str) -> None:
    print(f"usv-runtime: {text}", file=sys.stderr)
