"""3-DOF underactuated surface vessel (paper §2.1), batched over N vessels.

State per vessel, columns of an ``(N, 6)`` float64 array (see :data:`STATE_FIELDS`):

==========  ======================================  =======
column      meaning                                 unit
==========  ======================================  =======
``x``       east position, world ENU                m
``y``       north position, world ENU               m
``psi``     heading, counter-clockwise from east    rad
``u``       surge speed (body x, forward)           m/s
``v``       sway speed (body y, to port)            m/s
``r``       yaw rate, counter-clockwise positive    rad/s
==========  ======================================  =======

Kinematics are the paper's eq. 1, η̇ = T(ψ)·ν, plus a world-frame drift that the
wind induces on the hull. The paper gives no kinetics; we use the textbook minimum
that reproduces what it describes (the rudder cannot change the course instantly,
§3.2.2), after Fossen's *Handbook of Marine Craft Hydrodynamics* (Nomoto models):

* yaw: first-order Nomoto, ``T_r·ṙ + r = K·u·δ``. The rudder's yaw moment grows with
  the water speed past it, so the gain is per metre travelled: the steady turning
  radius at rudder δ is ``1/(K·δ)``, independent of speed.
* surge: first-order towards ``throttle·hull_speed·(1 − loss·(δ/δ_max)²)`` (a turning
  hull slows down).
* sway drift: first-order towards ``−k_v·u·r`` (the hull slides outwards in a turn;
  drift angle ≈ atan(k_v·r)).
* wind: constant, drifts the hull by ``leeway·wind`` in the world frame.

The first-order lags are integrated exactly over each sub-step (so a zero time
constant — ArduPilot's lag-free SITL boat — is allowed), positions with semi-implicit
Euler on ``substeps`` sub-steps of the control period.

Rudder δ ∈ [-π/2, π/2] rad, positive turns the bow to port (docs/interfaces.md). Throttle ∈ [0, 1].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from runtime.conventions import RUDDER_LIMIT_RAD, wrap_angle
from runtime.constants import TRAINED_RUDDER_GAIN_PER_M, TRAINED_YAW_TIME_CONSTANT_S

STATE_FIELDS = ("x", "y", "psi", "u", "v", "r")
X, Y, PSI, U, V, R = range(6)

CONTROL_PERIOD_S = 0.2
"""Control period of every policy (5 Hz); the paper does not state one."""


@dataclass
class VesselParams:
    """Hull, actuator and disturbance parameters. Fields may be floats or (N,) arrays.

    Defaults describe a 2 m/s inspection boat whose tightest turn (full rudder) has a
    radius of 1.8 m, so 5 m and 10 m orbits (yaw rates 0.4 and 0.2 rad/s at 2 m/s)
    need about a third and a sixth of full rudder.
    """

    hull_speed_mps: float = 2.0
    """Steady surge speed at full throttle, straight ahead."""
    surge_time_constant_s: float = 1.5
    """First-order lag of surge speed towards its steady value."""
    yaw_time_constant_s: float = 0.8
    """Nomoto T: lag of yaw rate behind the rudder (0 = instantaneous)."""
    rudder_gain_per_m: float = 0.35
    """Nomoto K per unit speed, 1/(m·rad): steady yaw rate = K·u·δ."""
    turn_speed_loss: float = 0.1
    """Fraction of speed lost at full rudder (quadratic in δ)."""
    sway_gain_s: float = 0.15
    """k_v: steady sway speed −k_v·u·r (outwards in a turn)."""
    sway_time_constant_s: float = 0.5
    """First-order lag of sway speed."""
    wind_speed_mps: float = 0.0
    """Wind speed (the paper's validation uses 1.0 m/s)."""
    wind_direction_rad: float = 0.0
    """Direction the wind blows towards, ENU (0 = towards east, 'to the right' on a north-up chart)."""
    leeway: float = 0.3
    """Hull drift speed per unit wind speed."""

    def wind_drift_mps(self):
        """World-frame (east, north) drift velocity caused by the wind."""
        speed = np.asarray(self.wind_speed_mps, dtype=float) * self.leeway
        return speed * np.cos(self.wind_direction_rad), speed * np.sin(self.wind_direction_rad)

    def steady_yaw_rate_rps(self, rudder_rad, throttle=1.0):
        """Yaw rate the hull settles to at constant rudder and throttle (closed form of the model)."""
        speed = self.steady_speed_mps(rudder_rad, throttle)
        return self.rudder_gain_per_m * speed * np.clip(rudder_rad, -RUDDER_LIMIT_RAD, RUDDER_LIMIT_RAD)

    def steady_speed_mps(self, rudder_rad, throttle=1.0):
        """Surge speed the hull settles to at constant rudder and throttle."""
        frac = np.clip(rudder_rad, -RUDDER_LIMIT_RAD, RUDDER_LIMIT_RAD) / RUDDER_LIMIT_RAD
        return np.clip(throttle, 0.0, 1.0) * self.hull_speed_mps * (1.0 - self.turn_speed_loss * frac**2)

    def orbit_hold_rudder_rad(self, radius_m):
        """Steady rudder that holds a circle of ``radius_m`` fixed over ground at full throttle, in the wind drift.

        With drift w and water speed U the hull crabs into the drift; its heading turns fastest
        on the leg where the drift runs along the track: there the ground speed is U + w and
        the crab angle adds w/U to the heading's rate of change per radian of orbit, so
        r = (1 + w/U)·(U + w)/R and, with r = K·U·δ (Nomoto steady state),
        δ = (1 + w/U)²/(K·R). Lag, sway and the speed lost in the turn all ask for more.
        """
        drift = np.hypot(*self.wind_drift_mps())
        return (1.0 + drift / self.hull_speed_mps) ** 2 / (self.rudder_gain_per_m * np.asarray(radius_m, dtype=float))

    def min_turn_radius_m(self):
        """Turning radius at full rudder (through the water)."""
        return 1.0 / (self.rudder_gain_per_m * RUDDER_LIMIT_RAD)

    def replace(self, **changes) -> "VesselParams":
        return dataclasses.replace(self, **changes)


def parse_overrides(pairs: list[str]) -> dict[str, float]:
    """``["key=value", ...]`` → {field: float} for :meth:`VesselParams.replace`; unknown fields raise ValueError."""
    fields = {f.name for f in dataclasses.fields(VesselParams)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise ValueError(f"bad hull override {pair!r}: expected KEY=VALUE with KEY one of {sorted(fields)}")
        try:
            out[key] = float(value)
        except ValueError:
            raise ValueError(f"bad hull override {pair!r}: {value!r} is not a number") from None
    return out


@dataclass
class VesselRandomisation:
    """Uniform ranges for domain randomisation (low, high); ``None`` keeps the nominal value.

    The ranges cover ArduPilot's SITL motorboat at a 2 m/s cruise: it turns with no lag
    (T = 0) and a yaw rate of 2·v·sin(35°·s)/(1.8·sin 35°) at steering s, i.e.
    K ≈ 0.71 /(m·rad) in our units, and has no sway or speed loss.
    """

    hull_speed_mps: tuple[float, float] | None = (1.5, 3.0)
    surge_time_constant_s: tuple[float, float] | None = (0.5, 3.0)
    yaw_time_constant_s: tuple[float, float] | None = TRAINED_YAW_TIME_CONSTANT_S
    rudder_gain_per_m: tuple[float, float] | None = TRAINED_RUDDER_GAIN_PER_M
    turn_speed_loss: tuple[float, float] | None = (0.0, 0.3)
    sway_gain_s: tuple[float, float] | None = (0.0, 0.3)
    sway_time_constant_s: tuple[float, float] | None = (0.2, 1.0)
    wind_speed_mps: tuple[float, float] | None = (0.0, 2.0)
    wind_direction_rad: tuple[float, float] | None = (-math.pi, math.pi)
    leeway: tuple[float, float] | None = None

    def sample(self, rng: np.random.Generator, n: int, nominal: VesselParams | None = None) -> VesselParams:
        """Draw ``n`` vessels: a :class:`VesselParams` whose fields are (n,) arrays."""
        nominal = nominal or VesselParams()
        values = {}
        for f in dataclasses.fields(VesselParams):
            bounds = getattr(self, f.name, None)
            if bounds is None:
                values[f.name] = np.full(n, float(getattr(nominal, f.name)))
            else:
                values[f.name] = rng.uniform(bounds[0], bounds[1], size=n)
        return VesselParams(**values)


NO_RANDOMISATION = VesselRandomisation(**{f.name: None for f in dataclasses.fields(VesselRandomisation)})


def take_params(params: VesselParams, index) -> VesselParams:
    """Select vessels ``index`` from a batched parameter set (scalars pass through)."""
    return VesselParams(**{
        f.name: (np.asarray(v)[index] if np.ndim(v := getattr(params, f.name)) else v)
        for f in dataclasses.fields(VesselParams)
    })


def put_params(params: VesselParams, index, new: VesselParams) -> None:
    """Overwrite vessels ``index`` of a batched parameter set in place (fields must be arrays)."""
    for f in dataclasses.fields(VesselParams):
        getattr(params, f.name)[index] = np.reshape(getattr(new, f.name), np.shape(getattr(params, f.name)[index]))


def make_state(x=0.0, y=0.0, psi=0.0, u=0.0, v=0.0, r=0.0, n: int | None = None) -> np.ndarray:
    """Build an (N, 6) state array from broadcastable columns."""
    cols = np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in (x, y, psi, u, v, r)))
    if n is not None:
        cols = [np.broadcast_to(c, (n,)) for c in cols]
    return np.stack([np.atleast_1d(c) for c in cols], axis=-1).astype(float)


def world_velocity(state: np.ndarray, params: VesselParams):
    """Velocity over ground (ẋ, ẏ) in the world frame: T(ψ)·(u, v) plus wind drift (eq. 1)."""
    psi, u, v = state[..., PSI], state[..., U], state[..., V]
    drift_x, drift_y = params.wind_drift_mps()
    c, s = np.cos(psi), np.sin(psi)
    return u * c - v * s + drift_x, u * s + v * c + drift_y


def step(state: np.ndarray, params: VesselParams, rudder_rad, throttle=1.0,
         dt_s: float = CONTROL_PERIOD_S, substeps: int = 4) -> np.ndarray:
    """Advance every vessel by ``dt_s`` with rudder and throttle held. Pure: returns a new state."""
    rudder = np.clip(np.asarray(rudder_rad, dtype=float), -RUDDER_LIMIT_RAD, RUDDER_LIMIT_RAD)
    throttle = np.clip(np.asarray(throttle, dtype=float), 0.0, 1.0)
    h = dt_s / substeps
    # Exact one-sub-step decay factors of the first-order lags; T = 0 means no lag.
    def decay(time_constant_s):
        t = np.asarray(time_constant_s, dtype=float)
        return np.exp(-h / np.maximum(t, 1e-9))

    a_u, a_r, a_v = decay(params.surge_time_constant_s), decay(params.yaw_time_constant_s), decay(params.sway_time_constant_s)
    frac = rudder / RUDDER_LIMIT_RAD
    u_target = throttle * params.hull_speed_mps * (1.0 - params.turn_speed_loss * frac * frac)
    drift_x, drift_y = params.wind_drift_mps()
    gain = params.rudder_gain_per_m * rudder

    x, y, psi, u, v, r = (state[:, i].copy() for i in range(6))
    for _ in range(substeps):
        u = u_target + (u - u_target) * a_u
        r_target = gain * u
        r = r_target + (r - r_target) * a_r
        v_target = -params.sway_gain_s * u * r
        v = v_target + (v - v_target) * a_v
        psi = psi + r * h
        c, s = np.cos(psi), np.sin(psi)
        x = x + (u * c - v * s + drift_x) * h
        y = y + (u * s + v * c + drift_y) * h
    return np.stack([x, y, wrap_angle(psi), u, v, r], axis=-1)


def step_loop(state: np.ndarray, params: VesselParams, rudder_rad, throttle=1.0,
              dt_s: float = CONTROL_PERIOD_S, substeps: int = 4) -> np.ndarray:
    """Plain per-vessel Python reference of :func:`step` (second implementation for tests and benchmarks)."""
    n = state.shape[0]
    rudder = np.broadcast_to(np.asarray(rudder_rad, dtype=float), (n,))
    throttle = np.broadcast_to(np.asarray(throttle, dtype=float), (n,))
    out = np.empty_like(state)
    h = dt_s / substeps
    for i in range(n):
        p = take_params(params, i) if any(np.ndim(getattr(params, f.name)) for f in dataclasses.fields(params)) else params
        d = min(max(float(rudder[i]), -RUDDER_LIMIT_RAD), RUDDER_LIMIT_RAD)
        th = min(max(float(throttle[i]), 0.0), 1.0)
        x, y, psi, u, v, r = (float(c) for c in state[i])
        u_t = th * float(p.hull_speed_mps) * (1.0 - float(p.turn_speed_loss) * (d / RUDDER_LIMIT_RAD) ** 2)
        wx = float(p.wind_speed_mps) * float(p.leeway) * math.cos(float(p.wind_direction_rad))
        wy = float(p.wind_speed_mps) * float(p.leeway) * math.sin(float(p.wind_direction_rad))
        for _ in range(substeps):
            u = u_t + (u - u_t) * math.exp(-h / max(float(p.surge_time_constant_s), 1e-9))
            r_t = float(p.rudder_gain_per_m) * d * u
            r = r_t + (r - r_t) * math.exp(-h / max(float(p.yaw_time_constant_s), 1e-9))
            v_t = -float(p.sway_gain_s) * u * r
            v = v_t + (v - v_t) * math.exp(-h / max(float(p.sway_time_constant_s), 1e-9))
            psi += r * h
            x += (u * math.cos(psi) - v * math.sin(psi) + wx) * h
            y += (u * math.sin(psi) + v * math.cos(psi) + wy) * h
        out[i] = (x, y, float(wrap_angle(psi)), u, v, r)
    return out
