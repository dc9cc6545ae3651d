"""usv-runtime on devices and disks that fail: a serial device missing, not permitted or not a
serial device, a log or recording folder missing or read-only, a disk that fills mid-mission,
a signal during the preflight. Each: one line naming the fault, its exit code, within seconds,
no traceback, no process left behind. Real processes, real files, real sockets."""

import json
import math
import os
import re
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from runtime.embedded import free_port
from runtime.laserscan import encode_laserscan
from runtime.radar_input import open_session
from runtime.resume import read_resume_state
from runtime.settings import EXIT_BAD_INPUT, EXIT_OUTPUT, EXIT_VEHICLE

ROOT = Path(__file__).resolve().parents[1]
MISSION = ["--mission", "examples/buoys.yaml"]
NO_VEHICLE = "udpin:127.0.0.1:9"


def without_dac_override() -> list[str]:
    """A command prefix under which file permissions apply even to root (CAP_DAC_OVERRIDE dropped)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("root, and no setpriv to drop CAP_DAC_OVERRIDE: a permission error cannot be produced")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]


def runtime(args, prefix=(), timeout_s=60):
    t0 = time.monotonic()
    proc = subprocess.run([*prefix, sys.executable, "-m", "runtime.app", *MISSION, *args], capture_output=True,
                          text=True, timeout=timeout_s, cwd=ROOT)
    return proc, time.monotonic() - t0


def one_clear_line(proc, *words):
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    assert len(err.splitlines()) == 1 and err.startswith("usv-runtime: "), err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture
def unreadable_tty():
    """A real serial terminal (a pty) that only another user may open."""
    master, slave = os.openpty()
    dev = os.ttyname(slave)
    os.chown(dev, 65534, 20 if os.geteuid() == 0 else -1)   # group 20: dialout on Debian
    os.chmod(dev, 0o600)
    yield dev
    os.close(slave), os.close(master)


def test_a_serial_device_that_is_missing_is_named_with_exit_3():
    proc, wall = runtime(["--link", "/dev/ttyUSB-none,57600"])
    assert proc.returncode == EXIT_VEHICLE
    one_clear_line(proc, "/dev/ttyUSB-none", "no such device", "nothing sent to the vehicle")
    assert wall < 10


def test_a_file_that_is_not_a_serial_device_is_refused_with_exit_3():
    proc, wall = runtime(["--link", "/dev/null"])
    assert proc.returncode == EXIT_VEHICLE
    one_clear_line(proc, "/dev/null: not a serial device")
    assert wall < 10


def test_a_serial_device_without_permission_names_its_group(unreadable_tty):
    proc, wall = runtime(["--link", unreadable_tty], prefix=without_dac_override())
    assert proc.returncode == EXIT_VEHICLE
    group = __import__("grp").getgrgid(os.stat(unreadable_tty).st_gid).gr_name
    one_clear_line(proc, unreadable_tty, "permission denied", f"usermod -aG {group} $USER" if group != "root" else "udev")
    assert wall < 10


@pytest.mark.parametrize("flag", ["--log", "--record"])
def test_a_missing_folder_refuses_to_start_with_exit_2(flag):
    target = "/nonexistent-dir/run." + ("jsonl" if flag == "--log" else "mcap")
    proc, wall = runtime(["--link", NO_VEHICLE, flag, target])
    assert proc.returncode == EXIT_BAD_INPUT
    one_clear_line(proc, target, "folder /nonexistent-dir does not exist", "nothing sent to the vehicle")
    assert wall < 10


@pytest.mark.parametrize("flag", ["--log", "--record"])
def test_a_read_only_folder_refuses_to_start_with_exit_2(tmp_path, flag):
    folder = tmp_path / "ro"
    folder.mkdir()
    os.chown(folder, 65534, -1) if os.geteuid() == 0 else None
    folder.chmod(0o555)
    target = folder / ("run.jsonl" if flag == "--log" else "run.mcap")
    proc, wall = runtime(["--link", NO_VEHICLE, flag, str(target)], prefix=without_dac_override())
    assert proc.returncode == EXIT_BAD_INPUT
    one_clear_line(proc, str(target), "Permission denied", "nothing sent to the vehicle")
    assert wall < 10 and not target.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_preflight_ends_it_at_once(sig):
    """No vehicle answers: the preflight waits (30 s for the vehicle, 30 s for the radar); a
    signal ends the process within a second, without a traceback."""
    rt = subprocess.Popen([sys.executable, "-m", "runtime.app", *MISSION, "--link", f"udpin:127.0.0.1:{free_port()}"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        time.sleep(4.0)
        assert rt.poll() is None
        t0 = time.monotonic()
        rt.send_signal(sig)
        out, err = rt.communicate(timeout=20)
        took = time.monotonic() - t0
    finally:
        if rt.poll() is None:
            rt.kill()
    assert rt.returncode == 128 + sig and took < 2.0, (took, err)
    assert "Traceback" not in err and err.strip().endswith(f"usv-runtime: {sig.name}: stopped"), err


# ------------------------------------------------------------ a real mission on the mock autopilot
class Flight:
    """The mock autopilot, a radar publisher this test drives and usv-runtime between them."""

    def __init__(self, tmp_path, args=(), env=None, preexec_fn=None, speedup=2.0):
        mission = tmp_path / "far.yaml"
        mission.write_text("buoys:\n  - id: FAR\n    position: {x: 0.0, y: 400.0}\n")
        self.log = tmp_path / "log.jsonl"
        p_rt, z = free_port(), free_port(socket.SOCK_STREAM)
        self.mock = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{p_rt}",
                                      "--speedup", str(speedup)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.session = open_session(listen=[f"tcp/127.0.0.1:{z}"])
        self.pub = self.session.declare_publisher("usv/radar/scan")
        self.stamp = 0.0
        self.rt = subprocess.Popen([sys.executable, "-m", "runtime.app", "--mission", str(mission), "--link",
                                    f"udpin:127.0.0.1:{p_rt}", "--zenoh-connect", f"tcp/127.0.0.1:{z}", "--arm",
                                    "--log", str(self.log), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, cwd=ROOT, env=env, preexec_fn=preexec_fn)

    def publish(self):
        self.stamp = max(time.time(), self.stamp + 1e-3)
        self.pub.put(encode_laserscan(np.full(360, 10.0), 0.0, 2 * math.pi / 360, 0.0, 10.0, self.stamp))

    def fly_until_exit(self, timeout_s):
        """Radar at 20 Hz until the runtime ends: (exit code, stdout, stderr, wall s)."""
        t0 = time.monotonic()
        while self.rt.poll() is None and time.monotonic() - t0 < timeout_s:
            self.publish()
            time.sleep(0.05)
        out, err = self.rt.communicate(timeout=20)
        return self.rt.returncode, out, err, time.monotonic() - t0

    def close(self):
        if self.rt.poll() is None:
            self.rt.kill()
            self.rt.wait()
        self.mock.send_signal(signal.SIGINT)
        self.mock.wait(10)
        self.session.close()


def records(path):
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            out.append(None)
    return out


@pytest.mark.slow
def test_a_disk_that_fills_mid_mission_ends_it_safely_with_exit_7(tmp_path):
    """The log's file may grow to 60 kB (RLIMIT_FSIZE: the kernel refuses the write that would
    pass it, as a full disk does): the mission ends at that write, overrides released and HOLD
    confirmed, exit 7, and every record before it is whole and resumable."""
    limit = 60_000

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    flight = Flight(tmp_path, preexec_fn=limited)
    try:
        code, out, err, wall = flight.fly_until_exit(120)
    finally:
        flight.close()
    assert code == EXIT_OUTPUT, out + err
    assert "Traceback" not in out + err
    line = one_clear_line(NS(stderr=err, stdout=""), f"cannot write the log {flight.log}: File too large",
                          "overrides released, HOLD requested", "the log is kept up to the error")
    assert "overrides released, HOLD confirmed" in out   # the runner's own shutdown, on the vehicle
    written = flight.log.read_bytes()
    assert len(written) <= limit and written.endswith(b"\n")   # the short write cut off again
    recs = records(flight.log)
    assert None not in recs                               # no line torn
    assert limit - len(written) < 2000                    # it stopped where the file was full (a tick ~1.1 kB)
    ticks = [r for r in recs if "module" in r]
    assert ticks and ticks[-1]["progress"] is not None and any("mission_start" in r for r in recs)
    mission_sha = recs[[i for i, r in enumerate(recs) if "mission_start" in r][-1]]["mission_start"]["mission_sha256"]
    assert read_resume_state(flight.log, mission_sha)["progress"] == ticks[-1]["progress"]
    assert line.count("usv-runtime:") == 1


class NS:
    def __init__(self, **kw):
        self.__dict__.update(kw)


# ------------------------------------------------------------ the shipped systemd unit
UNIT = ROOT / "examples" / "usv-runtime.service"


def unit_settings() -> dict:
    """The unit's keys (the last of each, continuation lines joined); systemd's $$ and %% unescaped."""
    out, text = {}, UNIT.read_text().replace("\\\n", " ")
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, _, value = line.partition("=")
            out[key.strip()] = value.strip().replace("$$", "$").replace("%%", "%")
    return out


def test_the_shipped_unit_runs_the_runtime_as_the_docs_say():
    import shlex

    from runtime.app import build_parser
    from runtime.settings import EXIT_LINK_LOST, EXIT_MISSION_TIMEOUT, EXIT_YIELDED

    u = unit_settings()
    assert u["Type"] == "notify" and u["Restart"] == "on-failure" and u["WatchdogSignal"] == "SIGTERM"
    assert 0 < float(u["WatchdogSec"]) <= 30 and float(u["TimeoutStartSec"]) >= 30 + 120 + 30   # the waits
    never = {int(v) for v in u["RestartPreventExitStatus"].split()}
    assert never == {EXIT_BAD_INPUT, EXIT_LINK_LOST, EXIT_MISSION_TIMEOUT, EXIT_YIELDED, EXIT_OUTPUT}
    shell, dash_c, script = shlex.split(u["ExecStart"])
    assert (shell, dash_c) == ("/bin/sh", "-c") and script.startswith("exec ")   # the runtime is the main process
    record = re.search(r"--record (\S+\$\(date [^)]*\)\.mcap)", script).group(1)   # a file of its own per start
    stamp = subprocess.run(["/bin/sh", "-c", "echo " + record], capture_output=True, text=True).stdout.strip()
    assert re.fullmatch(r"/var/lib/usv/mission-20\d{6}-\d{6}\.mcap", stamp), stamp
    argv = shlex.split(script.replace("$(date +%Y%m%d-%H%M%S)", "20260101-000000"))[2:]
    args = build_parser().parse_args(argv)   # the command line is one the runtime takes
    assert args.resume and args.log is not None and args.link.startswith("/dev/serial/by-id/")
    if shutil.which("systemd-analyze"):
        check = Path(os.environ.get("TMPDIR", "/tmp")) / f"usv-unit-{os.getpid()}" / "usv-runtime.service"
        check.parent.mkdir(exist_ok=True)
        check.write_text(UNIT.read_text().replace("/opt/usv-autonomy/.venv/bin/usv-runtime", "/bin/true"))
        verify = subprocess.run(["systemd-analyze", "verify", str(check)], capture_output=True, text=True, timeout=60)
        shutil.rmtree(check.parent)
        assert verify.returncode == 0 and "usv-runtime.service" not in verify.stderr, verify.stderr


# ------------------------------------------------------------ --resume at boot
def test_resume_with_no_log_or_no_mission_start_starts_the_mission(tmp_path, capsys):
    from runtime.app import BadInput, build_parser, checked_resume

    log = tmp_path / "run.jsonl"
    args = build_parser().parse_args([*MISSION, "--link", NO_VEHICLE, "--log", str(log), "--resume"])
    assert checked_resume(args) is None and not log.exists()               # a first boot
    log.write_text('{"t": null, "preflight": {"checks": []}}\n{"summary": {}, "exit_code": 3}\n')
    assert checked_resume(args) is None                                    # a run that never flew
    assert capsys.readouterr().err.count("nothing to resume, starting the mission") == 2
    log.write_text('{"t": 0.0, "mission_start": {"mission_sha256": "' + "0" * 64 + '", "origin": [0, 0], '
                   '"home_xy": [0, 0]}}\n')
    with pytest.raises(BadInput, match="another mission file"):             # another mission's log: refused
        checked_resume(args)


# ------------------------------------------------------------ an exception out of the runner
@pytest.mark.parametrize("fault, code, words", [
    ("ConnectionStringError('MAVSDK cannot open serial:///dev/ttyUSB9:115200: Connection failed')", EXIT_VEHICLE,
     ["vehicle link", "MAVSDK cannot open", "nothing sent to the vehicle"]),
    ("RuntimeError('a fault with no rule of its own')", 1, ["internal error"]),
])
def test_an_exception_out_of_the_runner_still_ends_the_process(fault, code, words):
    """The preflight raising with the runner's Zenoh session open (its callback thread would keep
    the interpreter alive at exit): one line, the exit code, and the process ends."""
    script = ("import sys\nimport runtime.fly as runner\nimport runtime.app as app\n"
              "from runtime.preflight.mavsdk_client import ConnectionStringError\n"
              f"def refuse(*a, **k):\n    raise {fault}\n"
              "runner.preflight_gate = refuse\n"
              f"sys.exit(app.main(['--mission', 'examples/buoys.yaml', '--link', 'udpin:127.0.0.1:{free_port()}']))\n")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == code and time.monotonic() - t0 < 10, proc.stderr
    first = proc.stderr.splitlines()[0]
    assert first.startswith("usv-runtime: ") and all(w in proc.stderr for w in words), proc.stderr
    assert ("Traceback" in proc.stderr) == (code == 1)   # a bug shows where it is; a known fault is one line
