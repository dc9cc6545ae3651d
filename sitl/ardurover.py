"""Launcher for a user-installed ArduRover SITL binary in the motorboat configuration.

ArduPilot is not on any package registry and this project ships none of it: point
``ARDUROVER_SITL`` at your ``ardurover`` binary (or put it on ``PATH``) and
``ARDUROVER_DEFAULTS`` at its parameter files (``Tools/autotest/default_params/rover.parm``
and ``motorboat.parm``, comma-separated; by default looked for in that folder of the
ArduPilot tree the binary was built in).

Measured behaviour (docs/interfaces.md): MAVLink on TCP 5760 + 10·I (SERIAL0; the simulation
starts when a client connects there), 5762 + 10·I and 5763 + 10·I (bound only once SERIAL0 has
had a client), RC input on UDP 5501 + 10·I, where ``-I I`` is the instance; all bound to every
interface — always connect to 127.0.0.1. A port already taken makes SITL print ``bind failed``
and exit 1. Vehicle 1/1, HEARTBEAT type 11, first heartbeats in mode 16 (INITIALISING); GPS at
~10 s, EKF origin ~20 s, arming accepted ~33 s, EKF using GPS from ~42 s (of simulation time;
``--speedup`` scales it). SIGTERM makes it exit cleanly.

:class:`ArduRoverSitl` gives every SITL its own instance, chosen automatically: the first
instance of :func:`instance_range` whose lock file (``<tmp>/usv-ardurover-sitl/instance-I.lock``,
an exclusive ``flock`` held while the SITL runs, released by the kernel if the holder dies) can
be taken and whose ports are all free. It runs SITL with ``-w`` (wiped parameters) in a
working directory of its own, in its own process group, and kills that group on the way out.
Every wait is bounded; every failure is a :class:`SitlError` naming its cause.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from runtime.children import die_with_parent

SERIAL0_PORT = 5760
SERIAL1_PORT = 5762
SERIAL2_PORT = 5763
RC_IN_PORT = 5501
PORT_STRIDE = 10
"""``-I I`` adds 10·I to every port."""
INSTANCES_ENV = "ARDUROVER_SITL_INSTANCES"
DEFAULT_INSTANCES = range(1, 100)
"""Instance 0 (the ports of a SITL started by hand) is left to people."""
LOCK_DIR = Path(tempfile.gettempdir()) / "usv-ardurover-sitl"
_PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


class SitlError(RuntimeError):
    """ArduRover SITL could not be used; the message names the cause."""


class SitlNotFound(SitlError):
    """No binary, or no parameter files (tests skip on this one)."""


class SitlExited(SitlError):
    """SITL exited on its own: while starting, or mid-test."""


class NoFreeInstance(SitlError):
    pass


# --------------------------------------------------------------------------- finding it
def find_binary() -> Path:
    """The ArduRover SITL binary from ``ARDUROVER_SITL`` or ``PATH``; raises SitlNotFound."""
    env = os.environ.get("ARDUROVER_SITL")
    if env:
        return check_binary(Path(env).expanduser(), "ARDUROVER_SITL=")
    found = shutil.which("ardurover")
    if found:
        return Path(found)
    raise SitlNotFound("no ArduRover SITL binary: set ARDUROVER_SITL to your ardurover build, or put "
                       "'ardurover' on PATH (ArduPilot cannot be installed by this project)")


def check_binary(path: Path, what: str = "") -> Path:
    if not path.exists():
        raise SitlNotFound(f"{what}{path}: no such file (the ArduRover SITL binary)")
    if not path.is_file() or not os.access(path, os.X_OK):
        raise SitlNotFound(f"{what}{path} is not an executable file (the ArduRover SITL binary)")
    return path


def find_defaults(binary: Path) -> list[Path]:
    """Parameter files for the motorboat frame: ``ARDUROVER_DEFAULTS`` or the tree of the binary."""
    env = os.environ.get("ARDUROVER_DEFAULTS")
    if env:
        files = [Path(p.strip()).expanduser() for p in env.split(",") if p.strip()]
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


def sitl_available() -> str | None:
    """None when a binary and its parameter files are found, else the reason (for a skip)."""
    try:
        find_defaults(find_binary())
    except SitlNotFound as e:
        return str(e)
    return None


# --------------------------------------------------------------------------- instances and ports
def instance_ports(instance: int) -> dict[str, tuple[str, int]]:
    """Every port SITL instance ``instance`` binds: name -> (tcp|udp, port)."""
    off = PORT_STRIDE * instance
    return {"serial0": ("tcp", SERIAL0_PORT + off), "serial1": ("tcp", SERIAL1_PORT + off),
            "serial2": ("tcp", SERIAL2_PORT + off), "rc_in": ("udp", RC_IN_PORT + off)}


def instance_range() -> range:
    """Instances to choose from: ``ARDUROVER_SITL_INSTANCES`` (``N`` or ``A-B``, inclusive), else 1–99."""
    text = os.environ.get(INSTANCES_ENV, "").strip()
    if not text:
        return DEFAULT_INSTANCES
    m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", text)
    if not m or int(m.group(2) or m.group(1)) < int(m.group(1)):
        raise SitlError(f"{INSTANCES_ENV}={text!r}: expected an instance N or a range A-B (e.g. 1-3)")
    first, last = int(m.group(1)), int(m.group(2) or m.group(1))
    if SERIAL0_PORT + PORT_STRIDE * last > 65535 - 10:
        raise SitlError(f"{INSTANCES_ENV}={text!r}: instance {last} would need ports above 65535")
    return range(first, last + 1)


def port_free(kind: str, port: int) -> bool:
    """Whether SITL could bind ``port`` on all interfaces now (a listening TCP socket or a bound
    UDP one of anybody makes it busy; TIME_WAIT leftovers do not: SITL sets SO_REUSEADDR)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
    try:
        if kind == "tcp":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


class InstanceLock:
    """An exclusive, non-blocking ``flock`` on ``LOCK_DIR/instance-I.lock`` (held until released
    or the process dies)."""

    def __init__(self, instance: int, lock_dir: Path = LOCK_DIR):
        self.instance, self.path, self.fd = instance, Path(lock_dir) / f"instance-{instance}.lock", None

    def acquire(self) -> bool:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:   # another user's lock file: theirs
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return True

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)   # closing the descriptor drops the flock
            self.fd = None


def claim_instance(instances=None, lock_dir: Path = LOCK_DIR, skip=()) -> tuple[int, InstanceLock]:
    """The first instance whose lock can be taken and whose ports are all free; its lock is held."""
    busy = []
    for i in instances if instances is not None else instance_range():
        if i in skip:
            continue
        lock = InstanceLock(i, lock_dir)
        if not lock.acquire():
            busy.append(f"{i} (locked)")
            continue
        taken = [f"{kind} {port}" for kind, port in instance_ports(i).values() if not port_free(kind, port)]
        if taken:
            lock.release()
            busy.append(f"{i} ({', '.join(taken)} in use)")
            continue
        return i, lock
    raise NoFreeInstance("no free ArduRover SITL instance: " + ("; ".join(busy) or "none to choose from")
                         + f" (set {INSTANCES_ENV}=A-B to choose others)")


def _mavlink_parser():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


def _heartbeat_on(sock: socket.socket, parser) -> bool:
    """Whether a HEARTBEAT arrived on ``sock`` (reads what is there, for at most 0.2 s)."""
    try:
        sock.settimeout(0.2)
        data = sock.recv(65536)
    except socket.timeout:
        return False
    except OSError:
        return False
    return any(m.get_type() == "HEARTBEAT" for m in (parser.parse_buffer(data) or ()))


def write_param_file(path: Path, params: dict) -> Path:
    """A parameter file ``NAME VALUE`` per line (ArduPilot's ``--defaults`` format)."""
    lines = []
    for name, value in params.items():
        if not isinstance(name, str) or not _PARAM_NAME.match(name):
            raise SitlError(f"parameter name {name!r}: expected up to 16 of A-Z, 0-9, _ (ArduPilot's names)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SitlError(f"parameter {name}: expected a finite number, got {value!r}")
        lines.append(f"{name} {value:g}")
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------- the launcher
class ArduRoverSitl:
    """Start, wait for and stop one ArduRover SITL instance (context manager).

    ``params``: extra parameters (e.g. ``{"SIM_WAVE_ENABLE": 0}``), written to
    ``extra.parm`` in the working directory and appended to ``--defaults`` (so they win).
    ``serial``: ``{n: device}`` for ``--serialN`` (e.g. ``{2: "udpclient:127.0.0.1:14550"}``);
    a serial port given this way binds no TCP port. ``instance``: force one (else the first free
    of ``instances`` / :func:`instance_range`)."""

    DEFAULT_HOME = (22.25, 113.53, 0.0, 0.0)
    """SITL's start position (lat, lon, alt m, heading deg) unless one is given."""

    def __init__(self, home=DEFAULT_HOME, speedup: float = 1.0, workdir: Path | None = None,
                 binary: Path | None = None, defaults: list[Path] | None = None, params: dict | None = None,
                 serial: dict[int, str] | None = None, instance: int | None = None, instances=None,
                 model: str = "motorboat", lock_dir: Path = LOCK_DIR):
        self.binary = check_binary(Path(binary)) if binary is not None else find_binary()
        if defaults is not None:
            defaults = [Path(p) for p in defaults]
            missing = [str(p) for p in defaults if not p.is_file()]
            if missing:
                raise SitlNotFound(f"ArduRover parameter file not found: {', '.join(missing)}")
        self.defaults = defaults or find_defaults(self.binary)
        if not (isinstance(speedup, (int, float)) and math.isfinite(speedup) and speedup > 0):
            raise SitlError(f"speedup: expected a positive number, got {speedup!r}")
        self.home, self.speedup, self.model = home, float(speedup), model
        self.params = dict(params or {})
        if self.params:
            write_param_file(Path(os.devnull), self.params)   # validate now, before anything starts
        self.serial = dict(serial or {})
        self._fixed_instance = instance
        self._instances = [instance] if instance is not None else instances
        self._workdir_arg = Path(workdir) if workdir is not None else None
        self.lock_dir = Path(lock_dir)
        self.workdir: Path | None = None
        self.instance: int | None = None
        self.proc: subprocess.Popen | None = None
        self.pgid: int | None = None
        self._lock: InstanceLock | None = None
        self._log = None
        self._stopped = False

    # ------------------------------------------------------------ addresses
    def port(self, name: str) -> int:
        if self.instance is None:
            raise SitlError("ArduRover SITL not started: no instance chosen yet")
        return instance_ports(self.instance)[name][1]

    @property
    def serial0(self) -> str:
        return f"tcp:127.0.0.1:{self.port('serial0')}"

    @property
    def serial1(self) -> str:
        return f"tcp:127.0.0.1:{self.port('serial1')}"

    @property
    def serial2(self) -> str:
        return f"tcp:127.0.0.1:{self.port('serial2')}"

    @property
    def log_path(self) -> Path | None:
        return None if self.workdir is None else self.workdir / "sitl.log"

    @property
    def param_files(self) -> list[Path]:
        extra = [self.workdir / "extra.parm"] if self.params and self.workdir is not None else []
        return [*self.defaults, *extra]

    @property
    def command(self) -> list[str]:
        lat, lon, alt, hdg = self.home
        inst = self.instance if self.instance is not None else 0
        # -S (synthetic clock) is what older builds need for --speedup; newer ones ignore it as stale
        cmd = [str(self.binary), "-S", "-w", f"-I{inst}", "--model", self.model, "--speedup", f"{self.speedup:g}",
               "--defaults", ",".join(str(p) for p in self.param_files), "--home", f"{lat},{lon},{alt},{hdg}"]
        for n, device in sorted(self.serial.items()):
            cmd += [f"--serial{n}", device]
        return cmd

    def log_tail(self, lines: int = 25) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except (OSError, AttributeError):
            return "(no log)"
        return "\n".join(text.splitlines()[-lines:]) or "(empty log)"

    # ------------------------------------------------------------ start
    def start(self, timeout_s: float = 30.0, attempts: int = 3) -> "ArduRoverSitl":
        """Claim a free instance, launch SITL and wait (at most ``timeout_s`` per attempt) until
        SERIAL0 accepted a client (which starts the simulation clock) and sent its first HEARTBEAT
        (the probe then closes; SITL accepts the next client and runs on meanwhile), and its other
        TCP serial ports listen. An instance whose
        port was taken in the meantime (SITL: ``bind failed``) is given up for the next free one,
        ``attempts`` times in all."""
        if self.proc is not None:
            raise SitlError("this ArduRoverSitl was already started; use a new one")
        tried = []
        for attempt in range(attempts):
            self.instance, self._lock = claim_instance(self._instances, self.lock_dir, skip=tried)
            try:
                self._launch(timeout_s)
                return self
            except SitlExited as e:
                bind_failed = "bind failed" in self.log_tail(50)
                self.stop()
                if not bind_failed or self._fixed_instance is not None or attempt == attempts - 1:
                    raise
                tried.append(self.instance)
                self.proc, self._stopped = None, False
            except BaseException:
                self.stop()
                raise
        raise AssertionError("unreachable")

    def _launch(self, timeout_s: float) -> None:
        if self._workdir_arg is not None:
            self.workdir = self._workdir_arg / f"I{self.instance}"
            self.workdir.mkdir(parents=True, exist_ok=True)
        else:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"ardurover-sitl-I{self.instance}-"))
        if self.params:
            write_param_file(self.workdir / "extra.parm", self.params)
        self._log = open(self.log_path, "w")
        self._log.write(f"# {' '.join(self.command)}\n")
        self._log.flush()
        self.proc = subprocess.Popen(self.command, cwd=self.workdir, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, preexec_fn=die_with_parent(new_group=True))
        self.pgid = self.proc.pid
        deadline = time.monotonic() + timeout_s
        if 0 not in self.serial:
            # SITL re-opens SERIAL0 during its start-up and waits again there if no client is on
            # it then: the probe stays connected until the first HEARTBEAT (start-up done)
            probe = self._wait(deadline, self._connect_serial0, f"open TCP {self.port('serial0')} (SERIAL0)")
            try:
                parser = _mavlink_parser()
                self._wait(deadline, lambda: _heartbeat_on(probe, parser), "send a HEARTBEAT on SERIAL0")
            finally:
                probe.close()
        for name in ("serial1", "serial2"):
            if int(name[-1]) not in self.serial:
                port = self.port(name)
                self._wait(deadline, lambda: not port_free("tcp", port), f"listen on TCP {port} ({name.upper()})")

    def _connect_serial0(self):
        try:
            return socket.create_connection(("127.0.0.1", self.port("serial0")), timeout=0.5)
        except OSError:
            return None

    def _wait(self, deadline: float, ready, what: str):
        while True:
            self._check_exited("while starting")
            got = ready()
            if got:
                return got
            if time.monotonic() >= deadline:
                raise SitlError(f"ArduRover SITL (instance {self.instance}) did not {what} in time; "
                                f"last lines of {self.log_path}:\n{self.log_tail()}")
            time.sleep(0.1)

    def _check_exited(self, when: str) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise SitlExited(f"ArduRover SITL (instance {self.instance}) exited {when} with code "
                             f"{self.proc.returncode}; last lines of {self.log_path}:\n{self.log_tail()}")

    # ------------------------------------------------------------ while running
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check_alive(self) -> None:
        """Raise :class:`SitlExited` (with the tail of its log) if SITL died on its own."""
        if not self._stopped:
            self._check_exited("mid-test")

    # ------------------------------------------------------------ stop
    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM the whole process group, SIGKILL it after ``timeout_s``; release the instance."""
        self._stopped = True
        if self.proc is not None:
            if self.proc.poll() is None:
                self._signal_group(signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    pass
            self._signal_group(signal.SIGKILL)   # anything left in the group, the leader included
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        if self._log is not None:
            self._log.close()
            self._log = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def _signal_group(self, sig) -> None:
        try:
            os.killpg(self.pgid, sig)
        except (ProcessLookupError, PermissionError, TypeError):
            if self.proc.poll() is None:
                self.proc.send_signal(sig)

    def __enter__(self):
        return self.start()

    def __exit__(self, exc_type, exc, tb):
        died = self.proc is not None and self.proc.poll() is not None and not self._stopped
        code = self.proc.returncode if died else None
        self.stop()
        if died:
            raise SitlExited(f"ArduRover SITL (instance {self.instance}) died mid-test with exit code {code}; "
                             f"last lines of {self.log_path}:\n{self.log_tail()}") from exc
        return False
