"""Hull presets of the mock autopilot, driven by servo outputs (µs), in world ENU.

Two presets share the state layout of :mod:`sitl.vessel` — an ``(N, 6)`` array of
``(x, y, psi, u, v, r)``: east and north position (m), heading counter-clockwise from
east (rad), surge and sway speed (m/s), yaw rate counter-clockwise (rad/s) — so both plug
into the same autopilot loop (:class:`Hull`):

``ours``
    The 3-DOF Nomoto model of :mod:`sitl.vessel` with its :class:`~sitl.vessel.VesselParams`
    (yaw and surge lag, sway drift, wind leeway). Servo 1 is ArduRover's steering output,
    servo 3 its throttle output; see :class:`OursHull` for how they become rudder and throttle.

``ardurover``
    ArduPilot's SITL ``motorboat`` frame (``libraries/SITL/SIM_Sailboat.cpp`` with
    ``SIM_MotorBoat.h``: a Sailboat with the motor connected and no sail), reproduced
    from its source:

    * steering ``s = (servo1 − 1500)/500`` (the source's ``2·((servo1 − 1000)/1000 − 0.5)``);
      turning-circle diameter ``d = 1.8·sin 35°/sin(35°·s)`` m and yaw rate
      ``360·v/(π·d)`` °/s, positive ``s`` clockwise (NED yaw increases). No yaw inertia,
      no sideslip; the yaw rate follows the current speed, so reversing turns the other way.
    * surge: ``m·dv/dt = 0.1·(servo3 − 1500) − 0.5·v·|v|`` with ``m = 2`` kg, servo3
      clamped to [1000, 2000]. The steady speed is ``v = sqrt(0.2·(servo3 − 1500))``
      (1570 µs → 3.74 m/s, 1785 µs → 7.55 m/s); with no throttle the quadratic hull drag
      coasts it down (``v(t) = v0/(1 + v0·t/4)``). This is the source's own equation, so
      it replaces a chosen first-order time constant: linearised about the steady speed it
      is first order with ``τ = m/v_ss = 2/v_ss`` s (1.0 s at 2 m/s, 0.54 s at 3.7 m/s).
    * wind has no effect on this hull (the sail area is 0); waves and the tide of
      ``motorboat.parm`` are not modelled (its tide line is malformed, docs/interfaces.md).

    It is integrated with explicit sub-steps of at most 5 ms (the source integrates at
    its frame rate the same way).

    Held to a real ArduRover V4.7.0-dev SITL motorboat by ``tests/test_ardurover_traces.py``
    (traces in ``tests/data/ardurover/``, waves off): in steady turns the yaw rate agrees to
    0.2 % and the speed to about 1.5 %. The SITL's yaw rate follows a steering change with a
    lag of about 0.08 s (with 4 % overshoot), which the source's equations do not have:
    :attr:`ArduRoverBoatParams.yaw_lag_s` models it as a first-order lag fitted to the
    traces (0 gives the source's instant response).

ArduRover's RC → servo arithmetic in MANUAL (:func:`rc_to_control_in`,
:func:`control_to_servo`, :func:`manual_rc_to_servo`) lives here too: it is what turns an
RC override into the servo outputs these hulls consume, and it is reproduced with
ArduPilot's truncations (``RC_Channel::pwm_to_angle_dz_trim`` into an ``int16``
``control_in``, ``SRV_Channel::pwm_from_angle`` into a ``uint16``), which give
``servo = 1500 ± 500·(|rc − 1500| − 30)/470`` rounded towards the trim
(rc 1549 → 1520, rc 1700 → 1680).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from runtime.conventions import (heading_ned_to_enu, pwm_to_normalised, steering_to_rudder, wrap_angle,
                                 yaw_rate_ned_to_enu)
from sitl import vessel as V
from sitl.vessel import PSI, U, VesselParams

HULLS = ("ours", "ardurover")

# ArduRover channel set-up of the SITL rover (Tools/autotest/default_params/rover.parm:
# RC1/RC3 and SERVO1/SERVO3 MIN 1000, MAX 2000; trims default to 1500; Rover/radio.cpp sets
# a default dead zone of 30 on the steering and throttle channels).
RC_MIN_US, RC_TRIM_US, RC_MAX_US, RC_DEAD_ZONE_US = 1000, 1500, 2000, 30
SERVO_MIN_US, SERVO_TRIM_US, SERVO_MAX_US = 1000, 1500, 2000
STEERING_HIGH = 4500
"""ArduRover's steering range (centi-degrees, ``SERVO_MAX``)."""
THROTTLE_HIGH = 100
"""ArduRover's throttle range (percent)."""


def _out(value):
    value = np.asarray(value)
    return value.item() if value.ndim == 0 else value


# ------------------------------------------------------------- RC -> servo arithmetic
def rc_to_control_in(rc_us, high_in, rc_min_us=RC_MIN_US, rc_trim_us=RC_TRIM_US, rc_max_us=RC_MAX_US,
                     dead_zone_us=RC_DEAD_ZONE_US, reversed_=False):
    """RC input (µs) → ArduPilot ``control_in`` (−high_in … high_in), integer like the ``int16`` it is stored in.

    ``RC_Channel::pwm_to_angle_dz_trim``: zero inside ``trim ± dead_zone``, linear from the
    dead-zone edge to the channel end, then truncated towards zero.
    """
    if np.ndim(rc_us) == 0:
        rc = min(max(float(rc_us), rc_min_us), rc_max_us)
        high_edge, low_edge = rc_trim_us + dead_zone_us, rc_trim_us - dead_zone_us
        if rc > high_edge and rc_max_us != high_edge:
            value = high_in * (rc - high_edge) / (rc_max_us - high_edge)
        elif rc < low_edge and low_edge != rc_min_us:
            value = high_in * (rc - low_edge) / (low_edge - rc_min_us)
        else:
            value = 0.0
        return int(-value if reversed_ else value)   # int() truncates towards zero
    return np.vectorize(lambda r: rc_to_control_in(r, high_in, rc_min_us, rc_trim_us, rc_max_us, dead_zone_us,
                                                   reversed_), otypes=[int])(rc_us)


def control_to_servo(value, high_out, servo_min_us=SERVO_MIN_US, servo_trim_us=SERVO_TRIM_US,
                     servo_max_us=SERVO_MAX_US, reversed_=False):
    """Scaled output (−high_out … high_out) → servo PWM (µs), ``SRV_Channel::pwm_from_angle``.

    The offset from trim is truncated (it is a ``uint16`` in ArduPilot), so outputs round
    towards the trim.
    """
    if np.ndim(value) == 0:
        v = float(value) * (-1.0 if reversed_ else 1.0)
        v = min(max(v, -high_out), high_out)
        if v > 0:
            return int(servo_trim_us + int(v * (servo_max_us - servo_trim_us) / high_out))
        return int(servo_trim_us - int(-v * (servo_trim_us - servo_min_us) / high_out))
    return np.vectorize(lambda x: control_to_servo(x, high_out, servo_min_us, servo_trim_us, servo_max_us,
                                                   reversed_), otypes=[int])(value)


def manual_rc_to_servo(rc_us, high=STEERING_HIGH, **channel):
    """RC input → servo output as ArduRover's MANUAL mode passes it through (no expo, no slew).

    ``high`` is the channel's range: :data:`STEERING_HIGH` for steering (channel 1),
    :data:`THROTTLE_HIGH` for throttle (channel 3, whose coarser integer percent makes
    steps of 5 µs). Keyword arguments are the RC/servo ranges of the two functions above.
    """
    rc_keys = {k: channel[k] for k in ("rc_min_us", "rc_trim_us", "rc_max_us", "dead_zone_us") if k in channel}
    srv_keys = {k: channel[k] for k in ("servo_min_us", "servo_trim_us", "servo_max_us") if k in channel}
    return control_to_servo(rc_to_control_in(rc_us, high, **rc_keys), high, **srv_keys)


# ------------------------------------------------------------- ArduPilot SITL motorboat
@dataclass(frozen=True)
class ArduRoverBoatParams:
    """Constants of ``SIM_Sailboat.cpp`` for the ``motorboat`` frame."""

    mass_kg: float = 2.0
    turning_circle_m: float = 1.8
    """Turning-circle *diameter* at full steering."""
    steering_angle_max_deg: float = 35.0
    throttle_force_n_per_us: float = 0.1
    """Thrust per µs of servo 3 above 1500 (the source's ``(throttle_out − 1500)·0.1``)."""
    hull_drag_n_per_mps2: float = 0.5
    """Quadratic hull drag ``0.5·v²``."""
    yaw_lag_s: float = 0.08
    """First-order lag of the yaw rate behind ``2·v/d`` (s), fitted to the SITL traces (zig-zag
    yaw-rate RMS 0.23 rad/s lag-free, 0.08 rad/s with it); 0: the source's instant response."""
    max_substep_s: float = 0.005


ARDUROVER_BOAT = ArduRoverBoatParams()


def ardurover_steering(servo1_us):
    """Servo 1 (µs) → the simulator's steering proportion in [-1, 1] (+ = turn right)."""
    return _out(np.clip((np.asarray(servo1_us, dtype=float) - 1500.0) / 500.0, -1.0, 1.0))


def ardurover_turn_circle_m(steering, p: ArduRoverBoatParams = ARDUROVER_BOAT):
    """Turning-circle diameter (m) at steering proportion ``steering`` (inf when straight)."""
    s = np.asarray(steering, dtype=float)
    with np.errstate(divide="ignore"):
        d = p.turning_circle_m * math.sin(math.radians(p.steering_angle_max_deg)) / np.abs(
            np.sin(np.radians(s * p.steering_angle_max_deg)))
    return _out(d)


def ardurover_yaw_rate_ned_rps(steering, speed_mps, p: ArduRoverBoatParams = ARDUROVER_BOAT):
    """Yaw rate about NED down (rad/s, + = clockwise): ``360·v/(π·d)`` °/s with signed ``d``."""
    s = np.asarray(steering, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    # 360·v/(π·d) deg/s = 2·v/d rad/s, with 1/d = sin(35°·s)/(1.8·sin 35°) (signed).
    inv_d = np.sin(np.radians(s * p.steering_angle_max_deg)) / (
        p.turning_circle_m * math.sin(math.radians(p.steering_angle_max_deg)))
    return _out(2.0 * v * inv_d)


def ardurover_steady_speed_mps(servo3_us, p: ArduRoverBoatParams = ARDUROVER_BOAT):
    """Speed the motorboat settles to at constant servo 3: ``sign·sqrt(0.2·|servo3 − 1500|)``."""
    force = p.throttle_force_n_per_us * (np.clip(np.asarray(servo3_us, dtype=float), 1000.0, 2000.0) - 1500.0)
    return _out(np.sign(force) * np.sqrt(np.abs(force) / p.hull_drag_n_per_mps2))


def ardurover_step(state, servo1_us, servo3_us, dt_s, p: ArduRoverBoatParams = ARDUROVER_BOAT):
    """Advance motorboats ``state`` (N, 6) by ``dt_s`` with servos held. Pure; sway stays 0."""
    state = np.atleast_2d(np.asarray(state, dtype=float))
    n = state.shape[0]
    s = np.broadcast_to(np.asarray(ardurover_steering(servo1_us), dtype=float), (n,))
    force = p.throttle_force_n_per_us * (
        np.broadcast_to(np.clip(np.asarray(servo3_us, dtype=float), 1000.0, 2000.0), (n,)) - 1500.0)
    substeps = max(1, int(math.ceil(dt_s / p.max_substep_s - 1e-9)))
    h = dt_s / substeps
    x, y, psi, u, r = (state[:, i].copy() for i in (0, 1, 2, 3, 5))
    # yaw rate per unit speed, ENU (counter-clockwise): the NED rate 2·v/d changes sign
    r_per_speed = yaw_rate_ned_to_enu(np.asarray(ardurover_yaw_rate_ned_rps(s, 1.0, p), dtype=float))
    follow = 1.0 - math.exp(-h / p.yaw_lag_s) if p.yaw_lag_s > 0 else 1.0
    for _ in range(substeps):
        # As in Sailboat::update: yaw from the current speed, then speed, then position.
        r = r + (r_per_speed * u - r) * follow
        psi = psi + r * h
        u = u + (force - p.hull_drag_n_per_mps2 * u * np.abs(u)) / p.mass_kg * h
        x = x + u * np.cos(psi) * h
        y = y + u * np.sin(psi) * h
    if p.yaw_lag_s <= 0:
        r = r_per_speed * u      # lag-free: the yaw rate of the new speed
    return np.stack([x, y, wrap_angle(psi), u, np.zeros(n), r], axis=-1)


# ------------------------------------------------------------- the Hull interface
class Hull:
    """A hull preset: servo outputs in, ENU state out. State layout of :mod:`sitl.vessel`."""

    name = "hull"

    def make_state(self, x=0.0, y=0.0, yaw_ned_rad=0.0, n=None) -> np.ndarray:
        """Initial (N, 6) state at rest at ENU (x, y), heading given as MAVLink yaw (clockwise from north)."""
        return V.make_state(x=x, y=y, psi=heading_ned_to_enu(yaw_ned_rad), n=n)

    def step(self, state: np.ndarray, servo1_us, servo3_us, dt_s: float) -> np.ndarray:
        raise NotImplementedError

    def world_velocity(self, state: np.ndarray):
        """Velocity over ground (east, north) m/s."""
        raise NotImplementedError

    def describe(self) -> str:
        return self.name


@dataclass
class OursHull(Hull):
    """:mod:`sitl.vessel`'s model behind ArduRover's servo outputs.

    * rudder = ``steering_to_rudder(s)`` with ``s = (servo1 − 1500)/500`` (ArduRover's
      normalised steering, + = starboard; full steering is the policies' full rudder π/2);
    * throttle (the model's [0, 1]): with ``throttle_map="speed"`` (default) the servo-3
      value that drives ArduPilot's SITL motorboat at ``v`` drives this hull at
      ``min(v, hull_speed)``, i.e. ``throttle = clip(sqrt(0.2·(servo3 − 1500))/hull_speed, 0, 1)``
      — so one throttle command means the same speed on both presets (1520 µs = 2 m/s,
      this hull's full speed); with ``"linear"`` it is ``(servo3 − 1500)/500``. The model has
      no astern: servo 3 below 1500 is throttle 0.
    """

    params: VesselParams = field(default_factory=VesselParams)
    throttle_map: str = "speed"
    substeps: int = 2
    name = "ours"

    def __post_init__(self):
        if self.throttle_map not in ("speed", "linear"):
            raise ValueError(f"throttle_map must be 'speed' or 'linear', not {self.throttle_map!r}")

    def controls(self, servo1_us, servo3_us):
        """Servo outputs → (rudder rad, + = port; throttle in [0, 1])."""
        steering = pwm_to_normalised(servo1_us, SERVO_MIN_US, SERVO_TRIM_US, SERVO_MAX_US)
        rudder = steering_to_rudder(steering)
        if self.throttle_map == "speed":
            throttle = np.clip(np.asarray(ardurover_steady_speed_mps(servo3_us)) / self.params.hull_speed_mps, 0.0, 1.0)
        else:
            throttle = np.clip(pwm_to_normalised(servo3_us, SERVO_MIN_US, SERVO_TRIM_US, SERVO_MAX_US), 0.0, 1.0)
        return rudder, _out(throttle)

    def step(self, state, servo1_us, servo3_us, dt_s):
        rudder, throttle = self.controls(servo1_us, servo3_us)
        return V.step(np.atleast_2d(state), self.params, rudder, throttle, dt_s, substeps=self.substeps)

    def world_velocity(self, state):
        return V.world_velocity(np.atleast_2d(state), self.params)

    def describe(self) -> str:
        p = self.params
        return (f"ours (sitl.vessel: {p.hull_speed_mps} m/s, T_yaw {p.yaw_time_constant_s} s, "
                f"wind {p.wind_speed_mps} m/s)")


@dataclass
class ArduRoverHull(Hull):
    """ArduPilot's SITL motorboat (module docstring). Wind has no effect on it."""

    params: ArduRoverBoatParams = ARDUROVER_BOAT
    name = "ardurover"

    def step(self, state, servo1_us, servo3_us, dt_s):
        return ardurover_step(state, servo1_us, servo3_us, dt_s, self.params)

    def world_velocity(self, state):
        state = np.atleast_2d(state)
        psi, u = state[:, PSI], state[:, U]
        return u * np.cos(psi), u * np.sin(psi)

    def describe(self) -> str:
        return "ardurover (ArduPilot SITL motorboat: lag-free, 1.8 m circle, v = sqrt(0.2·(servo3 − 1500)))"


def make_hull(name: str, wind_speed_mps: float = 0.0, wind_direction_rad: float = 0.0,
              params: VesselParams | None = None, **kwargs) -> Hull:
    """Build a preset by name. Wind (ENU direction it blows towards) acts on ``ours`` only."""
    if name == "ours":
        p = (params or VesselParams()).replace(wind_speed_mps=wind_speed_mps, wind_direction_rad=wind_direction_rad)
        return OursHull(params=p, **kwargs)
    if name == "ardurover":
        return ArduRoverHull(**kwargs)
    raise ValueError(f"unknown hull {name!r}; choose one of {', '.join(HULLS)}")
