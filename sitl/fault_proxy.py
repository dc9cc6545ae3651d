"""A fault-injecting UDP proxy for MAVLink links (``usv-fault-proxy``).

Sits between an autopilot that sends to a UDP port and a ground station or runtime that
listens on another; every datagram (one MAVLink packet each, as pymavlink and ArduPilot send
them over UDP) in either direction goes through the same fault model:

==============  ==========================================================================
fault           effect on each datagram
==============  ==========================================================================
``drop``        lost with this probability
``delay``       held for ``delay ± jitter`` (uniform); a jitter larger than the gap between
                packets reorders them, as a congested radio link does
``duplicate``   delivered twice with this probability (the copy 0–jitter later)
``reorder``     with this probability held back one extra ``delay + jitter``, so that the
                packets behind it overtake it
``cut``         windows (start, duration) during which nothing passes either way
==============  ==========================================================================

Times are on the *proxy clock*: wall seconds × ``time_scale``. With the embedded
simulator at ``--speedup N`` the runtime passes ``time_scale = N``, so that delays and
cuts are in vehicle seconds and mean what they would on a real boat at 1×.

    usv-fault-proxy --listen 127.0.0.1:14550 --forward 127.0.0.1:14551 \
        --faults drop=0.1,delay_ms=100,jitter_ms=50,cut=60+5

(the autopilot sends to 14550; the runtime listens on ``udpin:127.0.0.1:14551``).
"""

from __future__ import annotations

import argparse
import heapq
import math
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LinkFaults:
    """The fault model (probabilities in [0, 1], times in proxy-clock seconds)."""

    drop: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    cuts: list[tuple[float, float]] = field(default_factory=list)
    """(start, duration) windows, seconds since the proxy started."""
    seed: int = 0

    KEYS = {"drop": "drop", "loss": "drop", "delay_ms": "delay_s", "jitter_ms": "jitter_s", "dup": "duplicate",
            "duplicate": "duplicate", "reorder": "reorder", "cut": "cuts", "seed": "seed"}

    @classmethod
    def parse(cls, text: str) -> "LinkFaults":
        """``drop=0.1,delay_ms=100,jitter_ms=50,duplicate=0.01,reorder=0.01,cut=60+5,cut=120+2,seed=3``."""
        faults = cls()
        for item in filter(None, (t.strip() for t in text.split(","))):
            key, sep, value = item.partition("=")
            key = key.strip().lower()
            if not sep or key not in cls.KEYS:
                raise ValueError(f"link fault {item!r}: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(sorted(cls.KEYS))}")
            attr = cls.KEYS[key]
            try:
                if attr == "cuts":
                    start, _, duration = value.partition("+")
                    window = (float(start), float(duration))
                    if not (window[0] >= 0 and window[1] > 0 and all(map(math.isfinite, window))):
                        raise ValueError
                    faults.cuts.append(window)
                elif attr == "seed":
                    faults.seed = int(value)
                else:
                    v = float(value) / (1000.0 if key.endswith("_ms") else 1.0)
                    if not math.isfinite(v) or v < 0 or (attr in ("drop", "duplicate", "reorder") and v > 1):
                        raise ValueError
                    setattr(faults, attr, v)
            except ValueError:
                expect = "START+DURATION seconds" if attr == "cuts" else (
                    "an integer" if attr == "seed" else "a probability in [0, 1]"
                    if attr in ("drop", "duplicate", "reorder") else "a non-negative number")
                raise ValueError(f"link fault {item!r}: {key} expects {expect}") from None
        return faults

    def describe(self) -> str:
        parts = [f"drop {self.drop:.0%}"] if self.drop else []
        if self.delay_s or self.jitter_s:
            parts.append(f"delay {self.delay_s * 1e3:.0f} ± {self.jitter_s * 1e3:.0f} ms")
        if self.duplicate:
            parts.append(f"duplicate {self.duplicate:.0%}")
        if self.reorder:
            parts.append(f"reorder {self.reorder:.0%}")
        parts += [f"cut {s:g}+{d:g} s" for s, d in self.cuts]
        return ", ".join(parts) or "no faults"


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (a pymavlink ``udpin:``/``udpout:``/``udp:`` prefix is accepted and ignored)."""
    for prefix in ("udpin:", "udpout:", "udp:"):
        if text.startswith(prefix):
            text = text[len(prefix):]
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


class FaultProxy:
    """Vehicle → ``listen`` → (faults) → ``forward`` → runtime, and the replies back.

    The vehicle's address is learnt from its first datagram (as a ``udpin`` endpoint does);
    the runtime sees every datagram coming from one socket of the proxy and answers to it.
    """

    def __init__(self, listen: tuple[str, int], forward: tuple[str, int], faults: LinkFaults | None = None,
                 time_scale: float = 1.0, clock=time.monotonic):
        self.faults = faults or LinkFaults()
        self.time_scale = float(time_scale)
        self.clock = clock
        self.rng = np.random.default_rng(self.faults.seed)
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(listen)
        self.runtime_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.runtime_side.bind((listen[0], 0))
        self.forward = forward
        self.vehicle_addr: tuple[str, int] | None = None
        self._queue: list = []
        self._seq = 0
        self._manual_cut_until = -math.inf
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0 = self.clock()
        self.stats = {d: {"received": 0, "delivered": 0, "dropped": 0, "cut": 0, "duplicated": 0, "reordered": 0}
                      for d in ("to_runtime", "to_vehicle")}

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """Proxy-clock seconds since start."""
        return (self.clock() - self.t0) * self.time_scale

    def cut(self, duration_s: float) -> None:
        """Cut the link now for ``duration_s`` proxy-clock seconds."""
        with self._lock:
            self._manual_cut_until = self.now() + duration_s

    def is_cut(self, t: float | None = None) -> bool:
        t = self.now() if t is None else t
        return t < self._manual_cut_until or any(s <= t < s + d for s, d in self.faults.cuts)

    # ------------------------------------------------------------------ the fault model
    def _admit(self, data: bytes, direction: str) -> None:
        """Apply the fault model to one datagram: schedule zero, one or two deliveries."""
        f, st = self.faults, self.stats[direction]
        st["received"] += 1
        t = self.now()
        if self.is_cut(t):
            st["cut"] += 1
            return
        if f.drop and self.rng.random() < f.drop:
            st["dropped"] += 1
            return
        delay = f.delay_s + (self.rng.uniform(-f.jitter_s, f.jitter_s) if f.jitter_s else 0.0)
        if f.reorder and self.rng.random() < f.reorder:
            delay += f.delay_s + f.jitter_s + 0.02
            st["reordered"] += 1
        self._schedule(t + max(delay, 0.0), data, direction)
        if f.duplicate and self.rng.random() < f.duplicate:
            st["duplicated"] += 1
            self._schedule(t + max(delay, 0.0) + self.rng.uniform(0.0, f.jitter_s or 0.01), data, direction)

    def _schedule(self, due: float, data: bytes, direction: str) -> None:
        with self._lock:
            heapq.heappush(self._queue, (due, self._seq, data, direction))
            self._seq += 1

    def _deliver_due(self) -> float | None:
        """Send what is due; returns the proxy-clock time of the next delivery (None: nothing queued)."""
        while True:
            with self._lock:
                if not self._queue:
                    return None
                due, _seq, data, direction = self._queue[0]
                if due > self.now():
                    return due
                heapq.heappop(self._queue)
            if self.is_cut():   # a packet in flight when the link goes down is lost too
                self.stats[direction]["cut"] += 1
                continue
            try:
                if direction == "to_runtime":
                    self.runtime_side.sendto(data, self.forward)
                elif self.vehicle_addr is not None:
                    self.vehicle_side.sendto(data, self.vehicle_addr)
                self.stats[direction]["delivered"] += 1
            except OSError:    # the peer's port is closed (a restarting runtime): the datagram is lost
                self.stats[direction]["dropped"] += 1

    # ------------------------------------------------------------------ the loop
    def serve_once(self, max_wait_s: float = 0.05) -> None:
        nxt = self._deliver_due()
        wait = max_wait_s if nxt is None else min(max_wait_s, max(0.0, (nxt - self.now()) / self.time_scale))
        ready, _, _ = select.select([self.vehicle_side, self.runtime_side], [], [], wait)
        for sock in ready:
            try:
                data, addr = sock.recvfrom(65535)
            except OSError:       # ICMP port unreachable from a peer that went away
                continue
            if sock is self.vehicle_side:
                self.vehicle_addr = addr
                self._admit(data, "to_runtime")
            else:
                self._admit(data, "to_vehicle")
        self._deliver_due()

    def run(self) -> None:
        while not self._stop.is_set():
            self.serve_once()

    def start(self) -> "FaultProxy":
        self._thread = threading.Thread(target=self.run, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.vehicle_side.close()
        self.runtime_side.close()

    def summary(self) -> str:
        parts = []
        for direction, st in self.stats.items():
            parts.append(f"{direction.replace('_', ' ')}: {st['received']} in, {st['delivered']} out, "
                         f"{st['dropped']} dropped, {st['cut']} cut, {st['duplicated']} duplicated, "
                         f"{st['reordered']} reordered")
        return "; ".join(parts)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--check"]:   # usv-fault-proxy --check SPEC: parse only (the runtime's pre-flight check)
        try:
            print(LinkFaults.parse(argv[1] if len(argv) > 1 else "").describe())
            return 0
        except ValueError as e:
            print(f"--link-faults: {e}", file=sys.stderr)
            return 2
    ap = argparse.ArgumentParser(prog="usv-fault-proxy", description=__doc__.split("\n\n")[0],
                                 epilog="faults: " + ", ".join(sorted(LinkFaults.KEYS)))
    ap.add_argument("--listen", required=True, help="HOST:PORT the autopilot sends to")
    ap.add_argument("--forward", required=True, help="HOST:PORT the runtime listens on")
    ap.add_argument("--faults", default="", help="e.g. drop=0.1,delay_ms=100,jitter_ms=50,cut=60+5")
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="proxy-clock seconds per wall second (the simulator's speed-up; default 1)")
    ap.add_argument("--report-every", type=float, default=0.0, help="print the counters every N wall seconds")
    args = ap.parse_args(argv)
    try:
        faults = LinkFaults.parse(args.faults)
        listen, forward = parse_address(args.listen), parse_address(args.forward)
        if not args.time_scale > 0:
            raise ValueError(f"--time-scale must be positive, got {args.time_scale}")
        proxy = FaultProxy(listen, forward, faults, time_scale=args.time_scale)
    except (ValueError, OSError) as e:
        print(f"usv-fault-proxy: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"usv-fault-proxy: {args.listen} -> {args.forward}: {faults.describe()} (time scale {args.time_scale:g})",
          flush=True)
    last_report = time.monotonic()
    try:
        while not stop.is_set():
            proxy.serve_once()
            if args.report_every and time.monotonic() - last_report >= args.report_every:
                last_report = time.monotonic()
                print(f"usv-fault-proxy: {proxy.summary()}", flush=True)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        print(f"usv-fault-proxy: {proxy.summary()}", flush=True)
        proxy.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
