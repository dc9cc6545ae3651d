"""The mock's ``ardurover`` hull held to ArduPilot's SITL motorboat by measurement.

Each CSV in tests/data/ardurover/ is an open-loop manoeuvre flown on a real ArduRover
V4.7.0-dev SITL (frame ``motorboat``, waves off) by ``bench/record_ardurover_traces.py``:
the RC overrides sent and the yaw rate and speed the vehicle reported. Here the same RC
inputs drive the mock's chain IN PROCESS, no sockets — ArduRover's MANUAL RC → servo
arithmetic (:func:`sitl.hulls.rc_to_control_in`, :func:`sitl.hulls.control_to_servo`, the
30 µs dead zone), the throttle slew of ``MOT_SLEWRATE`` (100 %/s, as the mock's vehicle
core applies it) and :class:`sitl.hulls.ArduRoverHull` — and the replayed yaw rate and
speed must stay within :data:`YAW_RATE_RMS_RPS` and :data:`SPEED_RMS_MPS` (RMS over the
trace) of the recorded ones.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sitl import hulls as H

DATA = Path(__file__).resolve().parent / "data" / "ardurover"
TRACES = sorted(DATA.glob("*.csv"))
MOT_SLEWRATE_PCT_S = 100.0
"""ArduRover's default throttle slew (``MOT_SLEWRATE``), %/s; the mock applies it in its vehicle core."""
PHYSICS_DT_S = 0.02
"""The mock's physics step (50 Hz)."""
STEADY_AFTER_S = 0.4
"""Rows this long after a command change are 'steady': the preset has no transient lag (see below)."""
STEADY_YAW_RATE_RMS_RPS = 0.01
"""Yaw-rate RMS error allowed on the steady rows (measured at recording: ≤ 0.0032 rad/s, i.e. the
source's turning-circle law holds to 0.2 %; a 3 % larger circle already breaks it)."""
YAW_RATE_RMS_FRACTION = 0.3
"""Yaw-rate RMS error allowed over the whole trace, as a fraction of the recorded yaw rate's RMS.
The SITL's yaw rate follows a steering change with a lag (about 0.08 s, overshooting 4 %) that the
preset does not model, so the transients dominate this error (up to 24 % on the zig-zag)."""
SPEED_RMS_MPS = 0.06
"""Speed RMS error allowed over the whole trace (measured: ≤ 0.035 m/s on the steps, 0.046 m/s on the
zig-zag, where the SITL boat loses 3 % of its speed and the preset none; 10 % more hull drag or 5 %
more thrust breaks it)."""


def load(path: Path) -> dict[str, np.ndarray]:
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    names = lines[0].split(",")
    values = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    return {n: values[:, i] for i, n in enumerate(names)}


def replay(trace: dict[str, np.ndarray], hull: H.Hull | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Yaw rate (ENU rad/s) and speed (m/s) of the mock's chain at each row's time, driven by
    the trace's RC overrides (row i's override is in force from its time to the next row's),
    starting from the first row's speed."""
    hull = hull or H.make_hull("ardurover")
    t, rc1, rc3 = trace["t_s"], trace["rc1_us"], trace["rc3_us"]
    state = hull.make_state()
    state[0, H.U] = trace["speed_mps"][0]
    state[0, 5] = trace["yaw_rate_rps"][0]
    throttle = float(H.rc_to_control_in(rc3[0], H.THROTTLE_HIGH))
    yaw, speed = [state[0, 5]], [state[0, H.U]]
    for i in range(len(t) - 1):
        servo1 = H.manual_rc_to_servo(rc1[i], H.STEERING_HIGH)
        target = float(H.rc_to_control_in(rc3[i], H.THROTTLE_HIGH))
        span = t[i + 1] - t[i]
        n = max(1, int(math.ceil(span / PHYSICS_DT_S - 1e-9)))
        for _ in range(n):
            step = MOT_SLEWRATE_PCT_S * span / n
            throttle = min(max(target, throttle - step), throttle + step)
            servo3 = H.control_to_servo(throttle, H.THROTTLE_HIGH)
            state = hull.step(state, servo1, servo3, span / n)
        yaw.append(state[0, 5])
        speed.append(state[0, H.U])
    return np.array(yaw), np.array(speed)


def rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def errors(path: Path, hull: H.Hull | None = None) -> dict[str, float]:
    """RMS errors of the replay against one trace: whole-trace yaw rate and speed, steady-row yaw rate,
    and the recorded yaw rate's own RMS."""
    trace = load(path)
    yaw, speed = replay(trace, hull)
    t = trace["t_s"]
    changed = np.r_[True, (np.diff(trace["rc1_us"]) != 0) | (np.diff(trace["rc3_us"]) != 0)]
    since = t - np.maximum.accumulate(np.where(changed, t, -np.inf))
    steady = since >= STEADY_AFTER_S
    return {"yaw": rms(yaw, trace["yaw_rate_rps"]), "speed": rms(speed, trace["speed_mps"]),
            "steady_yaw": rms(yaw[steady], trace["yaw_rate_rps"][steady]), "yaw_signal": rms(trace["yaw_rate_rps"], 0.0)}


def within(e: dict[str, float]) -> bool:
    return (e["steady_yaw"] < STEADY_YAW_RATE_RMS_RPS and e["yaw"] <= YAW_RATE_RMS_FRACTION * max(e["yaw_signal"], 0.1)
            and e["speed"] < SPEED_RMS_MPS)


def test_the_traces_are_there_and_small():
    names = {p.stem for p in TRACES}
    assert {"zigzag_20_20", "throttle_steps"} <= names
    assert sum(n.startswith("rudder_step_") for n in names) >= 6
    for p in TRACES:
        assert p.stat().st_size < 200_000, p
        head = p.read_text().splitlines()[:3]
        assert any("V4.7" in h for h in head) and any("record_ardurover_traces" in h for h in head), head


@pytest.mark.parametrize("path", TRACES, ids=[p.stem for p in TRACES])
def test_the_ardurover_preset_follows_the_sitl_motorboat(path):
    e = errors(path)
    assert within(e), (path.stem, e)


@pytest.mark.parametrize("change", [dict(turning_circle_m=1.9), dict(hull_drag_n_per_mps2=0.55),
                                    dict(throttle_force_n_per_us=0.105), dict(yaw_lag_s=0.3)],
                         ids=["circle+5%", "drag+10%", "thrust+5%", "yaw-lag-0.3s"])
def test_the_comparison_fails_for_a_perturbed_model(change):
    hull = H.ArduRoverHull(params=replace(H.ARDUROVER_BOAT, **change))
    assert not all(within(errors(p, hull)) for p in TRACES)


if __name__ == "__main__":   # the table of the docs: python tests/test_ardurover_traces.py
    for p in TRACES:
        e = errors(p)
        print(f"{p.stem:18s} yaw rate RMS {e['yaw']:.4f} rad/s ({e['yaw'] / max(e['yaw_signal'], 1e-9):.0%} of "
              f"{e['yaw_signal']:.3f}), steady {e['steady_yaw']:.4f} rad/s; speed RMS {e['speed']:.4f} m/s")
