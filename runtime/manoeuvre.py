"""Open- and closed-loop manoeuvres on a vehicle in MANUAL, by RC override, recorded.

A manoeuvre is a :data:`Controller`: a function that sees each telemetry :class:`Sample`
and answers the (steering, throttle) to hold from now on, or None when it is done.
:func:`run_manoeuvre` flies one over an opened :class:`runtime.link.VehicleLink` and
returns every sample; :func:`step_schedule` (a timed sequence of fixed commands) and
:func:`zigzag` (the IMO zig-zag test) build the usual ones.

Signs are ArduRover's for the commands (normalised steering + = turn right, i.e. clockwise;
throttle + = ahead) and the world frame's for the motion (ENU heading counter-clockwise
from east, yaw rate + = counter-clockwise), so a positive steering makes a *negative* yaw
rate (docs/interfaces.md, "Rudder and RC channels").

Safety: every wait is bounded; the vehicle must stay in MANUAL and keep sending
telemetry (a silence of ``telemetry_timeout_s`` wall seconds raises
:class:`ManoeuvreError`); on every way out — done, error, timeout, KeyboardInterrupt —
the overrides are set back to neutral (steering 0, throttle 0) before the function
returns or raises.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from runtime.conventions import wrap_angle

MANUAL_MODE = 0
"""ArduRover's MANUAL (``custom_mode`` 0)."""
RC_RESEND_S = 0.1
"""Wall seconds between repeats of an unchanged override (ArduRover drops one after
RC_OVERRIDE_TIME, 3 s of vehicle time by default: 0.1 s stays inside it up to 30× speedup)."""
NEUTRAL_REPEATS = 3
"""How many times the neutral override is sent at the end (a lossy link may drop one)."""


@dataclass(frozen=True)
class Sample:
    """One telemetry instant: vehicle clock, world ENU, SI units."""

    t_s: float
    """Vehicle clock (``time_boot_ms`` of the newest position or attitude message), s."""
    x_m: float
    y_m: float
    heading_rad: float
    """ENU heading, counter-clockwise from east, wrapped to [−π, π)."""
    yaw_rate_rps: float
    """ENU yaw rate, + = counter-clockwise (turning left)."""
    speed_mps: float
    """Velocity over ground along the heading (negative going astern)."""
    steering: float
    """The normalised steering override in force at ``t_s`` (ArduRover sign: + = turn right), −1..1."""
    throttle: float
    """The normalised throttle override in force at ``t_s``, −1..1."""


Controller = Callable[[Sample], "tuple[float, float] | None"]
"""(steering, throttle) to hold from this sample on, or None: the manoeuvre is done."""


class ManoeuvreError(RuntimeError):
    """The manoeuvre could not be flown: no telemetry, not in MANUAL, or it timed out.

    ``samples`` holds what was recorded up to the failure."""

    def __init__(self, message: str, samples: list[Sample] | None = None):
        super().__init__(message)
        self.samples = list(samples or [])


def _clip(value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"override must be a finite number, got {value}")
    return min(max(value, -1.0), 1.0)


def _sample(link, origin, steering: float, throttle: float) -> Sample | None:
    """The newest telemetry as a sample, or None while there is no usable pose."""
    t = link.telemetry
    if t.boot_s is None:
        return None
    pose = t.pose_at(t.boot_s, origin)
    if pose is None:
        return None
    x, y, heading = pose
    speed = t.vx_mps * math.cos(heading) + t.vy_mps * math.sin(heading)
    return Sample(float(t.boot_s), x, y, heading, float(t.yaw_rate_rps), float(speed), steering, throttle)


def _neutral(link) -> None:
    for _ in range(NEUTRAL_REPEATS):
        try:
            link.send_rc(0.0, 0.0)
        except Exception:   # a closed socket must not mask the reason we are stopping
            pass


def run_manoeuvre(link, controller: Controller, origin: tuple[float, float], *, max_duration_s: float,
                  rate_hz: float = 25.0, on_sample: Callable[[Sample], None] | None = None,
                  telemetry_timeout_s: float = 2.0) -> list[Sample]:
    """Fly ``controller`` on the vehicle behind ``link`` (in MANUAL) and return its samples.

    ``origin`` (lat, lon) anchors the world frame. A sample is taken each time the vehicle
    clock has advanced by ``1/rate_hz`` (the link is asked for position and attitude at
    that rate if it asks for less); ``controller`` sees it and its answer is sent at once
    as an RC override, and repeated every :data:`RC_RESEND_S` wall seconds. ``on_sample``
    (optional) is called with each sample before the controller.

    Raises :class:`ManoeuvreError` when the vehicle is not (or no longer) in MANUAL, when
    no new telemetry arrives for ``telemetry_timeout_s`` wall seconds, or when the
    controller is not done after ``max_duration_s`` of vehicle time. Whatever happens,
    the overrides are left at neutral (steering 0, throttle 0).
    """
    if not (max_duration_s > 0 and rate_hz > 0 and telemetry_timeout_s > 0):
        raise ValueError("max_duration_s, rate_hz and telemetry_timeout_s must be positive")
    samples: list[Sample] = []
    try:
        _fly(link, controller, origin, max_duration_s, 1.0 / rate_hz, rate_hz, on_sample, telemetry_timeout_s,
             samples)
    finally:
        _neutral(link)
    return samples


def _fly(link, controller, origin, max_duration_s, period_s, rate_hz, on_sample, telemetry_timeout_s, samples):
    if getattr(link.cfg, "telemetry_rate_hz", rate_hz) < rate_hz:
        link.cfg.telemetry_rate_hz = rate_hz
    link.request_telemetry()
    steering = throttle = 0.0
    t_start = None
    last_sent = -math.inf
    last_news_wall, last_boot = link.clock(), link.telemetry.boot_s
    while True:
        link.send_heartbeat()
        link.poll()
        now = link.clock()
        tel = link.telemetry
        if tel.boot_s != last_boot:
            last_boot, last_news_wall = tel.boot_s, now
        elif now - last_news_wall > telemetry_timeout_s:
            raise ManoeuvreError(f"no telemetry from the vehicle for {telemetry_timeout_s:g} s", samples)
        if tel.mode is not None and tel.mode != MANUAL_MODE:
            raise ManoeuvreError(f"vehicle is in mode {tel.mode}, not MANUAL ({MANUAL_MODE})", samples)
        due = tel.boot_s is not None and (not samples or tel.boot_s >= samples[-1].t_s + period_s - 1e-6)
        sample = _sample(link, origin, steering, throttle) if due else None
        if sample is not None:
            if tel.mode is None:
                raise ManoeuvreError("no HEARTBEAT from the vehicle: its mode is unknown", samples)
            if t_start is None:
                t_start = sample.t_s
            samples.append(sample)
            if on_sample is not None:
                on_sample(sample)
            if sample.t_s - t_start > max_duration_s:
                raise ManoeuvreError(f"manoeuvre not done after {max_duration_s:g} s of vehicle time", samples)
            command = controller(sample)
            if command is None:
                return
            new = (_clip(command[0]), _clip(command[1]))
            if new != (steering, throttle):
                steering, throttle = new
                last_sent = -math.inf
        if t_start is not None and now - last_sent >= RC_RESEND_S:
            link.send_rc(steering, throttle)
            last_sent = now
        time.sleep(0.002)


# ------------------------------------------------------------------ manoeuvres
def step_schedule(segments: Sequence[tuple[float, float, float]]) -> Controller:
    """(steering, throttle, duration_s) held in turn, timed from the first sample; done after the last."""
    segs = [(_clip(s), _clip(th), float(d)) for s, th, d in segments]
    if not segs or any(not (d > 0) for _, _, d in segs):
        raise ValueError("step_schedule needs at least one segment, each with a positive duration")
    ends = []
    total = 0.0
    for _, _, d in segs:
        total += d
        ends.append(total)
    start: list[float] = []

    def controller(sample: Sample):
        if not start:
            start.append(sample.t_s)
        elapsed = sample.t_s - start[0]
        for (s, th, _), end in zip(segs, ends):
            if elapsed < end:
                return s, th
        return None

    return controller


def zigzag(rudder_steering: float, switch_heading_rad: float, throttle: float, n_switches: int,
           settle_s: float = 5.0) -> Controller:
    """The IMO zig-zag: straight at ``throttle`` for ``settle_s`` (s of vehicle time), then
    steering ``rudder_steering`` (+ = right first) until the heading has changed by
    ``switch_heading_rad`` from the base course (the heading at the end of the settling),
    then the opposite steering until it has changed by as much the other way, and so on:
    ``n_switches`` switches. Done when the heading reaches the switching heading after the
    last switch (so the record holds the overshoot of every switch).
    """
    rudder = _clip(rudder_steering)
    if rudder == 0 or not (switch_heading_rad > 0) or n_switches < 0:
        raise ValueError("zigzag needs a non-zero rudder, a positive switch heading and n_switches >= 0")
    throttle = _clip(throttle)
    state = {"t0": None, "base": None, "side": 1.0, "switches": 0}

    def controller(sample: Sample):
        if state["t0"] is None:
            state["t0"] = sample.t_s
        if sample.t_s - state["t0"] < settle_s:
            return 0.0, throttle
        if state["base"] is None:
            state["base"] = sample.heading_rad
        change = wrap_angle(sample.heading_rad - state["base"])
        # positive steering turns right: the ENU heading decreases
        turned = -change * math.copysign(1.0, rudder) * state["side"]
        if turned >= switch_heading_rad:
            if state["switches"] >= n_switches:
                return None
            state["switches"] += 1
            state["side"] = -state["side"]
        return rudder * state["side"], throttle

    return controller
