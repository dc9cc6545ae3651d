"""A recording cut short (the runtime killed, a power cut) is still read by usv-replay: every
complete message recovered, and what was lost said. Real recordings written by the recorder,
cut at many points, and one killed by SIGKILL while it was writing."""

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from runtime.recording.recorder import MissionRecorder
from runtime.recording.replay import ReplayError, read_recording, recover_recording
from test_recording import feed

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    """A whole recording of several chunks, and the chunks' (start, end, messages) from its index."""
    path = tmp_path_factory.mktemp("rec") / "long.mcap"
    recorder = MissionRecorder(path, out=lambda _t: None)
    for _ in range(12):
        feed(recorder, ticks=30, world=False)
        time.sleep(0.02)   # the writer keeps up: nothing dropped
    counts = recorder.close()
    assert counts["dropped"] == 0 and counts["error"] is None
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    table = []
    for c in chunks:   # mcap's own parser counts each chunk's messages
        raw = data[c.chunk_start_offset:c.chunk_start_offset + c.chunk_length]
        n = count_messages(raw, skip_magic=True)
        table.append((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length, n))
    assert len(table) >= 3
    return path, data, table


def count_messages(raw: bytes, skip_magic: bool = False) -> int:
    """Messages mcap's streaming reader gives before the data ends or it trips."""
    n = 0
    try:
        for r in StreamReader(io.BytesIO(raw), skip_magic=skip_magic).records:
            n += isinstance(r, Message)
    except Exception:   # EndOfFile, RecordLengthLimitExceeded …: the end of what it can read
        pass
    return n


def test_a_whole_recording_reads_as_before(long_recording):
    path, _data, table = long_recording
    rec = read_recording(path)
    assert rec.cut is None and sum(rec.counts.values()) == sum(n for *_, n in table)


def test_a_recording_cut_anywhere_gives_every_message_of_its_complete_chunks(long_recording, tmp_path):
    _path, data, table = long_recording
    for i, (start, end, n) in enumerate(table):
        before = sum(m for *_, m in table[:i])
        for cut_at, label in ((end, "after chunk"), (start + (end - start) // 2, "inside chunk"), (start + 20, "its header")):
            cut = tmp_path / f"cut-{cut_at}.mcap"
            cut.write_bytes(data[:cut_at])
            rec = recover_recording(cut)
            got = rec.cut
            assert got is not None and not got["summary"], label
            if label == "after chunk":   # nothing lost but the index (message index records of it too)
                assert got["messages"] == before + n and got["tail_bytes"] < 200, (label, got)
            else:                        # the complete chunks, and as much of this one as decompresses
                assert before <= got["messages"] <= before + n, (label, got)
                assert got["tail_bytes"] == cut_at - start, (label, got)
            assert len(rec.status) == rec.counts["/usv/status"]
            if got["messages"]:   # the mission start is the first message: usv-replay reads it like a whole one
                assert read_recording(cut).counts == rec.counts and rec.mission is not None
            else:
                with pytest.raises(ReplayError, match="truncated or corrupt"):
                    read_recording(cut)


def test_usv_replay_of_a_recording_killed_while_writing_says_what_was_lost(tmp_path):
    """The recorder writing in a process of its own, SIGKILLed mid-chunk: usv-replay exits 0, draws
    the chart and warns how many messages it recovered and how many bytes at the tail were cut."""
    path = tmp_path / "killed.mcap"
    writer = (f"import sys, time; sys.path.insert(0, {str(ROOT / 'tests')!r})\n"
              "from runtime.recording.recorder import MissionRecorder\n"
              "from test_recording import feed\n"
              f"r = MissionRecorder({str(path)!r}, out=lambda t: None)\n"
              "while True:\n    feed(r, ticks=30, world=False); time.sleep(0.02)\n")
    proc = subprocess.Popen([sys.executable, "-c", writer], cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 60_000):
            time.sleep(0.05)
        time.sleep(0.3)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    data = path.read_bytes()
    with pytest.raises(Exception):   # what usv-replay used to do: give up
        with open(path, "rb") as f:
            list(make_reader(f).iter_messages())
    streamed = count_messages(data)  # mcap's streaming reader: the messages before it trips
    rec = recover_recording(path)
    assert rec.cut["messages"] >= streamed > 0 and not rec.cut["summary"]
    assert rec.cut["read_bytes"] + rec.cut["tail_bytes"] == len(data)
    torn = data.rfind(b"\x06" + b"\xff" * 8)   # the chunk the writer was filling: its length not yet written
    if torn > 0:
        assert rec.cut["tail_bytes"] == len(data) - torn
    proc = subprocess.run([sys.executable, "-m", "runtime.recording.replay", str(path), "--json"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["ticks"] == rec.counts["/usv/status"] and summary["cut"] == rec.cut
    warning = proc.stderr.strip()
    assert "Traceback" not in warning and warning.startswith("usv-replay: warning: ") and len(warning.splitlines()) == 1
    assert f"recovered {rec.cut['messages']} messages" in warning and "no summary or index" in warning
    assert f"{rec.cut['tail_bytes']:,} of its {len(data):,} bytes" in warning
    assert (tmp_path / "killed.png").read_bytes()[:4] == b"\x89PNG"
