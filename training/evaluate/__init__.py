"""``usv-eval``: evaluation of the navigation policies and the LOS baseline (paper §4.2).

::

    usv-eval {goal,circle,avoid,all} [--checkpoint PATH | --checkpoints DIR]
             [--episodes 500] [--seed 0] [--json out/eval/results.json] [--out out/eval]
             [--scenarios-only | --random-only] [--no-randomise]
             [--vessel-override KEY=VALUE ...] [--los-direction auto|ccw|cw]
             [--policy-action mode|mean] [--max-steps 500] [--scenario-steps 1000]
    python -m training.evaluate ...        # the same

Without ``--checkpoint``/``--checkpoints`` each module's checkpoint is ``runs/<module>/checkpoint.pt``
when ``usv-train`` left one there, else the shipped ``models/checkpoints/<module>/checkpoint.pt``
(:mod:`training.defaults`); the checkpoint evaluated is printed on stderr.

Exit codes: 0 done, 2 usage error or a missing / wrong-module checkpoint.

Two kinds of evaluation per module:

**Randomised batches** (``--episodes N --seed S``): N episodes of the module's training
distribution (:class:`training.nav_env.NavVecEnv`, §3.2.1 start states, hull and wind
randomisation; ``--no-randomise`` keeps the nominal hull and no wind), all N stepped in
parallel in one batched environment with the training step limit (500 steps, Table 2).
Each episode counts once, up to its *first* end: the environment restarts finished
episodes in the same call, and those restarts are stepped along but never recorded.
``--vessel-override yaw_time_constant_s=1.95`` sets a :class:`sitl.vessel.VesselParams`
field for every episode after the draw (the draws themselves are unchanged, so the same
seed gives the same starts with and without an override — a robustness check on the same
episodes; an override of ``hull_speed_mps`` rescales the initial surge speed with it).
Overrides apply to the validation scenarios too. Circle batches redraw hulls that cannot
hold the orbit with a quarter of the rudder to spare (``--orbit-rudder-limit``, as in
training); an override of the rudder gain, hull speed, wind or leeway switches that off,
since the drawn figures it judges are then replaced (the record says so).

**Validation scenarios** (§4.2.1, §4.2.2): fixed starts, nominal hull, a constant
1.0 m/s wind blowing towards the east ("to the right", §4.2), initial surge speed = the
hull speed, and a step limit of 1000 steps (200 s) instead of 500 so that the 100 m goal
run and the 10 m orbit cannot be cut short by the training limit (:data:`SCENARIOS`).

Whenever a circle evaluation runs, the LOS baseline (:mod:`training.los`, Table 3) runs in
the same invocation on the same episodes (same seeds, same starts, same hulls), so the
PPO and LOS rows of the table compare like with like. ``--los-direction auto`` (default)
lets LOS orbit in the direction the boat is already turned towards — counter-clockwise
when the buoy lies to port of its heading at the start, clockwise otherwise — because
the PPO policy chooses its direction freely (§3.2.1: both are valid).

The PPO policy acts deterministically: ``--policy-action mean`` (default) is the Beta
mean, ``model.deterministic_rudder``, what the exported ONNX graph computes;
``--policy-action mode`` evaluates the Beta mode instead. Where the trained Beta has
α or β near 1 the mode sits on the rudder stop, so the two can differ a lot.

Metrics (per episode, then summarised over the batch)
====================================================

===================  ==================================================================
success / collision  the environment's own terminations: goal d_g < E_g; circle
/ truncation         |θ_total| ≥ 2π − E_c, collision d_g < R_buoy; truncated at the limit
time_s               steps × 0.2 s of the successful episodes (median, p95); for circle
                     the approach is included (start → end of the lap)
steady window        circle: from the first step at which the boat has been within
                     D_t = 0.5 m of the orbit *and* |θ_total| ≥ π/2 (so it has held the
                     band for a quarter lap) to the end of the episode. θ_total
                     accumulates only inside the band, so the window starts after a
                     quarter lap on the orbit and ends at success, ≈ ¾ lap later
cross_track_rms_m    √mean(d_e²) over the steady window, d_e = distance to buoy − R
cross_track_max_m    max |d_e| over the steady window
yaw_osc_rps          RMS of r − r̄ over the steady window, r the yaw rate and r̄ its
                     centred 2-s moving average (11 samples; shrinking at the window's
                     edges). A steady turn at any radius gives 0; a ripple faster than
                     ≈ 2 s (the LOS waypoint switching, an oscillating rudder) gives about
                     its amplitude/√2. Needs ≥ 11 steady samples, else undefined
min_dist_m           closest approach to the buoy (circle) / goal (goal) centre over the
                     episode
===================  ==================================================================

Episodes without a steady window (failed before a quarter lap) have no orbit metrics;
their count is reported (``n_steady``). Summaries give median, p95 (max-type metrics) or
p5 (``min_dist_m``), mean and the worst value.

Outputs: a readable table on stdout (progress lines on stderr), ``--json`` with every
figure, the command line and each checkpoint's path, sha256 and training steps; PNGs in
``--out``: ``fig17_goal.png`` / ``fig18_circle.png`` (scenario trajectories: track,
buoy/goal, desired orbit, start, wind arrow, as the paper's Figures 17–18) and
``fig19_<scenario>.png`` (PPO vs LOS on the same start: trajectories and lateral error
d_e over time, Figure 19).

Layout: :mod:`~training.evaluate.controllers` (PPO, LOS), :mod:`~training.evaluate.rollouts`,
:mod:`~training.evaluate.metrics`, :mod:`~training.evaluate.scenarios` (scenarios, randomised
batches, overrides), :mod:`~training.evaluate.avoid` (the avoidance controllers, encounters,
metrics and scenarios), :mod:`~training.evaluate.plots`, :mod:`~training.evaluate.tables`,
:mod:`~training.evaluate.persistence` (the results file), :mod:`~training.evaluate.evaluators`
and :mod:`~training.evaluate.cli`.

Extension point: :data:`~training.evaluate.evaluators.EVALUATORS` maps a module name to a
function ``evaluate(ctx: EvalContext) -> list[dict]`` returning result records; the CLI's
module choices and ``all`` come from it.
"""

import importlib

_HOMES = {
    "cli": ("build_parser", "main", "resolve_checkpoints"),
    "context": ("CheckpointError", "EvalContext"),
    "controllers": ("Controller", "LOSController", "PolicyController", "buoy_to_port"),
    "evaluators": ("EVALUATORS", "evaluate_avoid", "evaluate_navigation"),
    "metrics": ("HULL_FIELDS", "STEADY_MIN_ANGLE_RAD", "YAW_OSC_WINDOW_S", "cross_track_stats", "episode_metrics",
                "hull_record", "moving_average", "steady_orbit_mask", "success_by_hull", "summarise",
                "yaw_oscillation_rms"),
    "persistence": ("DEFAULT_RESULTS", "keep_earlier_results"),
    "plots": ("plot_scenarios", "plot_success_by_hull"),
    "rollouts": ("Rollout", "run_episodes"),
    "scenarios": ("SCENARIO_MAX_STEPS", "SCENARIOS", "Scenario", "apply_overrides", "orbit_limit_applies",
                  "parse_overrides", "random_env", "scenario_env"),
    "tables": ("format_avoid", "format_table"),
}
_HOME = {name: module for module, names in _HOMES.items() for name in names}


def __getattr__(name: str):
    """The names of :data:`_HOMES`, imported from their submodule on first use: ``usv-eval --help`` (the
    ``main`` of :mod:`training.evaluate.cli`) then needs no torch, the training extra."""
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    globals()[name] = value
    return value


__all__ = [
    "build_parser", "main", "resolve_checkpoints", "CheckpointError", "EvalContext", "Controller", "LOSController",
    "PolicyController", "buoy_to_port", "EVALUATORS", "evaluate_avoid", "evaluate_navigation", "HULL_FIELDS",
    "STEADY_MIN_ANGLE_RAD", "YAW_OSC_WINDOW_S", "cross_track_stats", "episode_metrics", "hull_record",
    "moving_average", "steady_orbit_mask", "success_by_hull", "summarise", "yaw_oscillation_rms",
    "DEFAULT_RESULTS", "keep_earlier_results", "plot_scenarios", "plot_success_by_hull", "Rollout",
    "run_episodes", "SCENARIO_MAX_STEPS", "SCENARIOS", "Scenario", "apply_overrides", "orbit_limit_applies",
    "parse_overrides", "random_env", "scenario_env", "format_avoid", "format_table",
]
