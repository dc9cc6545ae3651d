"""What the preflight checks judge: facts gathered from the vehicle, the radar and the policy
files, and what the runtime will rely on. Plain values, no I/O: the checks
(:mod:`runtime.preflight.checks`) are pure functions of them."""

from __future__ import annotations

from dataclasses import dataclass, field

from runtime.vehicle import VehicleProfile

PASS, WARN, UNKNOWN, FAIL = "pass", "warn", "unknown", "fail"
LEVELS = (PASS, WARN, UNKNOWN, FAIL)
CAUTIONS = (WARN, UNKNOWN)
"""Levels that are warnings: an unknown is a risk nobody could check, so it counts as a warn
(``--strict`` refuses it; ``usv-runtime`` prints it and goes on)."""


@dataclass(frozen=True)
class Check:
    """One line of the preflight table."""

    id: str
    """Stable name, e.g. ``vehicle.boat`` (for ``--json`` and for tests)."""
    level: str
    """:data:`PASS`, :data:`WARN`, :data:`UNKNOWN` (could not be judged; counts as a warn) or :data:`FAIL`."""
    reason: str
    fix: str = ""


@dataclass(frozen=True)
class ParamChange:
    """A parameter ``usv-preflight --fix`` writes."""

    name: str
    current: float | None
    value: float
    why: str


@dataclass(frozen=True)
class VehicleFacts:
    """The vehicle as MAVSDK saw it (:mod:`runtime.preflight.mavsdk_client`)."""

    found: bool
    connection: str = ""
    """Where it was looked for (the MAVSDK URL)."""
    waited_s: float = 0.0
    """Seconds spent waiting for discovery and for its position and pre-arm checks."""
    refused: str = ""
    """Not found on a TCP link: why the link itself failed (``connection refused``, from the
    operating system); empty when a connection opens but nothing answers, or on UDP and serial."""
    system_id: int | None = None
    autopilot: str = ""
    """MAVSDK's autopilot type, lower case: ``ardupilot``, ``px4``, ``generic``, ``unknown``."""
    mav_type: int | None = None
    """HEARTBEAT ``type`` (MAV_TYPE): 10 ground rover, 11 surface boat."""
    version: tuple[int, int, int] | None = None
    """Flight software version from AUTOPILOT_VERSION; None when not reported."""
    version_type: str = ""
    gps_fix_type: int = 0
    """GPS_RAW_INT fix type: 3 is a 3D fix."""
    satellites: int = 0
    global_position_ok: bool = False
    home_ok: bool = False
    armable: bool = False
    armed: bool = False
    prearm_check_enabled: bool | None = None
    """SYS_STATUS ``onboard_control_sensors_enabled`` has MAV_SYS_STATUS_PREARM_CHECK: the
    autopilot runs arming checks, so its health bit (MAVSDK's "armable") is a verdict. ArduPilot
    clears it when no check is enabled (ARMING_CHECK 0); None when no SYS_STATUS was read."""
    prearm_texts: tuple[str, ...] = ()
    """What the autopilot said about its pre-arm checks (STATUSTEXT "PreArm: …" / "Arm: …")."""
    params: dict[str, float] = field(default_factory=dict)
    int_params: frozenset[str] = frozenset()
    """Which of ``params`` are integers (MAVSDK writes them with set_param_int)."""
    modes: tuple[int, ...] | None = None
    """Mode numbers the vehicle lists (AVAILABLE_MODES); None when it lists none."""


@dataclass(frozen=True)
class RadarFacts:
    """Radar scans seen on Zenoh over a window (:mod:`runtime.preflight.radar`)."""

    key: str
    scans: int = 0
    """Good scans kept over the window."""
    received: int = 0
    malformed: int = 0
    last_error: str | None = None
    beam_counts: tuple[int, ...] = ()
    rate_hz: float | None = None
    """Scans per second, by their stamps (the radar's own clock); None with fewer than two."""
    window_s: float = 0.0
    waited_s: float = 0.0
    """Wall seconds waited for the first scan."""


@dataclass(frozen=True)
class PolicyFacts:
    models_dir: str
    error: str | None = None
    """The loader's refusal (``PolicyFileError``), None when every file loaded and passed."""
    modules: tuple[str, ...] = ()
    control_period_s: float | None = None
    radar_beams: int | None = None
    """``usv.radar_beams`` of the avoidance policy: the beam count it was trained on."""


@dataclass(frozen=True)
class Expectations:
    """What the runtime will rely on (its flags, or the defaults usv-runtime uses)."""

    source_system: int = 255
    target_system: int | None = None
    steering_channel: int = 1
    throttle_channel: int = 3
    pwm: tuple[int, int, int] | None = None
    """``--pwm``: the runtime uses this range and reads none from the vehicle."""
    cruise_throttle: float = 0.1
    cruise_throttle_source: str = "default"
    profile: VehicleProfile | None = None
    override_timeout_s: float | None = None
    """``--override-timeout``: the RC_OVERRIDE_TIME the runtime sets at start-up (None: leaves it)."""
    vehicle_checks_skipped: str | None = None
    """Why the vehicle was not checked (e.g. a signed link MAVSDK cannot sign), or None."""
