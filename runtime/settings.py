"""What one run of ``usv-runtime`` is told: the vehicle link, the radar, the timeouts and the
shaping of the rudder, as one frozen value handed from the command line (or the embedded
simulator, which adds its own link and radar endpoint) to the runner. Exit codes too."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from runtime import constants as C
from runtime.link import LinkConfig
from runtime.vehicle import VehicleProfile

EXIT_OK, EXIT_BAD_INPUT, EXIT_VEHICLE, EXIT_LINK_LOST, EXIT_MISSION_TIMEOUT = 0, 2, 3, 4, 5
EXIT_YIELDED = 6
"""``--on-takeover exit``: someone else took charge of the vehicle (runtime/authority.py)."""
EXIT_OUTPUT = 7
"""The log (``--log``) could not be written mid-run (a full disk, a pulled card): overrides released,
HOLD requested; what was written before stays on the disk (runtime/logfile.py)."""


@dataclass(frozen=True)
class RunSettings:
    mission_path: Path
    link: str | None = None
    """pymavlink connection string; None: the embedded simulator."""
    arm: bool = False
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_config: Path | None = None
    radar_key: str = "usv/radar/scan"
    status_key: str = "usv/runtime/status"
    command_key: str = "usv/runtime/command"
    """Where the operator's ``resume`` and ``pause`` commands arrive (docs/runtime.md, "Who is in charge")."""
    tracks_key: str = "usv/radar/tracks"
    log: Path | None = None
    tlog: Path | None = None
    """A telemetry log of every MAVLink packet of the link (:mod:`runtime.tlog`)."""
    source_system: int = 255
    target_system: int | None = None
    steering_channel: int = 1
    throttle_channel: int = 3
    pwm: tuple[int, int, int] | None = None
    """RC min, trim, max in µs for both channels; None: the vehicle's RCn_MIN/TRIM/MAX."""
    cruise_throttle: float = LinkConfig.cruise_throttle
    rudder_filter_s: float = 0.0
    steering_lag_s: float = C.STEERING_LAG_S
    identify_steering: bool = False
    """Identify the boat's steering response in flight and set filter and lag from it."""
    orbit_trim_s: float | None = None
    """The orbit's radial trim time constant (``--orbit-trim``); None: the decide unit's default."""
    vehicle: VehicleProfile | None = None
    override_timeout_s: float | None = None
    """Set the vehicle's RC_OVERRIDE_TIME to this at start-up; None: leave it."""
    radar_timeout_s: float = 30.0
    connect_timeout_s: float = 30.0
    position_timeout_s: float = 120.0
    arm_timeout_s: float = 90.0
    link_lost_timeout_s: float = 60.0
    max_mission_time_s: float = 1800.0
    quiet: bool = False
    dry_run_s: float | None = None
    """Check everything and move nothing for this many seconds: no MANUAL, no arming, no override."""
    resume_after_failsafe: bool = True
    """After a GCS-failsafe HOLD during a link loss the runtime saw, take MANUAL again and go on."""
    on_takeover: str = "wait"
    """``wait``: after a takeover, wait for the operator's hand-back; ``exit``: end with :data:`EXIT_YIELDED`."""
    preflight: bool = True
    """Run the preflight checks (:mod:`runtime.preflight.gate`) before the runtime opens its link."""
    fly_despite_failed_preflight: bool = False
    """Go on when a preflight check fails (warned, not refused)."""
    models_dir: Path | None = None
    """The policy folder the policies were loaded from (named in the preflight's table)."""

    def decide_overrides(self) -> dict:
        """The :class:`runtime.decide.DecideConfig` fields the flags set."""
        return {} if self.orbit_trim_s is None else {"orbit_trim_time_constant_s": float(self.orbit_trim_s)}

    @classmethod
    def from_args(cls, args, pwm: tuple[int, int, int] | None = None,
                  vehicle: VehicleProfile | None = None) -> "RunSettings":
        """From ``usv-runtime``'s parsed arguments (:func:`runtime.app.build_parser`): a flag
        overrides the vehicle profile; with neither profile nor steering flags the runtime
        identifies the steering in flight."""
        def pick(flag, from_profile, default):
            return flag if flag is not None else (from_profile if from_profile is not None else default)

        return cls(
            mission_path=Path(args.mission), link=args.link, arm=args.arm,
            zenoh_connect=tuple(args.zenoh_connect), zenoh_listen=tuple(args.zenoh_listen),
            zenoh_config=args.zenoh_config, radar_key=args.radar_key, status_key=args.status_key,
            tracks_key=args.tracks_key, command_key=args.command_key, log=args.log, tlog=getattr(args, "tlog", None),
            source_system=args.source_system, target_system=args.target_system,
            steering_channel=args.steering_channel, throttle_channel=args.throttle_channel, pwm=pwm,
            cruise_throttle=pick(args.cruise_throttle, vehicle and vehicle.cruise_throttle, LinkConfig.cruise_throttle),
            rudder_filter_s=pick(args.rudder_filter, vehicle and vehicle.rudder_filter_s, 0.0),
            steering_lag_s=pick(args.steering_lag, vehicle and vehicle.steering_lag_s, C.STEERING_LAG_S),
            identify_steering=vehicle is None and args.rudder_filter is None and args.steering_lag is None,
            orbit_trim_s=getattr(args, "orbit_trim", None),
            vehicle=vehicle, override_timeout_s=args.override_timeout, radar_timeout_s=args.radar_timeout,
            connect_timeout_s=args.connect_timeout, position_timeout_s=args.position_timeout,
            arm_timeout_s=args.arm_timeout, link_lost_timeout_s=args.link_lost_timeout,
            max_mission_time_s=args.max_mission_time, quiet=args.quiet,
            resume_after_failsafe=not args.no_resume_after_failsafe, dry_run_s=getattr(args, "dry_run", None), on_takeover=args.on_takeover,
            fly_despite_failed_preflight=args.fly_despite_failed_preflight, models_dir=args.models)
