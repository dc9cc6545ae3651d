"""A MAVLink telemetry log (``.tlog``) of the runtime's link, as MAVProxy and Mission Planner write
one: every packet, sent or received, as an 8-byte big-endian count of microseconds since the Unix
epoch followed by the packet's bytes. pymavlink, MAVProxy, Mission Planner, QGroundControl and
MAVExplorer read it (``mavlogdump.py run.tlog``).

A write that fails (disk full, card pulled) ends the telemetry log, not the mission: the error
is kept for the runner to say once.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path


class TelemetryLog:
    def __init__(self, path: Path, clock=time.time):
        self.path, self.clock = Path(path), clock
        self._file = open(self.path, "ab")
        self.packets = 0
        self.error: OSError | None = None

    @classmethod
    def of(cls, conn, path: Path | None) -> "TelemetryLog | None":
        """A telemetry log of every packet pymavlink sends on ``conn`` (its ``send_callback``; the
        link writes what it receives), or None without ``path``."""
        if path is None:
            return None
        tlog = cls(path)
        conn.mav.set_send_callback(lambda msg: tlog.write(msg.get_msgbuf()))
        return tlog

    def write(self, packet: bytes) -> None:
        if self._file is None or not packet:
            return
        try:
            self._file.write(struct.pack(">Q", int(self.clock() * 1e6)) + bytes(packet))
            self.packets += 1
        except OSError as e:
            self.error = e
            self.close()

    def close(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError as e:
                self.error = self.error or e
