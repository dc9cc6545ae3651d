"""The JSON-lines log (runtime/logfile.py): on the disk at every event, a torn last line kept
apart and skipped by --resume, a write error raised once with the file and the reason."""

import errno
import json
import os

import pytest

from runtime import logfile as L
from runtime.logfile import LogFile, LogFileError, check_log_path
from runtime.resume import read_resume_state

SHA = "ab" * 32


def tick(t, theta):
    return {"t": t, "module": "circle", "x": 1.0, "y": 2.0, "progress": {"phase": "circle", "theta_total": theta}}


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture
def fsyncs(monkeypatch):
    """The file descriptors os.fsync was called on, in order."""
    calls, real = [], os.fsync

    def counting(fd):
        calls.append(fd)
        real(fd)
    monkeypatch.setattr(L.os, "fsync", counting)
    return calls


def test_every_event_is_synced_and_ticks_at_most_once_a_second(tmp_path, fsyncs):
    clock = Clock()
    log = LogFile(tmp_path / "run.jsonl", tick_sync_s=1.0, clock=clock)
    fd = log._f.fileno()
    opened = len(fsyncs)   # the file, and its folder (a new file's name)
    assert opened == 2
    log.record({"t": 0.0, "mission_start": {"origin": [0, 0], "home_xy": [0, 0], "mission_sha256": SHA}})
    assert fsyncs[opened:] == [fd]
    for k in range(7):   # 7 ticks 0.125 s apart: none is synced on its own
        clock.now += 0.125
        log.record(tick(0.125 * k, 0.0))
    assert fsyncs[opened:] == [fd]
    clock.now += 0.125   # 1.0 s after the last sync: this tick is synced
    log.record(tick(1.0, 0.0))
    log.record({"t": 1.0, "event": "circle -> avoid"})
    assert fsyncs[opened:] == [fd, fd, fd]
    log.close()
    lines = (tmp_path / "run.jsonl").read_text().splitlines()
    assert len(lines) == 10 and all(json.loads(line) for line in lines)


def test_a_torn_last_line_is_kept_apart_and_resume_skips_it(tmp_path):
    path = tmp_path / "run.jsonl"
    log = LogFile(path)
    log.record({"t": 0.0, "mission_start": {"origin": [22.0, 113.0], "home_xy": [0.0, 0.0], "mission_sha256": SHA}})
    log.record(tick(5.0, 1.25))
    log.close()
    with open(path, "a") as f:   # a power cut in the middle of the next tick's line
        f.write(json.dumps(tick(5.2, 1.5))[:40])
    assert read_resume_state(path, SHA)["progress"]["theta_total"] == 1.25   # the torn line skipped
    again = LogFile(path)        # the resumed run appends
    again.record({"t": None, "event": "resuming"})
    again.close()
    lines = path.read_text().split("\n")
    assert lines[-1] == "" and json.loads(lines[-2]) == {"t": None, "event": "resuming"}
    assert len(lines[2]) == 40   # the torn line alone on its line
    assert read_resume_state(path, SHA)["progress"]["theta_total"] == 1.25


def test_a_full_disk_raises_once_naming_the_file_and_keeps_what_was_written(tmp_path):
    log = LogFile("/dev/full")   # every write: ENOSPC
    with pytest.raises(LogFileError) as e:
        log.record({"t": 0.0, "event": "vehicle system 1 found"})
    assert e.value.errno == errno.ENOSPC
    assert str(e.value) == "cannot write the log /dev/full: No space left on device"
    log.record({"t": 0.2, "event": "shutdown"})   # later records: ignored, not raised
    assert log.error is e.value
    log.close()


class Filling:
    """A real file on a disk that fills after ``room`` bytes: the write that reaches it is short,
    the next raises ENOSPC, as the kernel does."""

    def __init__(self, path, room):
        self.f, self.room = open(path, "ab", buffering=0), room

    def write(self, data):
        left = self.room - os.fstat(self.f.fileno()).st_size
        if left <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.f.write(bytes(data[:left]))

    def fileno(self):
        return self.f.fileno()

    def close(self):
        self.f.close()


def test_a_disk_that_fills_mid_record_leaves_the_records_before_it_whole(tmp_path):
    path = tmp_path / "run.jsonl"
    log = LogFile(path)
    line = (json.dumps(tick(0.0, 0.0)) + "\n").encode()
    log._f.close()
    log._f = Filling(path, room=3 * len(line) + 10)   # the fourth record: 10 bytes, then ENOSPC
    for _ in range(3):
        log.record(tick(0.0, 0.0))
    with pytest.raises(LogFileError, match="No space left on device"):
        log.record(tick(0.0, 0.0))
    log.close()
    assert path.read_bytes() == 3 * line   # the 10 bytes of the torn record cut off again


def test_check_log_path_names_what_is_wrong(tmp_path):
    with pytest.raises(LogFileError, match=r"folder /nonexistent-dir does not exist"):
        check_log_path("/nonexistent-dir/run.jsonl")
    with pytest.raises(LogFileError, match=r"it is a folder"):
        check_log_path(tmp_path)
    check_log_path(tmp_path / "ok.jsonl")
    assert (tmp_path / "ok.jsonl").read_bytes() == b""
