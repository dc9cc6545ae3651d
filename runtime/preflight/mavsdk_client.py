"""The vehicle through MAVSDK, an independent second MAVLink client: connection strings,
the facts the checks judge, and parameter writes for ``--fix``.

MAVSDK 4 (``pip install mavsdk``) runs its C++ core in this process through a bundled
library (``mavsdk/lib/libcmavsdk.so``): no ``mavsdk_server`` process is started, and
:class:`Session` destroys the instance — its threads and sockets — on every way out, so the
runtime can open the same connection after it. MAVSDK's own log lines are kept off the console.

What is asked of the vehicle: discovery (HEARTBEAT), AUTOPILOT_VERSION (Info plugin), health
and GPS (Telemetry: SYS_STATUS, EKF_STATUS_REPORT, GPS_RAW_INT, HOME_POSITION), every
parameter (Param: PARAM_REQUEST_LIST), the HEARTBEAT itself, SYS_STATUS's enabled sensors and
AVAILABLE_MODES (MAVLink direct: MAV_CMD_REQUEST_MESSAGE 435). Nothing is written except by :func:`write_params`.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import re
import socket
import threading
import time

from runtime.preflight.facts import ParamChange, VehicleFacts

MAVSDK_SYSTEM_ID = 245
"""MAVSDK's ground-station system id, not the runtime's 255: the GCS failsafe watches only
SYSID_MYGCS, so the preflight's client never stands in for the runtime."""
SERIAL_BAUD_DEFAULT = 115200
"""pymavlink's default baud rate for a serial device given without one."""
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
"""SYS_STATUS sensor bit of the pre-arm checks: ArduPilot sets it present always, enabled only
while some arming check is enabled, healthy when armed or the checks pass
(libraries/GCS_MAVLink/GCS.cpp, ``GCS::update_sensor_status_flags``)."""
MAV_CMD_REQUEST_MESSAGE, AVAILABLE_MODES_ID = 512, 435
ARMING_TEXT = re.compile(r"^(PreArm|Arm): ")

_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}


class _DaemonThreads(concurrent.futures.ThreadPoolExecutor):
    """The event loop's executor for MAVSDK's blocking calls (its asyncio plugins run each in
    ``loop.run_in_executor(None, …)``): each call on a daemon thread of its own. A call that never
    returns — ``get_all_params`` through a router that drops the answers — is abandoned at its
    ``asyncio.wait_for`` timeout; the default executor would hold the process at the end of
    ``asyncio.run`` (which joins its threads) and again at interpreter exit. A ThreadPoolExecutor
    only because the loop takes no other kind; its pool is never used."""

    def submit(self, fn, /, *args, **kwargs):
        future = concurrent.futures.Future()

        def call():
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args, **kwargs))
                except BaseException as e:   # handed to the awaiting coroutine, as an executor does
                    future.set_exception(e)
        threading.Thread(target=call, name="mavsdk-call", daemon=True).start()
        return future

    def shutdown(self, wait=True, *, cancel_futures=False):
        """Nothing to join: a call still blocked is abandoned (its thread is a daemon)."""


def _run(coroutine):
    """``asyncio.run`` with :class:`_DaemonThreads` as the loop's default executor."""
    with asyncio.Runner() as runner:
        runner.get_loop().set_default_executor(_DaemonThreads())
        return runner.run(coroutine)


class ConnectionStringError(ValueError):
    """A connection string MAVSDK cannot take."""


def mavsdk_url(connection: str) -> str:
    """The MAVSDK URL of a pymavlink connection string (``usv-runtime --link``): ``udpin:H:P`` and
    ``udp:H:P`` → ``udpin://H:P``, ``udpout:H:P`` → ``udpout://H:P``, ``tcp:H:P`` → ``tcpout://H:P``,
    ``tcpin:H:P`` → ``tcpin://H:P``, a serial device ``/dev/ttyUSB0[,BAUD]`` →
    ``serial:///dev/ttyUSB0:BAUD``. Raises :class:`ConnectionStringError`."""
    text = connection.strip()
    if text.startswith("/") or re.fullmatch(r"COM\d+(,\d+)?", text, re.IGNORECASE):
        device, _, baud = text.partition(",")
        if baud and not (baud.isdigit() and int(baud) > 0):
            raise ConnectionStringError(f"{connection!r}: the baud rate after the comma must be a positive integer")
        return f"serial://{device}:{baud or SERIAL_BAUD_DEFAULT}"
    scheme, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in _SCHEMES or not host or not port:
        raise ConnectionStringError(f"{connection!r} is not a connection string the preflight understands: udpin:HOST:"
                                    "PORT, udp:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial "
                                    "device such as /dev/ttyUSB0,57600")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ConnectionStringError(f"{connection!r}: port {port!r} is not a number from 1 to 65535")
    return f"{_SCHEMES[scheme]}://{host}:{int(port)}"


def tcp_refusal(url: str, timeout_s: float = 1.0) -> str:
    """Why a ``tcpout://HOST:PORT`` URL on which no autopilot answered cannot be connected to, as
    the operating system says (``connection refused``: nothing listens there); empty when a
    connection opens (something listens but sends no HEARTBEAT), or for another scheme. Asked
    only after MAVSDK found nothing, so it never stands between an autopilot and its client."""
    m = re.fullmatch(r"tcpout://(.+):(\d+)", url)
    if not m:
        return ""
    try:
        with socket.create_connection((m[1], int(m[2])), timeout=timeout_s):
            return ""
    except ConnectionRefusedError:
        return "connection refused"
    except TimeoutError:
        return f"no TCP answer within {timeout_s:g} s"
    except OSError as e:
        return (e.strerror or str(e)).lower()


def _quiet_log() -> None:
    from mavsdk import log_subscribe
    log_subscribe(lambda level, message, file, line: True)   # True: MAVSDK prints nothing itself


class Session:
    """One MAVSDK instance on one connection, destroyed on exit (``async with``)."""

    def __init__(self, url: str):
        self.url = url
        self.mavsdk = None

    async def __aenter__(self) -> "Session":
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
        _quiet_log()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        config.system_id = MAVSDK_SYSTEM_ID
        self.mavsdk = Mavsdk(config)
        try:
            await self.mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as e:
            self.mavsdk.destroy()
            raise ConnectionStringError(f"MAVSDK cannot open {self.url}: {e}") from None
        return self

    async def __aexit__(self, *exc) -> None:
        self.mavsdk.destroy()

    async def autopilot(self, timeout_s: float):
        return await self.mavsdk.first_autopilot(timeout_s=timeout_s)


async def _first(stream, timeout_s: float):
    """The first value of an async generator within ``timeout_s``, else None; the generator closed."""
    async def take():
        async for value in stream:
            return value
    try:
        return await asyncio.wait_for(take(), timeout_s)
    except asyncio.TimeoutError:
        return None
    finally:
        await stream.aclose()


async def _collect_arming_texts(telemetry, into: list[str]) -> None:
    async for status in telemetry.subscribe_status_text():
        if ARMING_TEXT.match(status.text):
            into.append(status.text)


async def _version(system) -> tuple[tuple[int, int, int] | None, str]:
    from mavsdk.asyncio.plugins.info.info import InfoAsync
    try:
        v = await asyncio.wait_for(InfoAsync(system).get_version(), 3.0)
    except Exception:   # InfoError, a timeout: the version is then "not reported"
        return None, ""
    return (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch), v.flight_sw_version_type.name.lower()


async def _modes(direct, system_id: int, timeout_s: float = 1.5, requests: int = 3) -> tuple[int, ...] | None:
    """The mode numbers the vehicle lists in AVAILABLE_MODES; None when it answers with none, or
    the list is still incomplete after ``requests`` requests (a lossy link): a partial list
    would read as modes missing."""
    from mavsdk.plugins.mavlink_direct import MavlinkMessage
    got: dict[int, int] = {}
    total = [None]

    async def collect():
        async for msg in direct.subscribe_message("AVAILABLE_MODES"):
            fields = json.loads(msg.fields_json)
            got[int(fields["mode_index"])] = int(fields["custom_mode"])
            total[0] = int(fields["number_modes"])
            if len(got) >= total[0]:
                return
    task = asyncio.create_task(collect())
    await asyncio.sleep(0.1)   # subscribed before asking
    request = {"target_system": system_id, "target_component": 1, "command": MAV_CMD_REQUEST_MESSAGE,
               "confirmation": 0, "param1": AVAILABLE_MODES_ID, **{f"param{i}": 0 for i in range(2, 8)}}
    for _ in range(max(1, requests)):
        await direct.send_message(MavlinkMessage("COMMAND_LONG", MAVSDK_SYSTEM_ID, 190, system_id, 1,
                                                 json.dumps(request)))
        try:
            await asyncio.wait_for(asyncio.shield(task), timeout_s)
            break
        except asyncio.TimeoutError:
            pass
    task.cancel()
    complete = total[0] is not None and len(got) >= total[0]
    return tuple(sorted(set(got.values()))) if got and complete else None


async def _collect_prearm_enabled(direct, into: list) -> None:
    """Keeps ``into[0]``: whether the last SYS_STATUS has the pre-arm check enabled."""
    async for msg in direct.subscribe_message("SYS_STATUS"):
        fields = json.loads(msg.fields_json)
        into[0] = bool(int(fields["onboard_control_sensors_enabled"]) & MAV_SYS_STATUS_PREARM_CHECK)


async def _wait_ready(telemetry, armed: bool, deadline: float, prearm_enabled: list | None = None) -> tuple:
    """Health and GPS, polled until position, home and the pre-arm checks are good (or not
    enabled: nothing to wait for) or ``deadline``."""
    prearm_enabled = prearm_enabled if prearm_enabled is not None else [None]
    while True:
        health = await _first(telemetry.subscribe_health(), 2.0)
        gps = await _first(telemetry.subscribe_gps_info(), 2.0)
        ready = (health is not None and gps is not None and gps.fix_type.value >= 3 and health.is_global_position_ok
                 and health.is_home_position_ok and (health.is_armable or armed or prearm_enabled[0] is False))
        if ready or time.monotonic() >= deadline:
            return health, gps
        await asyncio.sleep(0.5)


async def _params(system) -> tuple[dict[str, float], frozenset[str]]:
    from mavsdk.asyncio.plugins.param.param import ParamAsync
    try:
        every = await asyncio.wait_for(ParamAsync(system).get_all_params(), 60.0)
    except Exception:   # ParamError, a timeout: then no parameter is known and the checks say so
        return {}, frozenset()
    ints = {p.name: float(p.value) for p in every.int_params}
    return {**{p.name: float(p.value) for p in every.float_params}, **ints}, frozenset(ints)


async def _gather(url: str, connect_timeout_s: float, wait_s: float) -> VehicleFacts:
    from mavsdk.asyncio.plugins.mavlink_direct.mavlink_direct import MavlinkDirectAsync
    from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync
    t0 = time.monotonic()
    async with Session(url) as session:
        system = await session.autopilot(connect_timeout_s)
        if system is None:
            waited = time.monotonic() - t0
            return VehicleFacts(found=False, connection=url, waited_s=waited, refused=tcp_refusal(url))
        system_id = await system.get_system_id()
        direct, telemetry = MavlinkDirectAsync(system), TelemetryAsync(system)
        heartbeat = await _first(direct.subscribe_message("HEARTBEAT"), 3.0)
        hb = json.loads(heartbeat.fields_json) if heartbeat is not None else {}
        armed = bool(hb.get("base_mode", 0) & MAV_MODE_FLAG_SAFETY_ARMED)
        texts: list[str] = []
        prearm_enabled: list = [None]
        listeners = [asyncio.create_task(_collect_arming_texts(telemetry, texts)),
                     asyncio.create_task(_collect_prearm_enabled(direct, prearm_enabled))]
        try:
            version, version_type = await _version(system)
            health, gps = await _wait_ready(telemetry, armed, time.monotonic() + wait_s, prearm_enabled)
            params, int_names = await _params(system)
            modes = await _modes(direct, system_id)
        finally:
            for task in listeners:
                task.cancel()
        return VehicleFacts(
            found=True, connection=url, waited_s=time.monotonic() - t0, system_id=system_id,
            autopilot=(await system.autopilot_type()).name.lower(), mav_type=hb.get("type"), version=version,
            version_type=version_type, gps_fix_type=gps.fix_type.value if gps else 0,
            satellites=gps.num_satellites if gps else 0,
            global_position_ok=bool(health and health.is_global_position_ok),
            home_ok=bool(health and health.is_home_position_ok), armable=bool(health and health.is_armable),
            armed=armed, prearm_check_enabled=prearm_enabled[0], prearm_texts=tuple(texts), params=params,
            int_params=int_names, modes=modes)


def gather_vehicle(url: str, connect_timeout_s: float = 10.0, wait_s: float = 30.0) -> VehicleFacts:
    """The facts of the first autopilot on ``url`` (a MAVSDK URL, :func:`mavsdk_url`): found within
    ``connect_timeout_s``, then up to ``wait_s`` for its position and pre-arm checks. Raises
    :class:`ConnectionStringError` when MAVSDK cannot open ``url``."""
    return _run(_gather(url, connect_timeout_s, wait_s))


async def _write(url: str, changes: list[ParamChange], int_names: frozenset[str], connect_timeout_s: float):
    from mavsdk.asyncio.plugins.param.param import ParamAsync
    async with Session(url) as session:
        system = await session.autopilot(connect_timeout_s)
        if system is None:
            return {c.name: "the vehicle did not answer" for c in changes}
        param, errors = ParamAsync(system), {}
        for c in changes:
            try:
                if c.name in int_names:
                    await param.set_param_int(c.name, int(round(c.value)))
                else:
                    await param.set_param_float(c.name, float(c.value))
                errors[c.name] = None
            except Exception as e:   # ParamError (TIMEOUT, WRONG_TYPE, …): reported, the next one tried
                errors[c.name] = str(e).split(";")[0]
        return errors


def write_params(url: str, changes: list[ParamChange], int_names: frozenset[str],
                 connect_timeout_s: float = 10.0) -> dict[str, str | None]:
    """Write ``changes`` with MAVSDK's Param plugin: {name: None, or MAVSDK's complaint}. The
    caller reads them back with a fresh :func:`gather_vehicle` (what the vehicle now holds)."""
    return _run(_write(url, changes, int_names, connect_timeout_s))
