"""Radar input and runtime status over Zenoh (docs/interfaces.md: "Radar scans over Zenoh", "Runtime
status over Zenoh").

- :func:`open_session`: a Zenoh session in peer mode from ``--zenoh-config`` /
  ``--zenoh-connect`` / ``--zenoh-listen``.
- :class:`RadarSubscriber`: subscribes to the LaserScan key (default ``usv/radar/scan``),
  decodes with :func:`runtime.laserscan.decode_laserscan` and keeps the newest good scan with
  its local receive time. A malformed payload is counted and dropped; nothing a publisher
  sends can raise in the runtime.
- :class:`StatusPublisher`: JSON status on ``usv/runtime/status``.

Zenoh-python 1.x API as used here: ``zenoh.open(zenoh.Config)``; ``Config.from_file(path)``,
``Config.insert_json5(key, json5_text)`` (the value is JSON *text*: ``'"peer"'``,
``'["tcp/127.0.0.1:7447"]'``, ``'false'``); ``Config.get_json(key)`` returns JSON text
(``'null'`` when unset); ``session.declare_subscriber(key, callable)`` runs the callable on a
Zenoh thread for each :class:`zenoh.Sample` and returns a :class:`zenoh.Subscriber` to keep and
``undeclare()``; ``sample.kind`` is ``zenoh.SampleKind.PUT``/``DELETE``;
``sample.payload.to_bytes()``; ``session.declare_publisher(key, encoding=...)`` and
``publisher.put(bytes)``.
"""

from __future__ import annotations

import enum
import json
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import PurePath

import numpy as np
import zenoh

from runtime.laserscan import MalformedScan, Scan, decode_laserscan

DEFAULT_RADAR_KEY = "usv/radar/scan"
DEFAULT_TRUTH_KEY = "usv/sim/truth"
"""Where ``usv-sim-world`` publishes each scan's truth (JSON ``{"t", "obstacles": [{"id", "x", "y",
"radius_m"}]}``, local ENU): the embedded mode records it live."""
DEFAULT_STATUS_KEY = "usv/runtime/status"


# --------------------------------------------------------------------------- session
def undeclare(entity) -> None:
    """Undeclare a Zenoh subscriber or publisher, if any; the session may already be closed,
    and undeclaring is then moot."""
    if entity is not None:
        try:
            entity.undeclare()
        except Exception:
            pass


def _endpoint_list(endpoints) -> list[str]:
    if endpoints is None:
        return []
    if isinstance(endpoints, str):  # one endpoint passed bare, not a list of characters
        endpoints = [endpoints]
    out = [str(e) for e in endpoints]
    for e in out:
        if "/" not in e:
            raise ValueError(f"Zenoh endpoint {e!r} is not of the form proto/address (e.g. tcp/127.0.0.1:7447)")
    return out


def session_config(connect: Iterable[str] = (), listen: Iterable[str] = (),
                   config_file: str | PurePath | None = None) -> zenoh.Config:
    """The :class:`zenoh.Config` :func:`open_session` opens.

    Order: the JSON5 ``config_file`` when given (``zenoh.Config.from_file``), else the Zenoh
    defaults; mode ``peer`` unless the file sets a mode (an operator's ``client`` config to a
    router is respected); then ``connect``/``listen`` replace ``connect/endpoints`` /
    ``listen/endpoints`` when non-empty, and explicit endpoints switch multicast scouting off
    (so loopback tests and point-to-point links don't discover strangers on the LAN).
    """
    connect = _endpoint_list(connect)
    listen = _endpoint_list(listen)
    config = zenoh.Config.from_file(str(config_file)) if config_file is not None else zenoh.Config()
    if json.loads(config.get_json("mode")) is None:
        config.insert_json5("mode", json.dumps("peer"))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect or listen:
        config.insert_json5("scouting/multicast/enabled", "false")
    return config


def open_session(connect: Iterable[str] = (), listen: Iterable[str] = (),
                 config_file: str | PurePath | None = None) -> zenoh.Session:
    """Open a Zenoh session (see :func:`session_config`). A peer whose connect endpoint is not
    up yet still opens (Zenoh retries in the background); close it with ``session.close()``."""
    return zenoh.open(session_config(connect, listen, config_file))


# --------------------------------------------------------------------------- radar
CLOCK_RESET_S = 2.0
"""A scan stamped this much before the kept one starts a new epoch instead of being dropped."""


class RadarSubscriber:
    """Newest good radar scan from a Zenoh key, thread-safe.

    The callback runs on a Zenoh thread; every read goes through one lock. Counters:

    - ``received``: PUT samples seen (good, malformed and dropped alike; DELETE samples are
      ignored and not counted);
    - ``malformed``: payloads :func:`decode_laserscan` refused (also any unexpected error while
      handling a sample, so the Zenoh thread never sees an exception); ``last_error`` keeps the
      reason of the latest one;
    - ``out_of_order``: good scans whose stamp is older than the kept scan's (dropped);
    - ``clock_resets``: good scans whose stamp is older than the kept one by more than
      ``CLOCK_RESET_S`` — the sensor or the simulator restarted its clock. These are kept
      (a fresh epoch), or a restarted radar would be ignored for ever;
    - ``duplicates``: good scans with the same stamp as the kept one (dropped: a republished
      scan must not make a stuck sensor look fresh).

    The receive time is taken from ``clock`` (default ``time.monotonic``) when the sample
    arrives; :meth:`age_s` measures from it.
    """

    def __init__(self, session: zenoh.Session, key: str = DEFAULT_RADAR_KEY,
                 clock: Callable[[], float] = time.monotonic):
        self.key = str(key)
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: tuple[Scan, float] | None = None
        self.received = 0
        self.malformed = 0
        self.out_of_order = 0
        self.duplicates = 0
        self.clock_resets = 0
        self.last_error: str | None = None
        self._subscriber = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            received_at = float(self._clock())
            with self._lock:
                self.received += 1
            scan = decode_laserscan(sample.payload.to_bytes())
        except MalformedScan as exc:
            self._count_malformed(str(exc))
            return
        except Exception as exc:  # never let anything escape onto the Zenoh thread
            self._count_malformed(f"{type(exc).__name__}: {exc}")
            return
        with self._lock:
            if self._latest is not None:
                kept = self._latest[0].stamp_s
                if scan.stamp_s < kept - CLOCK_RESET_S:
                    self.clock_resets += 1
                elif scan.stamp_s < kept:
                    self.out_of_order += 1
                    return
                if scan.stamp_s == kept:
                    self.duplicates += 1
                    return
            self._latest = (scan, received_at)

    def _count_malformed(self, reason: str) -> None:
        with self._lock:
            self.malformed += 1
            self.last_error = reason

    def latest(self) -> tuple[Scan, float] | None:
        """``(scan, received_at)`` of the newest good scan, or ``None`` before the first."""
        with self._lock:
            return self._latest

    def age_s(self, now: float | None = None) -> float:
        """Seconds since the newest good scan arrived (on ``clock``); ``inf`` before the first."""
        with self._lock:
            latest = self._latest
        if latest is None:
            return math.inf
        return (float(self._clock()) if now is None else float(now)) - latest[1]

    def stats(self) -> dict:
        """Counters and age, for the status message."""
        with self._lock:
            out = {"received": self.received, "malformed": self.malformed,
                   "out_of_order": self.out_of_order, "duplicates": self.duplicates,
                   "clock_resets": self.clock_resets,
                   "last_error": self.last_error,
                   "stamp_s": None if self._latest is None else self._latest[0].stamp_s}
        out["age_s"] = self.age_s()
        return out

    def close(self) -> None:
        """Undeclare the subscriber (idempotent; the session stays open: its owner closes it)."""
        sub, self._subscriber = self._subscriber, None
        undeclare(sub)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- status
def to_jsonable(value):
    """``value`` with numpy scalars/arrays as Python numbers/lists, tuples as lists, enums by
    name, paths as strings, non-string keys as strings, and NaN/±inf as ``None`` (JSON null).
    Anything else raises ``TypeError`` (a programming error, caught by the tests)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, np.ndarray):
        return [to_jsonable(v) for v in value.tolist()] if value.ndim else to_jsonable(value.item())
    if isinstance(value, Mapping):
        return {(k if isinstance(k, str) else str(to_jsonable(k))): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    raise TypeError(f"status value of type {type(value).__name__} is not JSON-serialisable")


def encode_status(status: Mapping) -> bytes:
    """Compact UTF-8 JSON of a status dict (see :func:`to_jsonable`)."""
    return json.dumps(to_jsonable(status), allow_nan=False, separators=(",", ":")).encode("utf-8")


class StatusPublisher:
    """Publishes the runtime status as JSON (encoding ``application/json``) on one key.

    The fields (docs/interfaces.md): time, phase, active module, buoy index, accumulated
    circumnavigation angle, rudder command, obstacle state, link health; the caller builds the
    dict, this class only serialises and publishes it.
    """

    def __init__(self, session: zenoh.Session, key: str = DEFAULT_STATUS_KEY):
        self.key = str(key)
        self._publisher = session.declare_publisher(self.key, encoding=zenoh.Encoding.APPLICATION_JSON)
        self.published = 0

    def publish(self, status: Mapping) -> bytes:
        """Serialise and put one status message; returns the bytes sent."""
        payload = encode_status(status)
        if self._publisher is None:
            raise RuntimeError("StatusPublisher is closed")
        self._publisher.put(payload)
        self.published += 1
        return payload

    def close(self) -> None:
        """Undeclare the publisher (idempotent)."""
        pub, self._publisher = self._publisher, None
        undeclare(pub)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- operator commands
OPERATOR_COMMANDS = ("resume", "pause")
DEFAULT_COMMAND_KEY = "usv/runtime/command"


def parse_command(payload: bytes) -> str:
    """An operator command: the bare word (``resume``) or JSON ``{"command": "resume"}``;
    ValueError naming what was wrong otherwise."""
    try:
        text = payload.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None
    word = text
    if text.startswith("{"):
        try:
            word = json.loads(text).get("command")
        except (json.JSONDecodeError, AttributeError):
            raise ValueError(f"not a JSON object with a 'command': {text[:60]!r}") from None
    if not isinstance(word, str) or word.strip().lower() not in OPERATOR_COMMANDS:
        raise ValueError(f"unknown command {str(word)[:60]!r} (known: {', '.join(OPERATOR_COMMANDS)})")
    return word.strip().lower()


class CommandSubscriber:
    """The operator's commands on one Zenoh key (``resume``, ``pause``), queued for the runner's
    loop to take; a malformed one is kept as its error text so that the runner can log it."""

    def __init__(self, session: zenoh.Session, key: str = DEFAULT_COMMAND_KEY):
        self.key = str(key)
        self._lock = threading.Lock()
        self._queue: list[tuple[str | None, str | None]] = []
        self._subscriber = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            item = (parse_command(sample.payload.to_bytes()), None)
        except ValueError as e:
            item = (None, str(e))
        with self._lock:
            self._queue.append(item)

    def take(self) -> list[tuple[str | None, str | None]]:
        """The commands since the last call, oldest first, as (command, None) or (None, error)."""
        with self._lock:
            out, self._queue = self._queue, []
        return out

    def close(self) -> None:
        sub, self._subscriber = self._subscriber, None
        undeclare(sub)
