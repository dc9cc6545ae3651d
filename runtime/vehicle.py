"""The boat the runtime steers: its steering response and its cruise, as a vehicle profile.

The policies were trained on hulls with the first-order (Nomoto) yaw response
T·ṙ + r = K·u·δ (yaw rate r, speed u, rudder δ; paper §2.1), K in 0.2–0.8 /(m·rad) and T
in 0–1.5 s. They damp their turns through the yaw-rate input, which needs some lag
between rudder and yaw rate: on a stiff hull with none (ArduPilot's SITL motorboat turns at
the commanded rate at once, K ≈ 0.7, T ≈ 0) that damping feeds the previous rudder
straight back and the boat swings rudder stop to rudder stop. The runtime therefore gives
every boat at least :data:`MIN_STEERING_LAG_S` of steering lag: the hull's own T, topped
up by a first-order rudder filter (:class:`runtime.actuation.RudderFilter`). The keep-out
allows for the whole lag (hull plus filter) when it turns the boat off a known buoy.

A profile is measured on the boat (``usv-calibrate``, :mod:`runtime.calibrate`) and given to
the runtime with ``--vehicle FILE``; without one the runtime identifies the response on its
own first run (:mod:`runtime.identify`). The YAML file::

    rudder_gain_per_m: 0.74        # K, /(m·rad): steady yaw rate per metre run per radian of rudder
    yaw_time_constant_s: 0.05      # T, s
    cruise_throttle: 0.1           # normalised throttle the runtime cruises at (optional)
    cruise_speed_mps: 1.98         # the speed it gives (optional, measured)
    name: ArduRover SITL motorboat # optional
    measured: "usv-calibrate --link tcp:127.0.0.1:5760, 2026-12-18, fit RMS 0.01 rad/s"   # optional
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

MIN_STEERING_LAG_S = 0.6
"""The least steering lag (hull T plus rudder filter) the runtime gives a boat: the filter
time constant that stops the circle policy's rudder swings on a lag-free K ≈ 0.7 hull
(docs/runtime.md, "Rudder filter for lag-free hulls")."""

INTERIM_RUDDER_FILTER_S = 0.3
"""The rudder filter while the steering response is still being identified in flight (no
profile, no flags): half the lag-free hull's, so that neither a lag-free hull (which needs
0.6 s) nor a slow one (T 1.5 s, which needs none) swings on an orbit entered before the fit
is in (tests/test_vehicle.py flies both; docs/vehicle.md)."""

KEYS = ("rudder_gain_per_m", "yaw_time_constant_s", "cruise_throttle", "cruise_speed_mps", "name", "measured")


class VehicleProfileError(ValueError):
    """A vehicle profile file that cannot be used."""


@dataclass(frozen=True)
class VehicleProfile:
    rudder_gain_per_m: float
    """Nomoto K, /(m·rad): the steady yaw rate is K·u·δ."""
    yaw_time_constant_s: float
    """Nomoto T, s."""
    cruise_throttle: float | None = None
    cruise_speed_mps: float | None = None
    name: str = ""
    measured: str = ""

    @property
    def rudder_filter_s(self) -> float:
        """The rudder filter that tops the hull's lag up to :data:`MIN_STEERING_LAG_S`."""
        return max(0.0, MIN_STEERING_LAG_S - self.yaw_time_constant_s)

    @property
    def steering_lag_s(self) -> float:
        """The hull's own steering lag (the keep-out adds the rudder filter)."""
        return self.yaw_time_constant_s

    def describe(self) -> str:
        return (f"K {self.rudder_gain_per_m:.2f} /(m·rad), T {self.yaw_time_constant_s:.2f} s"
                + (f", cruise throttle {self.cruise_throttle:g}" if self.cruise_throttle is not None else "")
                + (f" ({self.cruise_speed_mps:.2f} m/s)" if self.cruise_speed_mps is not None else ""))


def _number(data: dict, key: str, lo: float, hi: float, where: str, required: bool = True) -> float | None:
    if key not in data or data[key] is None:
        if required:
            raise VehicleProfileError(f"{where}: {key} is missing (expected a number in [{lo:g}, {hi:g}])")
        return None
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)) \
            or not lo <= float(value) <= hi:
        raise VehicleProfileError(f"{where}: {key} = {value!r}, expected a number in [{lo:g}, {hi:g}]")
    return float(value)


def profile_from_dict(data, where: str = "vehicle profile") -> VehicleProfile:
    if not isinstance(data, dict):
        raise VehicleProfileError(f"{where}: expected a mapping of {', '.join(KEYS)}")
    unknown = sorted(set(map(str, data)) - set(KEYS))
    if unknown:
        raise VehicleProfileError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(KEYS)})")
    return VehicleProfile(
        rudder_gain_per_m=_number(data, "rudder_gain_per_m", 0.01, 10.0, where),
        yaw_time_constant_s=_number(data, "yaw_time_constant_s", 0.0, 10.0, where),
        cruise_throttle=_number(data, "cruise_throttle", 0.0, 1.0, where, required=False),
        cruise_speed_mps=_number(data, "cruise_speed_mps", 0.0, 20.0, where, required=False),
        name=str(data.get("name") or ""), measured=str(data.get("measured") or ""))


def load_profile(path) -> VehicleProfile:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise VehicleProfileError(f"cannot read the vehicle profile {path}: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise VehicleProfileError(f"{path} is not valid YAML: {e}") from None
    return profile_from_dict(data, str(path))


def save_profile(profile: VehicleProfile, path) -> None:
    data = {k: v for k, v in asdict(profile).items() if v not in (None, "")}
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")


def steering_note(cfg, vehicle: "VehicleProfile | None", identifying: bool) -> str:
    """The log's line on how the steering is shaped (``cfg``: the control step's
    :class:`runtime.control.ControlConfig`) and where that came from."""
    shaping = f"rudder filter {cfg.rudder_filter_s:g} s, steering lag {cfg.steering_lag_s:g} s"
    if vehicle is not None:
        return f"vehicle profile {vehicle.name or ''} ({vehicle.describe()}): {shaping}"
    if identifying:
        return f"no vehicle profile: identifying the steering response in flight ({shaping} until then)"
    return f"steering set by hand: {shaping}"


def steering_summary(cfg, fit) -> dict:
    """The mission summary's steering: the shaping flown and the identified response (``fit``,
    a :class:`runtime.identify.NomotoFit`, or None)."""
    return {"rudder_filter_s": cfg.rudder_filter_s, "steering_lag_s": cfg.steering_lag_s,
            "identified": None if fit is None else {"rudder_gain_per_m": fit.rudder_gain_per_m,
                                                     "yaw_time_constant_s": fit.yaw_time_constant_s,
                                                     "r_squared": fit.r_squared}}
