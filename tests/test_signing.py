"""MAVLink 2 signing (docs/security.md): key files, the runtime's link and the mock autopilot.

Socket tests start ``python -m sitl.mock_autopilot --signing-key FILE`` and talk to it over
loopback UDP with the runtime's :class:`runtime.link.VehicleLink` (signed) and with plain
pymavlink connections playing an unsigned or wrongly keyed ground station that spoofs the
GCS system id 255 — what an intruder on the radio link would do.
"""

import hashlib
import io
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as V1
from pymavlink.dialects.v20 import ardupilotmega as V2

from runtime.embedded import free_port as _free_port
from runtime.link import ARDUROVER_MODES, LinkConfig, LinkError, VehicleLink
import runtime.signing as signing
from runtime.signing import (ACCEPT_UNSIGNED, SigningKeyError, enable_signing, harden, load_signing_key,
                             note_vehicle_time, packet_timestamp, parse_key_text, passphrase_to_key, refused_count,
                             rtc_signing_timestamp, signing_timestamp)

pytestmark = pytest.mark.faults

ROOT = Path(__file__).resolve().parents[1]
MANUAL, HOLD = ARDUROVER_MODES["MANUAL"], ARDUROVER_MODES["HOLD"]
PASSPHRASE = "usv-signing-test"
ARM, FORCE = V2.MAV_CMD_COMPONENT_ARM_DISARM, 21196


def write_key(tmp_path, text, name="key"):
    p = tmp_path / name
    p.write_text(text)
    p.chmod(0o600)
    return p


# ====================================================================== key files
def test_passphrase_and_hex_key_files(tmp_path):
    # MAVProxy's `signing setup PASSPHRASE`: SHA-256 of the ASCII passphrase
    assert passphrase_to_key(PASSPHRASE) == hashlib.sha256(PASSPHRASE.encode("ascii")).digest()
    assert load_signing_key(write_key(tmp_path, PASSPHRASE + "\n")) == passphrase_to_key(PASSPHRASE)
    raw = bytes(range(1, 33))
    assert load_signing_key(write_key(tmp_path, "  " + raw.hex().upper() + "\r\n")) == raw
    warnings = []
    loose = write_key(tmp_path, PASSPHRASE, "loose")
    loose.chmod(0o644)
    load_signing_key(loose, warn=warnings.append)
    assert warnings and "chmod 600" in warnings[0]
    assert ACCEPT_UNSIGNED == {V2.MAVLINK_MSG_ID_RADIO_STATUS, V2.MAVLINK_MSG_ID_RADIO}


@pytest.mark.parametrize("content, reason", [
    (None, "does not exist"),
    ("", "empty"),
    ("two words", "spaces"),
    ("line1\nline2", "more than one line"),
    ("pässphrase", "not ASCII"),
    ("0" * 64, "all zeros"),
])
def test_bad_key_files_are_refused_with_the_file_named(tmp_path, content, reason):
    p = tmp_path / "bad.key"
    if content is not None:
        p.write_bytes(content.encode("utf-8"))
    with pytest.raises(SigningKeyError, match=reason) as e:
        load_signing_key(p)
    assert str(p) in str(e.value)


def test_directories_and_binary_keys_are_refused(tmp_path):
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_signing_key(tmp_path)
    binary = tmp_path / "binary.key"
    binary.write_bytes(bytes(range(200, 232)))                      # a raw 32-byte key must be written as hex
    with pytest.raises(SigningKeyError, match="not ASCII"):
        load_signing_key(binary)


def test_64_hex_digits_are_the_key_else_a_passphrase():
    assert parse_key_text("ab" * 32) == bytes([0xAB] * 32)
    assert parse_key_text("ab" * 31) == passphrase_to_key("ab" * 31)       # 62 digits: a passphrase


# ====================================================================== pymavlink behaviour
class _Sink(io.BytesIO):
    pass


def _signed_bytes(key, timestamp, src=255, comp=190, link_id=0):
    mav = V2.MAVLink(_Sink(), srcSystem=src, srcComponent=comp)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp
    return mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)


class _FakeConn:
    """Just enough of a mavutil connection for :func:`enable_signing`."""

    WIRE_PROTOCOL_VERSION = "2.0"
    first_byte = False
    setup_signing = mavutil.mavfile.setup_signing

    def __init__(self, src=1, comp=1):
        self.mav = V2.MAVLink(_Sink(), srcSystem=src, srcComponent=comp)
        self.mav.robust_parsing = True


def _parse(mav, buf):
    return mav.parse_buffer(buf) or []


def test_refusals_are_bad_data_and_a_forged_timestamp_cannot_lock_out_the_gcs():
    key, wrong = passphrase_to_key(PASSPHRASE), passphrase_to_key("not-the-key")
    rx = _FakeConn()
    enable_signing(rx, key)
    now = rx.mav.signing.timestamp
    # a forged packet with the GCS's (link, system, component) and a far-future timestamp…
    forged = _parse(rx.mav, _signed_bytes(wrong, now + 10**12))
    assert [(m.get_type(), m.reason) for m in forged] == [("BAD_DATA", "Invalid signature")]
    # …does not make the genuine stream look replayed (unhardened pymavlink 2.4.50 refuses it)
    good = _parse(rx.mav, _signed_bytes(key, now + 1))
    assert [m.get_type() for m in good] == ["COMMAND_LONG"]
    # a replay of the same genuine packet is refused
    assert _parse(rx.mav, _signed_bytes(key, now + 1))[0].get_type() == "BAD_DATA"
    unsigned = V2.MAVLink(_Sink(), srcSystem=255, srcComponent=190)
    out = _parse(rx.mav, unsigned.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(unsigned))
    assert out[0].get_type() == "BAD_DATA"
    radio = _parse(rx.mav, unsigned.radio_status_encode(200, 190, 100, 10, 10, 0, 0).pack(unsigned))
    assert radio[0].get_type() == "RADIO_STATUS"                    # let through unsigned, as ArduPilot does
    assert refused_count(rx) == 3
    harden(rx.mav)                                                  # idempotent


# ====================================================================== timestamps: a companion clock behind
HOUR_S = 3600.0
T_VEHICLE = 1_700_000_000.0                                         # 2023-11-14T22:13:20Z, the vehicle's UTC
V0 = (1_700_000_000 - 1_420_070_400) * 100_000                      # its signing timestamp: 10 µs since 2015
WINDOW = 60 * 100_000                                                # mavlink_signature_check: a new stream may lag 60 s


def _vehicle(key, unix_s=T_VEHICLE):
    """ArduPilot's rule (the MAVLink C library's mavlink_signature_check, as the mock runs it):
    a stream's timestamps must increase; a new stream may lag the vehicle's timestamp by 60 s;
    the vehicle's timestamp is raised *to* each one it accepts."""
    v = _FakeConn()
    enable_signing(v, key, link_id=0, clock=lambda: unix_s, stay_ahead=False)
    return v


def _companion(key, unix_s, stay_ahead=True):
    r = _FakeConn(255, 190)
    enable_signing(r, key, link_id=0, clock=lambda: unix_s, stay_ahead=stay_ahead)
    return r


def _heartbeat(conn):
    return conn.mav.heartbeat_encode(V2.MAV_TYPE_GCS, V2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(conn.mav)


def _arm(conn):
    return conn.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(conn.mav)


def test_signing_timestamps_by_hand():
    assert signing_timestamp(T_VEHICLE) == V0 == 27_992_960_000_000
    assert signing_timestamp(1_420_070_399.0) == 0                  # before 2015
    # GCS_MAVLINK::update_signing_timestamp takes whole seconds of the RTC
    assert rtc_signing_timestamp(1_700_000_000_999_999) == V0
    assert packet_timestamp(_signed_bytes(b"k" * 32, 0x0000_1234_5678_9ABC)) == 0x1234_5678_9ABC


def test_a_companion_an_hour_behind_signs_after_the_vehicle():
    """Its first packet is refused (a new stream 3600 s behind the vehicle's timestamp); the
    vehicle's first signed packet puts it one tick past the vehicle, and its commands then pass."""
    key = passphrase_to_key(PASSPHRASE)
    v, r = _vehicle(key), _companion(key, T_VEHICLE - HOUR_S)
    assert r.mav.signing.timestamp == V0 - 360_000_000
    assert [m.get_type() for m in _parse(v.mav, _heartbeat(r))] == ["BAD_DATA"]
    assert refused_count(v) == 1
    assert [m.get_type() for m in _parse(r.mav, _heartbeat(v))] == ["HEARTBEAT"]     # signed with V0
    assert r.mav.signing.timestamp == V0 + 1
    assert [m.get_type() for m in _parse(v.mav, _arm(r))] == ["COMMAND_LONG"]
    assert refused_count(v) == 1


def test_a_restarted_companion_is_not_taken_for_a_replay():
    """The runtime signed up to timestamp L (its clock then was right), the vehicle accepted it
    and, its own timestamp being lower, took L as its own: its next packet carries L. The runtime
    restarts with its clock an hour behind and the same (link id, system, component), a stream
    the vehicle knows: it must sign after L. pymavlink's own rule (raise *to* the received
    timestamp) signs with L and is refused as a replay; +1 passes."""
    key = passphrase_to_key(PASSPHRASE)
    v = _vehicle(key, T_VEHICLE - 10.0)
    first = _companion(key, T_VEHICLE)
    for _ in range(3):                                              # V0, V0 + 1, V0 + 2
        assert [m.get_type() for m in _parse(v.mav, _heartbeat(first))] == ["HEARTBEAT"]
    assert v.mav.signing.timestamp == V0 + 2
    from_vehicle = _heartbeat(v)
    assert packet_timestamp(from_vehicle) == V0 + 2                 # L itself
    plain = _companion(key, T_VEHICLE - HOUR_S, stay_ahead=False)   # pymavlink's rule alone
    restarted = _companion(key, T_VEHICLE - HOUR_S)
    assert [m.get_type() for m in _parse(v.mav, _heartbeat(restarted))] == ["BAD_DATA"]   # before it heard the vehicle
    for conn in (plain, restarted):
        assert [m.get_type() for m in _parse(conn.mav, from_vehicle)] == ["HEARTBEAT"]
    assert (plain.mav.signing.timestamp, restarted.mav.signing.timestamp) == (V0 + 2, V0 + 3)
    assert [m.get_type() for m in _parse(v.mav, _arm(plain))] == ["BAD_DATA"]            # V0 + 2 again: a replay
    assert [m.get_type() for m in _parse(v.mav, _arm(restarted))] == ["COMMAND_LONG"]
    assert refused_count(v) == 2


def test_system_time_keeps_the_runtime_at_the_vehicle_utc(monkeypatch):
    """VehicleLink stores SYSTEM_TIME and raises its signing timestamp to the vehicle's Unix time
    (here 0.5 s past the timestamp of the packet that carried it); 0 (no GPS time) changes nothing."""
    monkeypatch.setattr(signing, "unix_time_s", lambda: T_VEHICLE - HOUR_S)
    key = passphrase_to_key(PASSPHRASE)
    link = VehicleLink("unused", LinkConfig(signing_key=key), conn=_FakeConn(255, 190))
    link.target_system = 1
    assert link.conn.mav.signing.timestamp == V0 - 360_000_000     # the injected clock
    v = _vehicle(key)

    def system_time(unix_usec, boot_ms):
        for m in _parse(link.conn.mav, v.mav.system_time_encode(unix_usec, boot_ms).pack(v.mav)):
            link._handle(m)

    system_time(0, 119_000)
    assert (link.telemetry.time_unix_usec, link.telemetry.system_time_boot_ms) == (0, 119_000)
    assert link.conn.mav.signing.timestamp == V0 + 1               # the packet's own timestamp + 1
    system_time(1_700_000_000_500_000, 120_000)
    assert (link.telemetry.time_unix_usec, link.telemetry.system_time_boot_ms) == (1_700_000_000_500_000, 120_000)
    assert link.conn.mav.signing.timestamp == V0 + 50_000          # (unix µs − 2015 in µs) / 10
    assert not note_vehicle_time(link.conn, 1_600_000_000_000_000)  # an older time never lowers it
    assert link.conn.mav.signing.timestamp == V0 + 50_000


# ====================================================================== over real sockets
class SignedMock:
    """``python -m sitl.mock_autopilot --signing-key`` sending to the given UDP ports."""

    def __init__(self, ports, *args):
        outs = [a for p in ports for a in ("--out", f"udpout:127.0.0.1:{p}")]
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", *outs, "--speedup", "5",
                                      "--init-time", "0.5", "--initial-mode", "HOLD", *args], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return self.proc.returncode, out


@pytest.fixture
def mocks():
    started = []

    def start(ports, *args):
        m = SignedMock(ports, *args)
        started.append(m)
        return m

    yield start
    for m in started:
        m.stop()


def signed_link(key_file):
    link = VehicleLink("udpin:127.0.0.1:0", LinkConfig(signing_key=load_signing_key(key_file)))
    return link, link.conn.port.getsockname()[1]


def refused_at_exit(out):
    m = re.search(r"(\d+) refused for their signature", out)
    assert m, out
    return int(m.group(1))


def test_signed_runtime_link_flies_a_signed_mock(tmp_path, mocks):
    key_file = write_key(tmp_path, PASSPHRASE)
    link, port = signed_link(key_file)
    try:
        mock = mocks([port], "--signing-key", str(key_file))
        link.wait_heartbeat(timeout_s=15)
        assert link.wait_for(lambda: link.telemetry.mode == HOLD, 5)
        link.set_mode(MANUAL, timeout_s=5)                          # confirmed from the (signed) HEARTBEAT
        link.arm(timeout_s=5, retry_every_s=0.5)
        assert link.telemetry.armed
        sig = link.conn.mav.signing
        assert sig.secret_key is not None and sig.goodsig_count > 10   # the mock signs what it sends
        assert refused_count(link.conn) == 0 and link.telemetry.bad_data == 0
    finally:
        link.close()
    rc, out = mock.stop()
    assert rc == 0 and "MAVLink 2 signing on" in out
    assert refused_at_exit(out) == 0


def _intruder(kind, port_holder):
    """A ground station spoofing system 255: unsigned MAVLink 2, unsigned MAVLink 1, or the wrong key."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                      dialect="ardupilotmega")
    port_holder.append(conn.port.getsockname()[1])
    if kind == "wrong-key":
        enable_signing(conn, passphrase_to_key("not-the-key"))
    mav = conn.mav
    if kind == "mavlink1":
        mav = V1.MAVLink(conn, srcSystem=255, srcComponent=190)
    return conn, mav


@pytest.mark.parametrize("kind", ["unsigned", "mavlink1", "wrong-key"])
def test_signing_mock_refuses_unsigned_and_wrongly_signed_commands(tmp_path, mocks, kind):
    key_file = write_key(tmp_path, PASSPHRASE)
    observer, port = signed_link(key_file)
    ports = []
    intruder, mav = _intruder(kind, ports)
    try:
        mock = mocks([port, ports[0]], "--signing-key", str(key_file), "--ready-after", "0")
        observer.wait_heartbeat(timeout_s=15)
        assert observer.wait_for(lambda: observer.telemetry.mode == HOLD, 5)
        # a udpin socket answers the address it last heard from: hear the mock first
        assert intruder.recv_match(blocking=True, timeout=5) is not None
        seen, sent = [], 0
        end = time.monotonic() + 2.0                                # 10 s of vehicle time
        while time.monotonic() < end:
            mav.heartbeat_send(V2.MAV_TYPE_GCS, V2.MAV_AUTOPILOT_INVALID, 0, 0, V2.MAV_STATE_ACTIVE)
            mav.command_long_send(1, 1, ARM, 0, 1, FORCE, 0, 0, 0, 0, 0)
            mav.command_long_send(1, 1, V2.MAV_CMD_DO_SET_MODE, 0, V2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL,
                                  0, 0, 0, 0, 0)
            mav.set_mode_send(1, V2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL)
            mav.rc_channels_override_send(1, 1, 1900, 65535, 1900, 65535, 65535, 65535, 65535, 65535)
            sent += 5
            for _ in range(50):
                m = intruder.recv_msg()
                if m is None:
                    break
                seen.append(m.get_type())
            observer.poll()
            observer.send_heartbeat()
            assert observer.telemetry.mode == HOLD and not observer.telemetry.armed
            time.sleep(0.1)
        assert observer.wait_for(lambda: False, 0.5) is False           # a last look at the heartbeats
        assert observer.telemetry.mode == HOLD and not observer.telemetry.armed
        assert "COMMAND_ACK" not in seen                                # the commands were never even answered
        if kind != "wrong-key":
            assert "HEARTBEAT" in seen    # telemetry is signed, not encrypted: a keyless receiver still reads it
        # the same command, signed, works at once: the refusals above were the signature's doing
        observer.set_mode(MANUAL, timeout_s=5)
        observer.arm(timeout_s=5, retry_every_s=0.5)
    finally:
        observer.close()
        intruder.close()
    rc, out = mock.stop()
    assert rc == 0 and "refused a packet without a valid signature on udpout:127.0.0.1:" in out
    assert refused_at_exit(out) >= sent


def test_signed_runtime_ignores_an_unsigned_vehicle(tmp_path):
    link, port = signed_link(write_key(tmp_path, PASSPHRASE))
    try:
        proc = subprocess.Popen([sys.executable, "-m", "sitl.mock_autopilot", "--out", f"udpout:127.0.0.1:{port}",
                                 "--speedup", "5"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            with pytest.raises(LinkError, match="no vehicle HEARTBEAT"):
                link.wait_heartbeat(timeout_s=4)
            assert refused_count(link.conn) > 5 and link.telemetry.bad_data > 5
            assert link.telemetry.mode is None and link.target_system is None
            # MAVLink 2 packets arrived, yet the key is still in place (pymavlink's version switch drops it)
            assert link.conn.mav.signing.secret_key is not None
        finally:
            proc.terminate()
            proc.communicate(timeout=10)
    finally:
        link.close()


def test_a_runtime_restarted_an_hour_behind_flies_the_signed_mock(tmp_path, mocks, monkeypatch):
    """Over UDP, against the mock's ArduPilot timestamp rules: a first runtime session (right
    clock) flies the mock; a second one on the same port, link id 0 again (a new process), with
    its clock an hour behind, is heard by the vehicle after its first packets: mode and arming
    are confirmed, and its timestamp is past both the vehicle's newest and its SYSTEM_TIME."""
    key_file = write_key(tmp_path, PASSPHRASE)
    monkeypatch.setattr(mavutil, "global_link_id", 0)
    link, port = signed_link(key_file)
    try:
        mock = mocks([port], "--signing-key", str(key_file), "--speedup", "1")
        link.wait_heartbeat(timeout_s=15)
        link.set_mode(MANUAL, timeout_s=5)
        assert link.conn.mav.signing.link_id == 0
    finally:
        link.close()
    monkeypatch.setattr(mavutil, "global_link_id", 0)
    monkeypatch.setattr(signing, "unix_time_s", lambda: time.time() - HOUR_S)
    link = VehicleLink(f"udpin:127.0.0.1:{port}", LinkConfig(signing_key=load_signing_key(key_file)))
    try:
        assert link.conn.mav.signing.timestamp < signing_timestamp(time.time() - HOUR_S + 1)
        link.wait_heartbeat(timeout_s=15)
        link.request_telemetry()                                    # SYSTEM_TIME at 1 Hz among the rest
        link.set_mode(HOLD, timeout_s=5)
        link.arm(timeout_s=5, retry_every_s=0.5)
        assert link.telemetry.armed and link.telemetry.mode == HOLD
        assert link.wait_for(lambda: link.telemetry.time_unix_usec > 0, 5)
        assert link.conn.mav.signing.timestamp > rtc_signing_timestamp(link.telemetry.time_unix_usec)
        assert link.conn.mav.signing.timestamp > signing_timestamp(time.time() - 60)   # not an hour behind
    finally:
        link.close()
    rc, out = mock.stop()
    assert rc == 0, out


@pytest.mark.sitl
@pytest.mark.timeout(240)
def test_ardurover_sitl_refuses_a_clock_an_hour_behind_until_the_runtime_has_heard_it(tmp_path):
    """ArduRover SITL signing (SETUP_SIGNING on SERIAL0, which ArduPilot leaves unsigned): on
    SERIAL1 the runtime with its clock an hour behind, once it has heard the vehicle, has its
    mode changes confirmed, and its timestamp is past the vehicle's SYSTEM_TIME; then the same
    stream restarted an hour behind by a sender that never reads is refused (its mode
    command does nothing): what the runtime avoids by signing after what it hears."""
    from sitl.ardurover import ArduRoverSitl
    from sitl_support import assert_no_leftovers, my_children, require_sitl
    require_sitl()
    before = my_children()
    key = passphrase_to_key(PASSPHRASE)
    with ArduRoverSitl(speedup=1.0, workdir=tmp_path / "sitl") as sitl:
        gcs = mavutil.mavlink_connection(sitl.serial0, source_system=255, source_component=190,
                                         dialect="ardupilotmega")
        try:
            assert gcs.wait_heartbeat(timeout=30) is not None
            gcs.mav.setup_signing_send(1, 1, list(key), signing_timestamp(time.time()))

            def mode_seen(timeout_s=3.0):
                while gcs.recv_match(blocking=False) is not None:    # what queued up meanwhile
                    pass
                m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
                while m is not None and m.get_srcSystem() != 1:
                    m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
                return None if m is None else m.custom_mode

            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(signing, "unix_time_s", lambda: time.time() - HOUR_S)
                mp.setattr(mavutil, "global_link_id", 0)
                link = VehicleLink(sitl.serial1, LinkConfig(signing_key=key))
            try:
                link.wait_heartbeat(timeout_s=30)
                link.request_telemetry()
                link.set_mode(HOLD, timeout_s=10)                   # confirmed from the vehicle's HEARTBEAT
                link.set_mode(MANUAL, timeout_s=10)
                assert link.wait_for(lambda: link.telemetry.time_unix_usec > 0, 30, resend=link.request_telemetry,
                                     resend_every_s=5.0)
                assert abs(link.telemetry.time_unix_usec / 1e6 - time.time()) < 10.0     # SITL's GPS time
                assert link.conn.mav.signing.timestamp > rtc_signing_timestamp(link.telemetry.time_unix_usec)
            finally:
                link.close()
            time.sleep(0.5)
            # the same stream (link 0, system 255, component 190) restarted an hour behind, never reading
            assert mode_seen() == MANUAL
            behind = mavutil.mavlink_connection(sitl.serial1, source_system=255, source_component=190,
                                                dialect="ardupilotmega")
            assert behind.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None   # connected (no key yet)
            enable_signing(behind, key, link_id=0, clock=lambda: time.time() - HOUR_S)
            end = time.monotonic() + 3.0
            while time.monotonic() < end:                           # nothing moves its timestamp on
                behind.mav.command_long_send(1, 1, V2.MAV_CMD_DO_SET_MODE, 0, V2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             HOLD, 0, 0, 0, 0, 0)
                time.sleep(0.2)
            assert mode_seen() == MANUAL                            # refused: older than the stream's last
            behind.close()
        finally:
            gcs.close()
    assert_no_leftovers(before)


# ====================================================================== the command lines
def _run(args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)

@pytest.mark.parametrize("mock_signs", [True, False])
def test_usv_runtime_signing_key_reaches_the_link(tmp_path, mocks, mock_signs):
    """``usv-runtime --signing-key``: a signing vehicle is found (then no radar: exit 3); an unsigned
    one is never heard, and the refusals are named in the reason."""
    key_file = write_key(tmp_path, PASSPHRASE)
    port = _free_port()
    mocks([port], *(["--signing-key", str(key_file)] if mock_signs else []))
    r = _run(["runtime.app", "--mission", "examples/buoys.yaml", "--link", f"udpin:127.0.0.1:{port}",
              "--signing-key", str(key_file), "--zenoh-listen", f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}",
              "--connect-timeout", "4", "--position-timeout", "10", "--radar-timeout", "1",
              "--fly-despite-failed-preflight"])   # past the preflight's radar fail, on to the runtime's own link
    assert r.returncode == 3, r.stdout + r.stderr
    assert "vehicle not checked: the link is signed (--signing-key) and MAVSDK's client cannot sign" in r.stdout
    if mock_signs:
        assert "vehicle system 1 found" in r.stdout and "no radar scan" in r.stdout, r.stdout
    else:
        assert "no vehicle HEARTBEAT" in r.stdout and "refused for a missing or wrong signature" in r.stdout, r.stdout


@pytest.mark.parametrize("content", [None, "has a space"])
def test_bad_key_file_exits_2_naming_the_file(tmp_path, content):
    key = tmp_path / "vehicle.key"
    if content is not None:
        key.write_text(content)
    r = _run(["sitl.mock_autopilot", "--out", "udpout:127.0.0.1:9", "--signing-key", str(key)])
    assert r.returncode == 2 and "--signing-key" in r.stderr and str(key) in r.stderr, r.stderr
    r = _run(["runtime.app", "--mission", "examples/buoys.yaml", "--link", "udpin:127.0.0.1:0",
              "--signing-key", str(key)])
    assert r.returncode == 2 and "--signing-key" in r.stderr and str(key) in r.stderr, r.stderr
    assert "nothing sent to the vehicle" in r.stderr


def test_runtime_refuses_a_signing_key_for_the_embedded_simulator(tmp_path):
    r = _run(["runtime.app", "--mission", "examples/buoys.yaml", "--signing-key", str(write_key(tmp_path, "k3y"))])
    assert r.returncode == 2 and "--link" in r.stderr, r.stderr
