"""systemd's service notifications (``sd_notify``), for a runtime started by a ``Type=notify``
unit with ``WatchdogSec=`` (examples/usv-runtime.service, docs/supervision.md).

A datagram to ``$NOTIFY_SOCKET`` (a path, or an abstract socket when it starts with ``@``):
``READY=1`` once the runtime has the vehicle in MANUAL, then ``WATCHDOG=1`` from the control
loop, at most one per half ``$WATCHDOG_USEC`` as systemd advises (none before ``READY=1``,
when systemd's watchdog is not running yet, nor without ``$WATCHDOG_USEC``), ``STOPPING=1`` at
shutdown. Without ``$NOTIFY_SOCKET`` nothing is sent. Never raises, never blocks: supervision
must not stop a mission.
"""

from __future__ import annotations

import math
import os
import socket
import time


class Notifier:
    """The notifications of one process; ``environ`` and ``clock`` for tests."""

    def __init__(self, environ=None, clock=time.monotonic):
        env = os.environ if environ is None else environ
        self._clock = clock
        self.address = _address(env.get("NOTIFY_SOCKET", ""))
        self.watchdog_s = _watchdog_s(env)
        """systemd's watchdog timeout (``$WATCHDOG_USEC``) in seconds, None when it sets none."""
        self.min_interval_s = self.watchdog_s / 2 if self.watchdog_s else 0.0
        self.sent: dict[str, int] = {}
        """Messages sent, by their first line (``READY=1`` …)."""
        self.errors = 0
        self._last_watchdog = -math.inf
        self._ready = False
        self._sock = None
        if self.address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)   # a manager that does not read must never stall the tick
            except OSError:
                self.errors += 1

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> bool:
        """Send ``message`` (``KEY=VALUE`` lines); False when there is no socket or it failed."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto(message.encode(), self.address)
        except OSError:   # systemd gone, or its queue full: the mission goes on
            self.errors += 1
            return False
        first = message.split("\n", 1)[0]
        self.sent[first] = self.sent.get(first, 0) + 1
        return True

    def ready(self, status: str = "") -> bool:
        self._ready = True
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        """``WATCHDOG=1`` after :meth:`ready` under a watchdog, unless the last one is younger
        than half its timeout; call it as often as the loop turns."""
        if self._sock is None or not self._ready or self.watchdog_s is None:
            return False
        now = self._clock()
        if now - self._last_watchdog < self.min_interval_s:
            return False
        self._last_watchdog = now
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _address(value: str) -> str | bytes | None:
    if value.startswith("@") and len(value) > 1:
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    return None   # unset, or a kind this runtime does not speak (vsock:)


def _watchdog_s(env) -> float | None:
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
        pid = env.get("WATCHDOG_PID")
        if pid is not None and pid != "" and int(pid) != os.getpid():
            return None   # meant for another process
    except ValueError:
        return None
    return usec / 1e6 if usec > 0 else None
