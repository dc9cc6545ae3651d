"""MAVLink 2 message signing: key files, the unsigned-message policy, and a pymavlink fix.

Used by the runtime (``usv-runtime --signing-key FILE``) and the mock autopilot
(``usv-mock-autopilot --signing-key FILE``); see ``docs/security.md``.

Key file (:func:`load_signing_key`): one line of text, either

* **64 hexadecimal digits**: the 32-byte secret key itself (QGroundControl's "raw key";
  ``openssl rand -hex 32`` makes one), or
* **a passphrase** (printable ASCII, no spaces): the key is SHA-256 of it, exactly as
  MAVProxy's ``signing setup PASSPHRASE`` / ``signing key PASSPHRASE`` derive it
  (``hashlib.sha256(passphrase.encode("ascii")).digest()``). MAVProxy splits commands on
  whitespace, hence no spaces. (Recent QGroundControl derives keys from passphrases with
  PBKDF2 and its own salt: give it the 64 hex digits instead.)

Whitespace around the line (the trailing newline) is ignored. Anything else — a missing or
unreadable file, an empty one, several lines, a 32-byte binary file, non-ASCII text, an
all-zero key (ArduPilot reads an all-zero key as "signing off") — raises
:class:`SigningKeyError` naming the file; the commands turn it into exit code 2.

What is accepted once signing is on (:func:`enable_signing`): only packets signed with the
key, except RADIO_STATUS and RADIO, which SiK-type radios inject unsigned — the same list
as ArduPilot's ``GCS_Signing.cpp`` ``accept_unsigned_callback`` and MAVProxy's signing
module. pymavlink reports a refused packet (unsigned, MAVLink 1, wrong key, replayed
timestamp) as a ``BAD_DATA`` message whose ``reason`` is ``"Invalid signature"`` (with its
default robust parsing; without it, ``recv_msg`` raises ``MAVError("Invalid signature")``),
and counts it in ``mav.signing.reject_count`` (:func:`refused_count`).

pymavlink 2.4.50's ``check_signature`` records a stream's timestamp *before* it verifies the
signature, so one forged packet carrying the (link id, system, component) of a genuine peer
and a far-future timestamp makes every later genuine packet of that stream look replayed.
:func:`enable_signing` therefore checks the signature first and lets pymavlink's own check
(timestamps, replay window) run only on packets whose signature is right, as the MAVLink C
library does (``mavlink_signature_check``). It also switches the connection to MAVLink 2
first (:func:`force_mavlink2`): otherwise pymavlink silently drops the key when the first
MAVLink 2 packet arrives.

Outgoing timestamps (10 µs units since 2015-01-01 UTC) must keep increasing. ArduPilot
(``mavlink_signature_check`` in the MAVLink C library, ``GCS_Signing.cpp``) refuses a packet
whose timestamp is not newer than the last one accepted from the same (link id, system,
component), and a stream it has not seen yet whose timestamp is more than 60 s behind its own;
its own timestamp is at least the newest it accepted, the stored one + 60 s after a reboot,
and its UTC (``GCS_MAVLINK::update_signing_timestamp``, called from ``AP_RTC::set_utc_usec``:
GPS time, or a SYSTEM_TIME it is allowed to take). A companion computer that booted
without a real-time clock or NTP signs with a clock that is behind, and everything it sends
is refused. So the runtime's timestamp (:func:`enable_signing` with ``stay_ahead``) starts at
no less than the newest of: its own clock (:func:`unix_time_s`), every validly signed
timestamp received + 1, and the vehicle's SYSTEM_TIME Unix time (:func:`note_vehicle_time`).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import string
import time
import types
from pathlib import Path

KEY_LEN = 32
MAX_KEY_FILE_BYTES = 4096
SIGNATURE_INVALID = "Invalid signature"
"""``BAD_DATA.reason`` of a packet pymavlink refused for its signature."""
MSG_ID_RADIO_STATUS = 109
MSG_ID_RADIO = 166
ACCEPT_UNSIGNED = frozenset({MSG_ID_RADIO_STATUS, MSG_ID_RADIO})
"""Message ids accepted without a (valid) signature, as ArduPilot and MAVProxy do."""
SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01T00:00:00Z, the zero of MAVLink 2 signing timestamps."""
TICKS_PER_S = 100_000
"""Signing timestamp units (10 µs) per second."""
NEW_STREAM_WINDOW = 60 * TICKS_PER_S
"""How far (60 s) a new stream's first timestamp may lag the receiver's (``mavlink_signature_check``)."""
_HEX = frozenset(string.hexdigits)
_PASSPHRASE_CHARS = frozenset(string.ascii_letters + string.digits + string.punctuation)


class SigningKeyError(ValueError):
    """The signing key file cannot be used (the message names the file and why)."""


def passphrase_to_key(passphrase: str) -> bytes:
    """MAVProxy's passphrase → key: SHA-256 of the ASCII passphrase (32 bytes)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def parse_key_text(text: str) -> bytes:
    """The key a key file's text stands for (module docstring); ValueError says why not."""
    s = text.strip()
    if not s:
        raise ValueError("it is empty (expected 64 hex digits or a passphrase)")
    if "\n" in s or "\r" in s:
        raise ValueError("it holds more than one line (expected 64 hex digits or a passphrase on one line)")
    if len(s) == 2 * KEY_LEN and set(s) <= _HEX:
        key = bytes.fromhex(s)
    else:
        bad = sorted(set(s) - _PASSPHRASE_CHARS)
        if bad:
            what = "spaces" if all(c.isspace() for c in bad) else f"characters {''.join(bad)!r}"
            raise ValueError(f"the passphrase contains {what}: use printable ASCII without spaces "
                             "(what MAVProxy's 'signing setup PASSPHRASE' accepts) or 64 hex digits")
        key = passphrase_to_key(s)
    if not any(key):
        raise ValueError("the key is all zeros, which ArduPilot takes as 'signing disabled'")
    return key


def load_signing_key(path: str | os.PathLike, warn=None) -> bytes:
    """Read a key file (module docstring). ``warn(text)`` is called when the file is readable
    by group or others (the key is a shared secret). Raises :class:`SigningKeyError`."""
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise SigningKeyError(f"signing key file {str(p)!r} is not a regular file")
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise SigningKeyError(f"signing key file {str(p)!r} is {st.st_size} bytes: expected one line "
                                  "(64 hex digits or a passphrase)")
        data = p.read_bytes()
    except SigningKeyError:
        raise
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {str(p)!r} does not exist") from None
    except OSError as e:
        raise SigningKeyError(f"cannot read signing key file {str(p)!r}: {e.strerror or e}") from None
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key file {str(p)!r} is not ASCII text: expected 64 hex digits or a "
                              "passphrase (a raw 32-byte binary key must be written as hex)") from None
    try:
        key = parse_key_text(text)
    except ValueError as e:
        raise SigningKeyError(f"signing key file {str(p)!r}: {e}") from None
    if warn is not None and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        warn(f"signing key file {str(p)!r} is accessible by other users (mode {stat.S_IMODE(st.st_mode):o}); "
             f"chmod 600 it")
    return key


def unix_time_s() -> float:
    """The host's Unix time, the start of the outgoing signing timestamp (tests replace it)."""
    return time.time()


def signing_timestamp(unix_s: float) -> int:
    """A Unix time as a signing timestamp (10 µs since 2015-01-01; 0 before), as pymavlink's
    ``setup_signing`` computes it."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


def rtc_signing_timestamp(time_unix_usec: int) -> int:
    """ArduPilot's ``GCS_MAVLINK::update_signing_timestamp``: whole Unix seconds, less the 2015
    epoch when later than it, in 10 µs units."""
    s = int(time_unix_usec) // 1_000_000
    if s > SIGNING_EPOCH_UNIX_S:
        s -= SIGNING_EPOCH_UNIX_S
    return s * TICKS_PER_S


def packet_timestamp(msgbuf) -> int:
    """The 48-bit timestamp of a signed MAVLink 2 packet (the signature's bytes 1-6, little-endian)."""
    return int.from_bytes(bytes(msgbuf[-12:-6]), "little")


def raise_timestamp(mav, timestamp: int) -> bool:
    """Make the next outgoing timestamp at least ``timestamp`` (never lower it); True if raised."""
    signing = getattr(mav, "signing", None)
    if signing is None or signing.secret_key is None or timestamp <= signing.timestamp:
        return False
    signing.timestamp = int(timestamp)
    return True


def note_vehicle_time(conn, time_unix_usec: int, clock=None) -> bool:
    """The vehicle's SYSTEM_TIME: keep the outgoing timestamp at or above its Unix time (and the
    host clock); ``time_unix_usec`` 0 (no GPS time on the vehicle) is ignored. True if raised."""
    mav = getattr(conn, "mav", conn)
    floor = signing_timestamp((clock or unix_time_s)())
    if time_unix_usec:
        floor = max(floor, (int(time_unix_usec) - SIGNING_EPOCH_UNIX_S * 1_000_000) // 10)
    return raise_timestamp(mav, floor)


def allow_unsigned(mav, msg_id: int) -> bool:
    """pymavlink ``allow_unsigned_callback``: RADIO_STATUS and RADIO only."""
    return msg_id in ACCEPT_UNSIGNED


def _check_signature_first(mav, msgbuf, src_system: int, src_component: int) -> bool:
    """Verify the signature before pymavlink's timestamp bookkeeping (module docstring); then,
    with ``stay_ahead``, keep the outgoing timestamp above the one accepted."""
    key = mav.signing.secret_key
    if key is None or len(msgbuf) < 13:
        return False
    expected = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
        return False
    if not type(mav).check_signature(mav, msgbuf, src_system, src_component):
        return False
    if getattr(mav, "_usv_stay_ahead", False):
        # pymavlink (like the C library) only raises its timestamp *to* the one received: a
        # vehicle that has just accepted our last timestamp T may sign its next packet with T,
        # and a restarted runtime answering with T again would be refused as a replay
        raise_timestamp(mav, packet_timestamp(msgbuf) + 1)
    return True


def harden(mav, stay_ahead: bool | None = None) -> None:
    """Make one pymavlink ``MAVLink`` object verify signatures before recording timestamps;
    ``stay_ahead``: sign after every validly signed timestamp received (+1); None keeps the
    object's setting (off at first)."""
    if stay_ahead is not None or not hasattr(mav, "_usv_stay_ahead"):
        mav._usv_stay_ahead = bool(stay_ahead)
    mav.check_signature = types.MethodType(_check_signature_first, mav)


def force_mavlink2(conn) -> None:
    """Switch a ``mavutil`` connection to MAVLink 2 now, for good.

    A process that imported ``mavutil`` without ``MAVLINK20`` in its environment starts its
    connections on the MAVLink 1 dialect module, and ``mavfile.auto_mavlink_version`` replaces
    ``conn.mav`` with a *new* MAVLink 2 object when the first MAVLink 2 byte arrives — dropping
    any signing set up on the old one (measured with pymavlink 2.4.50: the key is gone and that
    first, unsigned packet is accepted). Setting ``conn.mav.WIRE_PROTOCOL_VERSION`` does not help:
    packing reads the dialect module's own constant. Doing that switch ourselves before
    ``setup_signing`` (pymavlink's own routine, which also clears ``first_byte`` so it never runs
    again) keeps the key for the connection's life."""
    if getattr(conn, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0" or getattr(conn, "first_byte", False):
        conn.auto_mavlink_version(b"\xfd")
    mod = __import__(type(conn.mav).__module__, fromlist=["WIRE_PROTOCOL_VERSION"])
    if getattr(mod, "WIRE_PROTOCOL_VERSION", None) != "2.0":
        raise RuntimeError(f"pymavlink connection still uses {mod.__name__}: MAVLink 2 is needed for signing")


def enable_signing(conn, key: bytes, link_id: int | None = None, clock=None, stay_ahead: bool = True) -> None:
    """Sign everything ``conn`` (a ``mavutil`` connection) sends and refuse every incoming packet
    not signed with ``key`` (RADIO_STATUS/RADIO excepted). MAVLink 2 framing is forced. The first
    timestamp is ``clock()`` (Unix seconds; default :func:`unix_time_s`); ``stay_ahead`` (the
    runtime) keeps it above every timestamp received, ``False`` is the MAVLink C library's own
    rule (the mock autopilot, as ArduPilot)."""
    if len(key) != KEY_LEN:
        raise ValueError(f"a MAVLink signing key is {KEY_LEN} bytes, got {len(key)}")
    force_mavlink2(conn)
    conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=allow_unsigned,
                       initial_timestamp=signing_timestamp((clock or unix_time_s)()), link_id=link_id)
    harden(conn.mav, stay_ahead)


def refused_count(conn) -> int:
    """Incoming packets refused for their signature so far on ``conn`` (0 without signing)."""
    signing = getattr(getattr(conn, "mav", None), "signing", None)
    return int(getattr(signing, "reject_count", 0) or 0)
