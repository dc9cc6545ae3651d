"""What every evaluator is given (:class:`EvalContext`) and the error it raises for a
checkpoint it cannot evaluate."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from training.evaluate.scenarios import SCENARIO_MAX_STEPS
from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION


class CheckpointError(Exception):
    pass


@dataclass
class EvalContext:
    """Everything an evaluator needs; it returns result records and may add figure paths."""

    module: str
    checkpoint: Path
    episodes: int = 500
    seed: int = 0
    randomise: bool = True
    overrides: dict[str, float] = field(default_factory=dict)
    random: bool = True
    scenarios: bool = True
    max_steps: int = 500
    scenario_max_steps: int = SCENARIO_MAX_STEPS
    los_direction: str = "auto"
    policy_action: str = "mean"
    rudder_filter_s: float = 0.0
    actuation_delay_s: float = 0.0
    """Navigation: the previous rudder holds this long into every step (link latency)."""
    orbit_rudder_limit_fraction: float | None = ORBIT_RUDDER_LIMIT_FRACTION
    """Circle: hulls whose orbit takes more than this share of full rudder are redrawn (None: kept)."""
    contact_guard_s: float | None = None
    """Avoid: also play the policy with a radar contact guard of this trigger (:class:`training.evaluate.avoid.RadarContactGuard`)."""
    out_dir: Path = Path("out/eval")
    figures: bool = True
    progress: bool = True
    figure_paths: list[str] = field(default_factory=list)
    checkpoint_info: dict = field(default_factory=dict)
