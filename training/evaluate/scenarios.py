"""The navigation episodes ``usv-eval`` plays: the fixed validation scenarios (§4.2.1,
§4.2.2) and the randomised batches of the training distribution, with ``--vessel-override``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime import constants as C
from sitl import vessel as V
from sitl.vessel import parse_overrides  # noqa: F401  (re-exported: usv-eval's --vessel-override)
from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION, NavVecEnv


SCENARIO_MAX_STEPS = 1000
"""Step limit of the validation scenarios (200 s; training uses 500)."""


@dataclass(frozen=True)
class Scenario:
    """A fixed validation start (§4.2): boat pose, goal/buoy, orbit radius, wind."""

    name: str
    module: str
    description: str
    start_xy_psi: tuple[float, float, float]
    goal_xy: tuple[float, float]
    orbit_radius_m: float = C.ORBIT_RADIUS_M
    wind_speed_mps: float = 1.0
    wind_direction_rad: float = 0.0
    """Direction the wind blows towards (0 = east, 'to the right' on a north-up chart)."""


SCENARIOS: dict[str, list[Scenario]] = {
    "goal": [
        Scenario("goal_far_100m", "goal", "goal 100 m away (training: 50–70 m), boat heading east, goal due north "
                 "(a 90° turn, then a cross wind) — §4.2.1 scenario 1",
                 (0.0, 0.0, 0.0), (0.0, 100.0)),
        Scenario("goal_behind_3m", "goal", "goal 3 m astern: boat heading north, goal due south — §4.2.1 scenario 2",
                 (0.0, 0.0, math.pi / 2), (0.0, -3.0)),
    ],
    "circle": [
        Scenario("circle_inside_2m", "circle", "start inside the 5 m orbit, 2 m south of the buoy, heading east "
                 "(tangential) — §4.2.2 scenario 1", (0.0, -2.0, 0.0), (0.0, 0.0)),
        Scenario("circle_r10", "circle", "orbit radius 10 m (training: 5 m), start 50 m south-west of the buoy "
                 "heading north — §4.2.2 scenario 2", (-40.0, -30.0, math.pi / 2), (0.0, 0.0), orbit_radius_m=10.0),
        Scenario("circle_approach_r5", "circle", "training radius 5 m, start 50 m south-west heading north: the "
                 "PPO/LOS comparison of Figure 19 at the training radius", (-40.0, -30.0, math.pi / 2), (0.0, 0.0)),
    ],
}


def _delay(actuation_delay_s: float):
    return (actuation_delay_s, actuation_delay_s) if actuation_delay_s else None


def scenario_env(sc: Scenario, overrides: dict[str, float], max_steps: int = SCENARIO_MAX_STEPS,
                 seed: int = 0, actuation_delay_s: float = 0.0) -> NavVecEnv:
    """A one-boat environment placed at the scenario's start (nominal hull + wind + overrides)."""
    env = NavVecEnv(sc.module, 1, seed=seed, randomisation=V.NO_RANDOMISATION, orbit_radius_m=sc.orbit_radius_m,
                    max_steps=max_steps, actuation_delay_range_s=_delay(actuation_delay_s))
    env.reset()
    params = V.VesselParams(wind_speed_mps=sc.wind_speed_mps, wind_direction_rad=sc.wind_direction_rad).replace(**overrides)
    x, y, psi = sc.start_xy_psi
    env.set_state(0, V.make_state(x, y, psi, float(params.hull_speed_mps), n=1)[0], sc.goal_xy, params=params)
    return env


ORBIT_LIMIT_FIELDS = ("rudder_gain_per_m", "hull_speed_mps", "wind_speed_mps", "leeway")
"""The vessel figures :meth:`VesselParams.orbit_hold_rudder_rad` reads."""


def orbit_limit_applies(overrides: dict[str, float]) -> bool:
    """False where ``--vessel-override`` replaces a figure the orbit rudder limit is computed from."""
    return not any(k in ORBIT_LIMIT_FIELDS for k in overrides)


def random_env(task: str, n: int, seed: int, randomise: bool, overrides: dict[str, float],
               max_steps: int = 500, actuation_delay_s: float = 0.0,
               orbit_rudder_limit_fraction: float | None = ORBIT_RUDDER_LIMIT_FRACTION) -> NavVecEnv:
    """N episodes of the training distribution, reset under ``seed``, overrides applied after the draw.

    The orbit rudder limit judges the drawn hull, so it is not applied where an override
    replaces a figure it depends on (:func:`orbit_limit_applies`)."""
    if not orbit_limit_applies(overrides):
        orbit_rudder_limit_fraction = None
    env = NavVecEnv(task, n, seed=seed, randomisation=None if randomise else V.NO_RANDOMISATION, max_steps=max_steps,
                    actuation_delay_range_s=_delay(actuation_delay_s),
                    orbit_rudder_limit_fraction=orbit_rudder_limit_fraction)
    env.reset()
    apply_overrides(env, overrides)
    return env


def apply_overrides(env: NavVecEnv, overrides: dict[str, float]) -> None:
    for key, value in overrides.items():
        arr = getattr(env.params, key)
        if key == "hull_speed_mps":
            env.state[:, V.U] *= value / np.asarray(arr, float)
        arr[...] = value
