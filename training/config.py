"""Every PPO hyperparameter, declared once (after CleanRL's ``Args`` dataclass).

:class:`PPOConfig` gives each field its type, default and help, and in the field metadata
(:func:`hp`) how ``usv-train`` spells and checks it and what ``--resume`` does with it: the
CLI is generated from these fields (:mod:`training.train_cli`). :data:`TASK_DEFAULTS` holds
the per-task departures from the defaults (Table 2's avoidance column, the step budgets).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from sitl.traffic import BEHAVIOURS
from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION, parse_orbit_rudder_limit

TASKS = ("goal", "circle", "avoid")


# ------------------------------------------------------------------ checks of flag values
def positive_int(value) -> str | None:
    return None if value >= 1 else "must be a positive integer,"


def positive(value) -> str | None:
    return None if value > 0 else "must be positive,"


def fraction(value) -> str | None:
    return None if 0.0 <= value <= 1.0 else "must lie in [0, 1],"


def encounter_weights(value) -> str | None:
    ok = value is None or (len(value) == 4 and min(value) >= 0 and sum(value) > 0)
    return None if ok else "needs four non-negative numbers, not all zero;"


def behaviour_names(text: str) -> tuple[str, ...]:
    """``give_way,hold`` → ("give_way", "hold"): the ``--traffic-behaviours`` flag."""
    return tuple(v.strip() for v in text.split(",") if v.strip())


def known_behaviours(value) -> str | None:
    ok = value is None or (len(value) >= 1 and set(value) <= set(BEHAVIOURS))
    return None if ok else f"needs names among {', '.join(BEHAVIOURS)};"


def lo_hi(value) -> str | None:
    return None if value is None or (len(value) == 2 and value[0] <= value[1]) else "needs two numbers LO,HI, LO ≤ HI;"


def hp(default, help: str, *, flag: str | None = None, metavar: str | None = None, parse=None, check=None,
       resume: str = "keep"):
    """A :class:`PPOConfig` field with what ``usv-train`` needs to offer it as a flag.

    ``flag`` defaults to ``--<field-name>``; ``parse`` turns the flag's text into the value
    (default: from the field's type); ``check(value)`` returns a complaint or None;
    ``resume`` says what ``usv-train --resume`` does with the field: ``"keep"`` the
    checkpoint's value (a different one given is refused), ``"given"`` the checkpoint's
    value unless the flag is given, ``"current"`` this invocation's value (a run setting,
    not a hyperparameter).
    """
    return field(default=default, metadata=dict(help=help, flag=flag, metavar=metavar, parse=parse, check=check,
                                                resume=resume))


@dataclass
class PPOConfig:
    """Every hyperparameter of a run. Defaults are the paper's Table 2, navigation column;
    :data:`TASK_DEFAULTS` overrides some per task."""

    task: str = hp("circle", "module to train: goal, circle or avoid")
    total_steps: int = hp(2_000_000, "total environment steps", flag="--steps", check=positive_int, resume="given")
    seed: int = hp(1, "seed of the environments, the network and the minibatch shuffles; on --resume the run's "
                   "own seed unless given (a new seed gives the resumed run other episodes and action noise)",
                   resume="given")
    n_envs: int = hp(16, "parallel environments", check=positive_int, resume="given")
    num_steps: int = hp(128, "rollout steps per environment and update; the buffer is n-envs × num-steps "
                        "(2048 / 1024, Table 2)", check=positive_int, resume="given")
    epochs: int = hp(10, "passes over the buffer per update", check=positive_int)
    minibatch_size: int = hp(256, "samples per gradient step; must divide the buffer", check=positive_int,
                             resume="given")
    learning_rate: float = hp(2e-4, "Adam step size before annealing (Table 2)", metavar="LR", check=positive,
                              resume="given")
    anneal_lr: bool = hp(True, "anneal the learning rate linearly to 0 over total-steps")
    gamma: float = hp(0.99, "discount factor γ")
    gae_lambda: float = hp(0.95, "GAE λ (eq. 6)")
    clip_coef: float = hp(0.2, "surrogate clipping ε (eq. 7): 0.2 for navigation, 0.1 for avoidance")
    clip_value_loss: bool = hp(True, "clip the value update to ±ε around the rollout's values")
    ent_coef: float = hp(0.0, "weight of the entropy bonus")
    vf_coef: float = hp(0.5, "weight of the value loss")
    max_grad_norm: float = hp(0.5, "global gradient-norm clip")
    target_kl: float | None = hp(None, "stop an update's epochs once the approximate KL exceeds this "
                                 "(none: run them all)", metavar="KL|none")
    normalise_obs: bool = hp(True, "normalise the vector observation by its running mean and std "
                             "(baked into the saved model)")
    normalise_reward: bool = hp(True, "scale rewards by the running std of the discounted return "
                                "(terminal rewards are ±1000)")
    randomise_vessel: bool = hp(True, "draw hull and wind from the randomisation ranges (--no-randomise: the "
                                "nominal hull only)", flag="--randomise")
    orbit_radius_range_m: tuple[float, float] | None = hp(
        None, "circle: draw each episode's orbit radius from LO,HI metres (none: R_r = 5 m, as the paper)",
        flag="--orbit-radius-range", metavar="LO,HI", check=lo_hi, resume="given")
    orbit_radius_nominal_fraction: float = hp(
        0.0, "circle, with --orbit-radius-range: the share of episodes that use R_r = 5 m instead of the range",
        metavar="F", check=fraction, resume="given")
    orbit_rudder_limit_fraction: float | None = hp(
        None, "circle: redraw hulls whose orbit takes more than FRACTION of full rudder "
        "(training.nav_env.ORBIT_RUDDER_LIMIT_FRACTION; none keeps every draw)",
        flag="--orbit-rudder-limit", metavar="FRACTION|none", parse=parse_orbit_rudder_limit, resume="given")
    actuation_delay_range_s: tuple[float, float] | None = hp(
        None, "goal/circle: per episode the previous rudder holds U(LO, HI) s into each step, so the policy "
        "learns to fly with the link and loop latency of a real boat (none: no delay, as the paper)",
        flag="--actuation-delay-range", metavar="LO,HI", check=lo_hi, resume="given")
    image_size_px: int = hp(64, "avoid: side of the radar image the network sees, pixels", flag="--image-size",
                            check=positive_int)
    encounter_weights: tuple[float, float, float, float] | None = hp(
        None, "avoid: relative frequency of overtaking, head-on, right- and left-crossing encounters in "
        "training (none: equal). A curriculum; usv-eval always draws them equally",
        metavar="OT,HO,RC,LC", check=encounter_weights, resume="given")
    slow_hull_fraction: float = hp(
        0.0, "avoid: share of training encounters drawn on slow-turning hulls "
        "(training.avoid_env.SLOW_HULL_RANGES: K 0.2-0.4, T 0.75-1.5 s). A curriculum; usv-eval draws the "
        "full ranges", metavar="F", check=fraction, resume="given")
    short_contact_fraction: float = hp(
        0.0, "avoid: share of training encounters redrawn until the time to contact at first sight is under "
        "training.avoid_env.SHORT_CONTACT_S (3 s). A curriculum; usv-eval does not", metavar="F", check=fraction,
        resume="given")
    traffic_behaviours: tuple[str, ...] | None = hp(
        None, "avoid: the obstacle's behaviour, one drawn per training episode, equally "
        "(sitl.traffic.BEHAVIOURS: hold, give_way, late, ignore; none: hold, the paper's obstacles)",
        metavar="NAME,NAME", parse=behaviour_names, check=known_behaviours, resume="given")
    privileged_critic: bool = hp(
        False, "avoid: an asymmetric critic that also reads simulator truth "
        "(training.avoid_env.AvoidVecEnv.critic_state: obstacle offset and relative velocity, hull response, "
        "time to contact) to sharpen the advantages of an encounter's first frames; the actor, the only part "
        "exported, keeps the paper's inputs. May be switched on at --resume, not off", resume="given")
    device: str = hp("cpu", "torch device: cpu or cuda", resume="current")
    torch_threads: int = hp(2, "torch CPU threads", flag="--threads", check=positive_int, resume="current")
    checkpoint_every: int = hp(20, "updates between checkpoints (the last update always writes one)",
                               check=positive_int, resume="current")
    snapshot_every_steps: int = hp(0, "also keep checkpoint_<steps>.pt about every STEPS steps (0: only the "
                                   "latest), so that the best of a long run can be picked by usv-select",
                                   flag="--snapshot-every", metavar="STEPS", resume="given")

    @classmethod
    def for_task(cls, task: str, **overrides) -> "PPOConfig":
        """The defaults of ``task`` (:data:`TASK_DEFAULTS`), then ``overrides``."""
        return cls(**{"task": task, **TASK_DEFAULTS[task], **overrides})

    @property
    def buffer_size(self) -> int:
        return self.n_envs * self.num_steps


TASK_DEFAULTS: dict[str, dict] = {
    "goal": dict(total_steps=1_000_000),
    "circle": dict(orbit_rudder_limit_fraction=ORBIT_RUDDER_LIMIT_FRACTION),
    "avoid": dict(clip_coef=0.1, num_steps=64, total_steps=800_000, minibatch_size=128),  # Table 2
}
"""Per task, the fields whose default differs from :class:`PPOConfig`'s."""



def cli_flag(name: str) -> str:
    """The ``usv-train`` flag of :class:`PPOConfig` field ``name``."""
    meta = next(f.metadata for f in dataclasses.fields(PPOConfig) if f.name == name)
    return meta.get("flag") or "--" + name.replace("_", "-")
