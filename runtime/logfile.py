"""The runtime's JSON-lines log (``--log``): one record a line, appended, and on the disk
(``fsync``) at every record that is not a tick (an event, the mission start, the summary), so
``--resume`` finds the mission start and the last event after a power cut. Tick records are
handed to the operating system at once and synced at most :data:`TICK_SYNC_S` apart: a power
cut loses at most that much of the ticks' progress.

A write error (a full disk, a pulled card, a read-only remount) raises :class:`LogFileError`
once, naming the file and the reason; the part of the record that did get written is cut off
again, so the file ends with a whole line; later writes are ignored, and what was written
before stays on the disk.
"""

from __future__ import annotations

import errno
import json
import os
import time
from pathlib import Path

from runtime.settings import EXIT_OUTPUT

__all__ = ["EXIT_OUTPUT", "LogFile", "LogFileError", "check_log_path"]

TICK_SYNC_S = 1.0
"""Wall seconds between syncs of tick records."""
MIN_FREE_BYTES = 16 * 2**20
"""Refuse to start a log on a disk with less free space (a tick's record is ~1 kB: ~9 MB per
30 min at 5 Hz)."""


class LogFileError(Exception):
    """The log cannot be opened or written: its path and the reason in the message; ``errno``
    the operating system's error number."""

    def __init__(self, errno_: int | None, text: str):
        super().__init__(text)
        self.errno = errno_


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


class LogFile:
    """An open ``--log`` file. :meth:`record` writes one record; :meth:`write` and :meth:`flush`
    take text as a file object does (the preflight's record)."""

    def __init__(self, path: Path | str, tick_sync_s: float = TICK_SYNC_S, clock=time.monotonic):
        self.path, self.tick_sync_s, self._clock = Path(path), tick_sync_s, clock
        self.error: LogFileError | None = None
        """The write error that stopped the log, once one did."""
        self.fsyncs = 0
        self._synced = clock()
        created = not self.path.exists()
        try:
            self._f = open(self.path, "ab", buffering=0)   # unbuffered: nothing left to write at close
        except OSError as e:
            raise LogFileError(e.errno, f"cannot write the log {self.path}: {_reason(e)}") from None
        try:
            self._size = os.fstat(self._f.fileno()).st_size
            if self._size > 0 and not _ends_with_newline(self.path):
                self._write_all(b"\n")   # a line torn by a power cut stays a line of its own (skipped on resume)
                self._size += 1
            _sync(self._f.fileno())
            if created:   # the new name on the disk too
                _fsync_dir(self.path.parent)
        except OSError as e:
            self._f.close()
            raise LogFileError(e.errno, f"cannot write the log {self.path}: {_reason(e)}") from None

    def record(self, record: dict, sync: bool | None = None) -> None:
        """One record as a JSON line (standard JSON: a non-finite number must have been made null);
        on the disk before it returns when ``sync`` (default: any record but a tick's)."""
        self.write(json.dumps(record, allow_nan=False) + "\n", sync="module" not in record if sync is None else sync)

    def write(self, text: str, sync: bool = True) -> None:
        """``text`` appended and flushed; synced when ``sync``, or when the last sync is
        ``tick_sync_s`` old."""
        if self.error is not None:
            return
        data = text.encode("utf-8")
        try:
            self._write_all(data)
            self._size += len(data)
            now = self._clock()
            if sync or now - self._synced >= self.tick_sync_s:
                _sync(self._f.fileno())
                self.fsyncs, self._synced = self.fsyncs + 1, now
        except OSError as e:
            self.error = LogFileError(e.errno, f"cannot write the log {self.path}: {_reason(e)}")
            try:
                os.ftruncate(self._f.fileno(), self._size)   # no half record left at the end
            except OSError:
                pass
            raise self.error from None

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:   # a short write (the disk filling) is followed by the write that fails
            view = view[self._f.write(view):]

    def flush(self) -> None:
        """Nothing to do: :meth:`write` flushes (and syncs) already."""

    def close(self) -> None:
        try:
            self._f.close()
        except OSError:   # the error, if any, was raised by the write that met it
            pass


def _sync(fd: int) -> None:
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno != errno.EINVAL:   # EINVAL: a pipe or device that has nothing to sync
            raise


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        _sync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_log_path(path: Path | str) -> None:
    """Raise :class:`LogFileError` when ``path`` cannot be a log: its folder missing, not
    writable, or its disk (nearly) full. Creates the file, as the run would."""
    path = Path(path)
    if not path.parent.is_dir():
        raise LogFileError(2, f"cannot write the log {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise LogFileError(21, f"cannot write the log {path}: it is a folder")
    LogFile(path).close()
    try:
        free = os.statvfs(path.parent)
    except OSError:
        return
    free_bytes = free.f_bavail * free.f_frsize
    if path.is_file() and free.f_blocks > 0 and free_bytes < MIN_FREE_BYTES:
        raise LogFileError(28, f"cannot write the log {path}: {free_bytes / 2**20:.1f} MB free on its disk "
                               f"(at least {MIN_FREE_BYTES // 2**20} MB needed)")
