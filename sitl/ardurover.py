"""Launcher for a user-installed ArduRover SITL binary in the motorboat configuration.

ArduPilot is not on any package registry and this project ships none of it: point
``ARDUROVER_SITL`` at your ``ardurover`` binary (or put it on ``PATH``) and
``ARDUROVER_DEFAULTS`` at its parameter files (``Tools/autotest/default_params/rover.parm``
and ``motorboat.parm``, comma-separated; by default looked for in that folder of the
ArduPilot tree the binary was built in).

Measured behaviour (docs/interfaces.md): MAVLink on TCP 5760 (SERIAL0; the simulation starts when a
client connects there), 5762 and 5763, bound to all interfaces — always connect to
127.0.0.1; vehicle 1/1, HEARTBEAT type 11, first heartbeats in mode 16 (INITIALISING);
GPS at ~10 s, EKF origin ~20 s, arming accepted ~33 s, EKF using GPS from ~42 s (of
simulation time; ``--speedup`` scales it).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

SERIAL0_PORT = 5760
SERIAL1_PORT = 5762
SERIAL2_PORT = 5763


class SitlNotFound(RuntimeError):
    pass


def find_binary() -> Path:
    """The ArduRover SITL binary from ``ARDUROVER_SITL`` or ``PATH``; raises SitlNotFound."""
    env = os.environ.get("ARDUROVER_SITL")
    if env:
        p = Path(env).expanduser()
        if p.is_file() and os.access(p, os.X_OK):
            return p
        raise SitlNotFound(f"ARDUROVER_SITL={env} is not an executable file")
    found = shutil.which("ardurover")
    if found:
        return Path(found)
    raise SitlNotFound("no ArduRover SITL binary: set ARDUROVER_SITL to your ardurover build, or put "
                       "'ardurover' on PATH (ArduPilot cannot be installed by this project)")


def find_defaults(binary: Path) -> list[Path]:
    """Parameter files for the motorboat frame: ``ARDUROVER_DEFAULTS`` or the tree of the binary."""
    env = os.environ.get("ARDUROVER_DEFAULTS")
    if env:
        files = [Path(p).expanduser() for p in env.split(",") if p]
    else:
        files = []
        for parent in binary.resolve().parents:
            d = parent / "Tools" / "autotest" / "default_params"
            if d.is_dir():
                files = [d / "rover.parm", d / "motorboat.parm"]
                break
    missing = [str(f) for f in files if not f.is_file()]
    if not files or missing:
        raise SitlNotFound("ArduRover motorboat parameter files not found"
                           + (f": {', '.join(missing)}" if missing else "")
                           + " (set ARDUROVER_DEFAULTS=/path/rover.parm,/path/motorboat.parm)")
    return files


class ArduRoverSitl:
    """Start, wait for and stop one ArduRover SITL instance (context manager)."""

    def __init__(self, home=(22.25, 113.53, 0.0, 0.0), speedup: float = 1.0, workdir: Path | None = None,
                 binary: Path | None = None, defaults: list[Path] | None = None):
        self.binary = binary or find_binary()
        self.defaults = defaults or find_defaults(self.binary)
        self.home, self.speedup = home, speedup
        self.workdir = Path(workdir or Path.cwd() / "out" / "ardurover-sitl")
        self.proc: subprocess.Popen | None = None

    @property
    def command(self) -> list[str]:
        lat, lon, alt, hdg = self.home
        return [str(self.binary), "-S", "-I0", "--model", "motorboat", "--speedup", f"{self.speedup:g}",
                "--defaults", ",".join(str(p) for p in self.defaults), "--home", f"{lat},{lon},{alt},{hdg}"]

    def start(self, timeout_s: float = 30.0) -> None:
        """Launch and wait until SERIAL0 accepts connections (the caller connects to start the clock)."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(self.command, cwd=self.workdir, stdout=open(self.workdir / "sitl.log", "w"),
                                     stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"ArduRover SITL exited with {self.proc.returncode}; see {self.workdir / 'sitl.log'}")
            try:
                with socket.create_connection(("127.0.0.1", SERIAL0_PORT), timeout=0.5):
                    pass  # probing opens and closes a client; SITL accepts the next one
                return
            except OSError:
                time.sleep(0.2)
        self.stop()
        raise TimeoutError(f"ArduRover SITL did not open TCP {SERIAL0_PORT} within {timeout_s:.0f} s")

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
