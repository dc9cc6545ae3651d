"""The mock autopilot's imperative shell: pymavlink endpoints, pacing, the physics loop, logging.

:class:`MockAutopilot` owns the pymavlink connections (one per ``--out`` / ``--listen``
endpoint; system 1, component 1, MAVLink 2, ardupilotmega), receives from all of them without
blocking, steps the :class:`~sitl.autopilot_vehicle.Vehicle` at a fixed physics rate (50 Hz of
simulation time by default) with the simulation clock running ``SIM_SPEEDUP`` × wall time,
and sends what the core returns. With a signing key it signs everything it sends and refuses
incoming packets without a valid MAVLink 2 signature (:mod:`runtime.signing`), with ArduPilot's
timestamp rules: a stream's timestamps must increase, a new stream may lag the vehicle's own
timestamp by at most 60 s (``mavlink_signature_check``), and the vehicle's own timestamp is
raised to its UTC, the simulated GPS time its SYSTEM_TIME reports
(``GCS_MAVLINK::update_signing_timestamp``, called from ``AP_RTC::set_utc_usec``).
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from typing import Any

from runtime.signing import SIGNATURE_INVALID, enable_signing, raise_timestamp, rtc_signing_timestamp
from sitl.autopilot_telemetry import Out
from sitl.autopilot_vehicle import Vehicle

_PREFIXES = ("udp:", "udpin:", "udpout:", "udpbcast:", "tcp:", "tcpin:", "serial:", "/", "com", "COM")


def normalise_endpoint(conn: str, listen: bool) -> str:
    """``host:port`` without a scheme: ``udpout:`` for ``--out``, ``udpin:`` for ``--listen``.

    A bare port is 127.0.0.1 for ``--out`` and all interfaces for ``--listen``.
    """
    conn = conn.strip()
    if conn.startswith(_PREFIXES):
        return conn
    if conn.isdigit():
        conn = f"0.0.0.0:{conn}" if listen else f"127.0.0.1:{conn}"
    return ("udpin:" if listen else "udpout:") + conn


class MockAutopilot:
    """The imperative shell: pymavlink endpoints, pacing, the physics loop, logging."""

    def __init__(self, vehicle: Vehicle, endpoints: list[str], physics_hz: float = 50.0,
                 duration_s: float | None = None, log_path: str | None = None, out=print,
                 max_lag_s: float = 0.25, signing_key: bytes | None = None):
        if not endpoints:
            raise ValueError("at least one endpoint (--out or --listen) is needed")
        self.vehicle = vehicle
        self.endpoint_names = list(endpoints)
        self.dt_s = 1.0 / physics_hz
        self.duration_s = duration_s
        self.log_path = log_path
        self.out = out
        self.max_lag_s = max_lag_s
        self.conns: list[Any] = []
        self.stop_requested = False
        self.lag_dropped_s = 0.0
        self._log = None
        self._announced_gcs = False
        self._last_tcp_check = 0.0
        self.signing_key = signing_key
        """MAVLink 2 signing key: sign everything, refuse what is not signed with it (runtime/signing.py)."""
        self._announced_refused = False

    # -------------------------------------------------------------- connections
    def open(self) -> None:
        os.environ.setdefault("MAVLINK20", "1")   # MAVLink 2 framing from pymavlink.mavutil
        from pymavlink import mavutil
        self._mavutil = mavutil
        for name in self.endpoint_names:
            conn = mavutil.mavlink_connection(name, source_system=self.vehicle.sysid,
                                              source_component=self.vehicle.compid, dialect="ardupilotmega",
                                              autoreconnect=True)
            conn.mav.robust_parsing = True
            if self.signing_key is not None:   # as ArduPilot once a key is set: RADIO_STATUS/RADIO pass unsigned
                enable_signing(conn, self.signing_key, clock=self._utc_s, stay_ahead=False)
            self.conns.append(conn)
            self.vehicle.link(len(self.conns) - 1)   # stream to every endpoint from the start
        if self.log_path:
            self._log = open(self.log_path, "ab")

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.close()
            except Exception:
                pass
        self.conns = []
        if self._log:
            self._log.close()
            self._log = None

    def _log_buf(self, buf: bytes) -> None:
        if self._log and buf:
            self._log.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def send(self, outs: list[Out]) -> None:
        for link, msg in outs:
            targets = range(len(self.conns)) if link is None else [link]
            logged = False
            for i in targets:
                conn = self.conns[i]
                try:
                    conn.mav.send(msg)
                except Exception:
                    continue
                if not logged:
                    logged = True
                    self._log_buf(msg.get_msgbuf())

    def _check_tcp_clients(self) -> None:
        """pymavlink's tcpin never notices a client that hung up: reset it so the next one can connect."""
        mavtcpin = getattr(self._mavutil, "mavtcpin", None)
        for conn in self.conns:
            if mavtcpin is None or not isinstance(conn, mavtcpin) or conn.port is None:
                continue
            try:
                data = conn.port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if data == b"":
                try:
                    conn.port.close()
                except OSError:
                    pass
                conn.port = None
                conn.fd = conn.listen.fileno()

    def _utc_s(self) -> float:
        """The vehicle's UTC: its simulated GPS time, as its SYSTEM_TIME reports it."""
        return self.vehicle.unix_start_s + self.vehicle.time_s

    def _follow_rtc(self) -> None:
        """ArduPilot's ``update_signing_timestamp``: the signing timestamp is never behind the RTC
        (whole seconds), as each GPS time update sets it (``AP_RTC::set_utc_usec``)."""
        if self.signing_key is not None:
            ts = rtc_signing_timestamp(int(self._utc_s() * 1e6))
            for conn in self.conns:
                raise_timestamp(conn.mav, ts)

    def receive(self) -> int:
        n = 0
        self._follow_rtc()
        for link, conn in enumerate(self.conns):
            for _ in range(200):
                try:
                    msg = conn.recv_msg()
                except Exception:
                    self.vehicle.stats["bad_data"] += 1
                    break
                if msg is None:
                    break
                n += 1
                if msg.get_type() == "BAD_DATA" and getattr(msg, "reason", None) == SIGNATURE_INVALID:
                    self.vehicle.stats["refused_signature"] += 1   # unsigned, wrongly signed or replayed
                    if not self._announced_refused:
                        self._announced_refused = True
                        self.out(f"usv-mock-autopilot: refused a packet without a valid signature on "
                                 f"{self.endpoint_names[link]} (signing is on; counted, not announced again)")
                    continue
                if msg.get_type() != "BAD_DATA":
                    self._log_buf(msg.get_msgbuf())
                self.send(self.vehicle.handle(msg, link))
                if not self._announced_gcs and self.vehicle.first_gcs_heartbeat is not None:
                    self._announced_gcs = True
                    sysid, compid, lk = self.vehicle.first_gcs_heartbeat
                    self.out(f"usv-mock-autopilot: GCS heartbeat from system {sysid} component {compid} "
                             f"on {self.endpoint_names[lk]}")
        return n

    def _fds(self) -> list[int]:
        fds = []
        for conn in self.conns:
            fd = getattr(conn, "fd", None)
            if isinstance(fd, int) and fd >= 0:
                fds.append(fd)
        return fds

    # -------------------------------------------------------------- the loop
    def run(self) -> int:
        v = self.vehicle
        last = time.monotonic()
        budget = 0.0
        while not self.stop_requested:
            now = time.monotonic()
            budget += (now - last) * v.speedup
            last = now
            self.receive()
            if now - self._last_tcp_check > 0.5:
                self._last_tcp_check = now
                self._check_tcp_clients()
            max_budget = max(self.max_lag_s * v.speedup, 4 * self.dt_s)
            if budget > max_budget:          # fell behind: run slower than asked instead of jumping
                self.lag_dropped_s += budget - max_budget
                budget = max_budget
            while budget >= self.dt_s and not self.stop_requested:
                self.send(v.step(self.dt_s))
                budget -= self.dt_s
                if self.duration_s is not None and v.time_s >= self.duration_s:
                    self.stop_requested = True
            wait = max(0.0, (self.dt_s - budget) / max(v.speedup, 1e-6))
            fds = self._fds()
            try:
                if fds:
                    select.select(fds, [], [], min(wait, 0.05))
                else:
                    time.sleep(min(wait, 0.05))
            except (OSError, ValueError):
                time.sleep(min(wait, 0.01))
        return 0
