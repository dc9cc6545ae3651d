"""The ArduRover SITL launcher (sitl/ardurover.py): instances, ports, locks, errors, clean-up.

Most tests run a fake ``ardurover`` (a Python script that binds the instance's ports and sends
HEARTBEATs like SITL, or misbehaves on purpose), so they run everywhere in a second or two;
the ``sitl``-marked ones use the real binary. Every test asserts that nothing is left running.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from runtime.link import LinkConfig, VehicleLink
from sitl import ardurover as A
from sitl.ardurover import ArduRoverSitl, NoFreeInstance, SitlError, SitlExited, SitlNotFound
from sitl_support import SITL_SPEEDUP, leftovers, my_children, require_sitl

FAKE_INSTANCES = range(230, 236)
"""Instances (ports 8060–8113) for the fake binary, away from the real SITLs of the machine."""

FAKE = textwrap.dedent('''\
    #!{python}
    import os, socket, subprocess, sys, time
    from pymavlink.dialects.v20 import ardupilotmega as m
    mode = os.environ.get("FAKE_SITL_MODE", "ok")
    inst = int(next(a[2:] for a in sys.argv if a.startswith("-I")))
    open("argv.txt", "w").write("\\n".join(sys.argv))
    print("fake SITL instance", inst, "mode", mode, flush=True)
    if mode == "exit":
        print("fatal: something broke", flush=True)
        sys.exit(3)
    if mode == "hang":
        time.sleep(1000)
    if mode == "bindfail" and inst == int(os.environ["FAKE_SITL_BUSY"]):
        print("bind failed on port", 5760 + 10 * inst, "- Address already in use", flush=True)
        sys.exit(1)
    if mode == "child":
        subprocess.Popen(["sleep", "1000"])
    def listen(port):
        s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("0.0.0.0", port)); s.listen(); return s
    s0 = listen(5760 + 10 * inst)
    c, _ = s0.accept()
    others = [listen(5762 + 10 * inst), listen(5763 + 10 * inst)]
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = time.monotonic()
    while True:
        try:
            c.sendall(mav.heartbeat_encode(11, 3, 0, 0, 0).pack(mav))
        except OSError:
            pass
        if mode == "die" and time.monotonic() - t0 > 1.0:
            print("fake SITL: crashing", flush=True)
            os._exit(7)
        time.sleep(0.2)
''')


@pytest.fixture
def fake(tmp_path, monkeypatch):
    """A fake ardurover and parameter file; returns a factory of launchers on FAKE_INSTANCES."""
    binary = tmp_path / "bin" / "ardurover"
    binary.parent.mkdir()
    binary.write_text(FAKE.format(python=sys.executable))
    binary.chmod(0o755)
    parm = tmp_path / "rover.parm"
    parm.write_text("FRAME_CLASS 2\n")
    before = my_children()
    launched = []

    def make(mode="ok", **kw):
        monkeypatch.setenv("FAKE_SITL_MODE", mode)
        kw.setdefault("instances", FAKE_INSTANCES)
        kw.setdefault("defaults", [parm])
        s = ArduRoverSitl(binary=binary, lock_dir=tmp_path / "locks", workdir=tmp_path / "w", **kw)
        launched.append(s)
        return s
    yield make
    pgids = tuple(s.pgid for s in launched if s.pgid)
    left = leftovers(before, pgids=pgids)
    assert not left, f"processes left behind: {left}"


# --------------------------------------------------------------------------- errors before starting
def test_missing_binary_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("ARDUROVER_SITL", str(tmp_path / "nope" / "ardurover"))
    with pytest.raises(SitlNotFound, match=r"ARDUROVER_SITL=.*nope/ardurover: no such file"):
        A.find_binary()
    with pytest.raises(SitlNotFound, match="no such file"):
        ArduRoverSitl(binary=tmp_path / "ardurover", defaults=[])


def test_non_executable_binary_is_named(tmp_path, monkeypatch):
    binary = tmp_path / "ardurover"
    binary.write_text("not a program")
    monkeypatch.setenv("ARDUROVER_SITL", str(binary))
    with pytest.raises(SitlNotFound, match="is not an executable file"):
        A.find_binary()
    with pytest.raises(SitlNotFound, match="is not an executable file"):
        A.check_binary(tmp_path)   # a directory


def test_missing_parameter_file_is_named(fake, tmp_path, monkeypatch):
    with pytest.raises(SitlNotFound, match=r"parameter file not found: .*missing\.parm"):
        fake(defaults=[tmp_path / "missing.parm"])
    monkeypatch.setenv("ARDUROVER_DEFAULTS", f"{tmp_path / 'rover.parm'},{tmp_path / 'gone.parm'}")
    with pytest.raises(SitlNotFound, match=r"gone\.parm"):
        A.find_defaults(tmp_path / "bin" / "ardurover")


@pytest.mark.parametrize("params, message", [({"bad name": 1}, "parameter name"), ({"SIM_X": float("nan")}, "finite"),
                                             ({"SIM_X": "1"}, "finite"), ({"SIM_X": True}, "finite")])
def test_bad_extra_parameters_are_refused_before_starting(fake, params, message):
    with pytest.raises(SitlError, match=message):
        fake(params=params)


def test_instance_range_from_the_environment(monkeypatch):
    monkeypatch.setenv(A.INSTANCES_ENV, "1-3")
    assert A.instance_range() == range(1, 4)
    monkeypatch.setenv(A.INSTANCES_ENV, "7")
    assert A.instance_range() == range(7, 8)
    for bad in ("x", "3-1", "1-9999"):
        monkeypatch.setenv(A.INSTANCES_ENV, bad)
        with pytest.raises(SitlError, match=A.INSTANCES_ENV):
            A.instance_range()
    monkeypatch.delenv(A.INSTANCES_ENV)
    assert A.instance_range() == A.DEFAULT_INSTANCES and 0 not in A.DEFAULT_INSTANCES


def test_every_port_of_an_instance_is_offset_by_ten():
    assert A.instance_ports(3) == {"serial0": ("tcp", 5790), "serial1": ("tcp", 5792), "serial2": ("tcp", 5793),
                                   "rc_in": ("udp", 5531)}


# --------------------------------------------------------------------------- choosing an instance
def test_a_locked_instance_or_a_busy_port_is_skipped(tmp_path):
    first, second, third = FAKE_INSTANCES[:3]
    held = A.InstanceLock(first, tmp_path)
    assert held.acquire()
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("0.0.0.0", A.instance_ports(second)["rc_in"][1]))   # any one port makes the instance busy
    try:
        instance, lock = A.claim_instance([first, second, third], tmp_path)
        assert instance == third
        lock.release()
        with pytest.raises(NoFreeInstance, match=rf"{first} \(locked\); {second} \(udp \d+ in use\)"):
            A.claim_instance([first, second], tmp_path)
    finally:
        busy.close()
        held.release()
    instance, lock = A.claim_instance([first], tmp_path)   # released: free again
    lock.release()
    assert instance == first


def test_two_processes_claiming_at_once_get_different_instances(tmp_path):
    code = (f"import sys, time; sys.path.insert(0, {str(Path(A.__file__).parents[1])!r})\n"
            "from sitl.ardurover import claim_instance\n"
            f"i, lock = claim_instance(range({FAKE_INSTANCES.start}, {FAKE_INSTANCES.stop}), {str(tmp_path)!r})\n"
            "print(i, flush=True); time.sleep(1.5)\n")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(4)]
    got = [int(p.communicate(timeout=30)[0]) for p in procs]
    assert len(set(got)) == 4, got


# --------------------------------------------------------------------------- running (fake binary)
def test_start_wipes_writes_the_extra_parameter_file_and_stops_clean(fake):
    with fake(params={"SIM_WAVE_ENABLE": 0, "RC_OVERRIDE_TIME": 1.5}) as sitl:
        assert sitl.alive() and sitl.instance in FAKE_INSTANCES
        argv = (sitl.workdir / "argv.txt").read_text().splitlines()
        assert "-w" in argv and f"-I{sitl.instance}" in argv
        defaults = argv[argv.index("--defaults") + 1].split(",")
        assert defaults[-1] == str(sitl.workdir / "extra.parm")
        assert (sitl.workdir / "extra.parm").read_text() == "SIM_WAVE_ENABLE 0\nRC_OVERRIDE_TIME 1.5\n"
        assert sitl.serial1 == f"tcp:127.0.0.1:{5762 + 10 * sitl.instance}"
        assert not A.port_free("tcp", sitl.port("serial2"))
        pid = sitl.proc.pid
    assert not sitl.alive() and not leftovers(pids=(pid,))
    assert all(A.port_free(kind, port) for kind, port in A.instance_ports(sitl.instance).values())


def test_early_exit_is_reported_with_the_log_tail(fake):
    with pytest.raises(SitlExited, match=r"exited while starting with code 3(.|\n)*fatal: something broke"):
        fake("exit").start()


def test_a_sitl_that_never_opens_its_port_times_out_and_is_killed(fake):
    sitl = fake("hang")
    t0 = time.monotonic()
    with pytest.raises(SitlError, match=r"did not open TCP \d+ \(SERIAL0\) in time"):
        sitl.start(timeout_s=2.0)
    assert time.monotonic() - t0 < 10 and not sitl.alive()


def test_a_taken_port_moves_on_to_the_next_instance(fake, monkeypatch):
    monkeypatch.setenv("FAKE_SITL_BUSY", str(FAKE_INSTANCES[0]))
    with fake("bindfail") as sitl:
        assert sitl.instance == FAKE_INSTANCES[1]
        assert "bind failed" in (sitl.workdir.parent / f"I{FAKE_INSTANCES[0]}" / "sitl.log").read_text()


def test_the_whole_process_group_is_killed(fake):
    with fake("child") as sitl:
        deadline = time.monotonic() + 5
        while len(leftovers(pgids=(sitl.pgid,))) < 2:   # the fake and its `sleep` child
            assert time.monotonic() < deadline
            time.sleep(0.05)
    assert leftovers(pgids=(sitl.pgid,)) == []


def test_sitl_dying_mid_test_is_named(fake):
    with pytest.raises(SitlExited, match=r"died mid-test with exit code 7(.|\n)*crashing"):
        with fake("die") as sitl:
            deadline = time.monotonic() + 10
            while sitl.alive():
                assert time.monotonic() < deadline
                time.sleep(0.05)
            with pytest.raises(SitlExited, match="exited mid-test"):
                sitl.check_alive()


# --------------------------------------------------------------------------- the real binary
@pytest.mark.sitl
@pytest.mark.timeout(120)
def test_two_real_sitls_side_by_side_with_their_own_parameters(tmp_path):
    """~5 s wall."""
    require_sitl()
    before = my_children()
    with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path, params={"SIM_WAVE_ENABLE": 0}) as calm, \
            ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path) as wavy:
        assert calm.instance != wavy.instance
        waves = {}
        for name, sitl in (("calm", calm), ("wavy", wavy)):
            link = VehicleLink(sitl.serial0, LinkConfig())
            try:
                link.wait_heartbeat(30)
                waves[name] = link.read_params(["SIM_WAVE_ENABLE"], timeout_s=10).get("SIM_WAVE_ENABLE")
            finally:
                link.close()
        groups = (calm.pgid, wavy.pgid)
    assert waves == {"calm": 0.0, "wavy": 1.0}   # motorboat.parm turns waves on; extra.parm wins
    assert leftovers(before, pgids=groups) == []


@pytest.mark.sitl
@pytest.mark.timeout(120)
def test_real_sitl_killed_mid_test_is_named(tmp_path):
    """~2 s wall."""
    require_sitl()
    before = my_children()
    with pytest.raises(SitlExited, match="died mid-test with exit code -9"):
        with ArduRoverSitl(speedup=SITL_SPEEDUP, workdir=tmp_path) as sitl:
            os.kill(sitl.proc.pid, signal.SIGKILL)
            sitl.proc.wait(10)
    assert leftovers(before, pgids=(sitl.pgid,)) == []
