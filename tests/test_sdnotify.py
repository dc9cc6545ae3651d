"""systemd notifications (runtime/sdnotify.py) to a real AF_UNIX datagram socket standing in for
systemd's $NOTIFY_SOCKET, alone and from a real run against the mock autopilot."""

import os
import socket
import statistics
import threading
import time

import pytest

from runtime.sdnotify import Notifier
from runtime.settings import EXIT_MISSION_TIMEOUT


class FakeSystemd:
    """A datagram socket bound where systemd's would be; ``abstract``: in the abstract namespace."""

    def __init__(self, tmp_path, abstract=False):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        if abstract:
            name = f"usv-test-{os.getpid()}-{time.monotonic_ns()}"
            self.sock.bind("\0" + name)
            self.env_value = "@" + name
        else:
            path = str(tmp_path / "notify.sock")
            self.sock.bind(path)
            self.env_value = path
        self.sock.settimeout(0.0)
        self.got: list[tuple[float, str]] = []
        self._reader = None

    def drain(self) -> list[tuple[float, str]]:
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return self.got
            self.got.append((time.monotonic(), data.decode()))

    def listen(self):
        """Receive on a thread as systemd does, each message stamped when it arrives."""
        self.sock.settimeout(0.2)
        self._stop = threading.Event()

        def run():
            while not self._stop.is_set():
                try:
                    self.got.append((time.monotonic(), self.sock.recv(4096).decode()))
                except TimeoutError:
                    pass
        self._reader = threading.Thread(target=run, daemon=True)
        self._reader.start()

    def close(self):
        if self._reader is not None:
            self._stop.set()
            self._reader.join(2)
        self.sock.close()


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


@pytest.mark.parametrize("abstract", [False, True])
def test_ready_watchdog_and_stopping_reach_the_socket(tmp_path, abstract):
    systemd = FakeSystemd(tmp_path, abstract)
    clock = Clock()
    n = Notifier({"NOTIFY_SOCKET": systemd.env_value, "WATCHDOG_USEC": "2000000"}, clock=clock)
    assert n.enabled and n.watchdog_s == 2.0
    assert not n.watchdog()   # before READY=1 systemd's watchdog is not running: nothing sent
    assert n.ready("flying m.yaml") and n.watchdog()
    clock.now = 1.0
    assert n.watchdog() and n.stopping()
    assert [m for _, m in systemd.drain()] == ["READY=1\nSTATUS=flying m.yaml", "WATCHDOG=1", "WATCHDOG=1",
                                              "STOPPING=1"]
    systemd.close()


def test_watchdog_pings_are_limited_to_half_the_timeout():
    clock, sent = Clock(), []
    n = Notifier({"NOTIFY_SOCKET": "/nonexistent/notify.sock", "WATCHDOG_USEC": "1000000"}, clock=clock)
    n.notify = lambda message: sent.append((clock.now, message)) or True
    assert n.watchdog_s == 1.0 and n.min_interval_s == 0.5
    n.ready()
    sent.clear()
    for k in range(26):          # a tick every 0.2 s for 5 s
        clock.now = 0.2 * k
        n.watchdog()
    # at most one per 0.5 s, each at the first tick after it: 0, 0.6, 1.2, … 4.8 s
    assert [round(t, 6) for t, _ in sent] == [round(0.6 * i, 6) for i in range(9)]


def test_a_manager_that_does_not_read_never_stalls_the_sender(tmp_path):
    systemd = FakeSystemd(tmp_path)   # bound, never read: its queue fills after a few datagrams
    n = Notifier({"NOTIFY_SOCKET": systemd.env_value})
    t0 = time.monotonic()
    results = [n.notify("STATUS=flying") for _ in range(500)]
    assert time.monotonic() - t0 < 0.5
    assert results[0] and not results[-1] and n.errors == results.count(False) > 0
    assert len(systemd.drain()) == results.count(True)
    systemd.close()


def test_no_socket_no_watchdog_for_another_process_and_never_raises(tmp_path):
    assert not Notifier({}).enabled and not Notifier({}).ready()
    assert Notifier({"NOTIFY_SOCKET": "vsock:2:1234"}).address is None
    other = Notifier({"NOTIFY_SOCKET": str(tmp_path / "s"), "WATCHDOG_USEC": "2000000",
                      "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_s is None
    assert Notifier({"NOTIFY_SOCKET": str(tmp_path / "s")}).watchdog_s is None   # no WatchdogSec: no pings
    gone = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock"), "WATCHDOG_USEC": "1000000"})
    assert gone.enabled and not gone.ready() and not gone.watchdog() and gone.errors == 2


@pytest.mark.slow
def test_a_real_run_notifies_ready_then_watchdog_pings_at_half_the_timeout_then_stopping(tmp_path):
    """usv-runtime against the mock autopilot (vehicle clock 2× the wall's: a tick each 0.1 s of
    wall time), WATCHDOG_USEC 0.5 s: READY=1 once MANUAL is confirmed, then WATCHDOG=1 from the
    control loop every 0.25 s (half the timeout; the loop turns far faster), STOPPING=1 when
    --max-mission-time ends it."""
    from test_devices_and_disks import Flight, records

    systemd = FakeSystemd(tmp_path)
    systemd.listen()
    env = dict(os.environ, NOTIFY_SOCKET=systemd.env_value, WATCHDOG_USEC="500000")
    flight = Flight(tmp_path, ["--max-mission-time", "8", "--quiet"], env=env, speedup=2.0)
    try:
        code, out, err, _ = flight.fly_until_exit(120)
    finally:
        flight.close()
    systemd.close()
    got = systemd.got
    assert code == EXIT_MISSION_TIMEOUT, out + err
    kinds = [m.split("\n")[0] for _, m in got]
    assert kinds[0] == "READY=1" and kinds[-1] == "STOPPING=1" and kinds.count("READY=1") == 1
    assert set(kinds[1:-1]) == {"WATCHDOG=1"}
    pings = [t for (t, m) in got if m == "WATCHDOG=1"]
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    ticks = [r for r in records(flight.log) if r and "module" in r]
    period_wall = 0.2 / 2.0   # the policies' 0.2 s control period on a vehicle clock at 2×
    assert 39 <= len(ticks) <= 42   # --max-mission-time 8 s at 5 Hz
    assert min(gaps) >= 0.25 - 0.07       # never faster than half the timeout (less this process's receive jitter)
    assert 0.25 - 0.01 <= statistics.median(gaps) <= 0.25 + 0.03   # and at that rate while it flies
    assert max(gaps) < 0.5                                   # never as late as the timeout itself
    flying_s = len(ticks) * period_wall
    assert flying_s / 0.25 * 0.8 <= len(pings) <= flying_s / 0.25 * 1.2 + 2
