"""PPO with a Beta policy, every step in order (after CleanRL's ``ppo_continuous_action.py``).

Paper §2.3 (clipped objective, eq. 7), GAE (eq. 6) and Table 2 (hyperparameters).
One call of :func:`train` runs: rollout → bootstrap truncated episodes → GAE →
``epochs`` passes of minibatch clipped-surrogate updates → log → checkpoint.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from training import networks as N


@dataclass
class PPOConfig:
    """Every hyperparameter of a run. Defaults are the paper's Table 2, navigation column."""

    task: str = "circle"
    total_steps: int = 2_000_000
    seed: int = 1
    n_envs: int = 16
    num_steps: int = 128
    """Rollout length per env; n_envs × num_steps is the experience buffer (2048 / 1024)."""
    epochs: int = 10
    minibatch_size: int = 256
    learning_rate: float = 2e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    """ε: 0.2 for navigation, 0.1 for avoidance."""
    clip_value_loss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    normalise_obs: bool = True
    normalise_reward: bool = True
    """Scale rewards by the running std of the discounted return (terminal rewards are ±1000)."""
    randomise_vessel: bool = True
    orbit_radius_range_m: tuple[float, float] | None = None
    """Circle only: draw each episode's orbit radius from this range (None: R_r = 5 m)."""
    orbit_radius_nominal_fraction: float = 0.0
    """Circle only, with a range: the share of episodes that use R_r = 5 m instead of the range."""
    orbit_rudder_limit_fraction: float | None = None
    """Circle only: redraw hulls whose orbit takes more than this share of full rudder
    (:data:`training.nav_env.ORBIT_RUDDER_LIMIT_FRACTION`; ``for_task("circle")`` sets it,
    None keeps every draw, as runs before it did)."""
    actuation_delay_range_s: tuple[float, float] | None = None
    """Navigation: per episode the previous rudder holds U(lo, hi) s into each step, so the policy
    learns to fly with the link and loop latency of a real boat (None: no delay, as the paper)."""
    image_size_px: int = 64
    """Avoidance only: side of the radar image the network sees."""
    encounter_weights: tuple[float, float, float, float] | None = None
    """Avoidance only: relative draw frequency of overtaking, head-on, right-crossing and
    left-crossing encounters (None: equally often). A training curriculum; ``usv-eval``
    always draws them equally."""
    slow_hull_fraction: float = 0.0
    """Avoidance only: share of training encounters drawn on slow-turning hulls
    (:data:`training.avoid_env.SLOW_HULL_RANGES`). A curriculum; ``usv-eval`` draws the full ranges."""
    short_contact_fraction: float = 0.0
    """Avoidance only: share of training encounters redrawn until the time to contact at first
    sight is under :data:`training.avoid_env.SHORT_CONTACT_S`. A curriculum; ``usv-eval`` does not."""
    privileged_critic: bool = False
    """Avoidance only: an asymmetric critic that also reads simulator truth
    (:meth:`training.avoid_env.AvoidVecEnv.critic_state`: the obstacle's offset and relative
    velocity, the hull's turn response, the time to contact), meant to sharpen the advantages
    of an encounter's first frames (not shown by a run yet); the actor, the only part
    exported, sees what it saw."""
    device: str = "cpu"
    torch_threads: int = 2
    checkpoint_every: int = 20
    """Updates between checkpoints."""
    snapshot_every_steps: int = 0
    """Also keep ``checkpoint_<steps>.pt`` about every this many steps (0: only the latest),
    so that the best of a long run can be picked by ``usv-eval`` afterwards."""

    @classmethod
    def for_task(cls, task: str, **overrides) -> "PPOConfig":
        base = dict(task=task)
        if task == "avoid":  # Table 2, avoidance column
            base.update(clip_coef=0.1, n_envs=16, num_steps=64, total_steps=800_000, minibatch_size=128)
        if task == "goal":
            base.update(total_steps=1_000_000)
        if task == "circle":
            from training.nav_env import ORBIT_RUDDER_LIMIT_FRACTION

            base.update(orbit_rudder_limit_fraction=ORBIT_RUDDER_LIMIT_FRACTION)
        base.update(overrides)
        return cls(**base)

    @property
    def buffer_size(self) -> int:
        return self.n_envs * self.num_steps


class RunningMeanStd:
    """Running mean and variance over a stream of batches (Chan et al. parallel update)."""

    def __init__(self, shape=()):
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float).reshape(-1, *self.mean.shape)
        b_mean, b_var, b_count = x.mean(0), x.var(0), x.shape[0]
        delta, total = b_mean - self.mean, self.count + b_count
        self.mean = self.mean + delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var, self.count = m2 / total, total

    def state_dict(self):
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count}

    def load_state_dict(self, d):
        self.mean, self.var, self.count = np.asarray(d["mean"]), np.asarray(d["var"]), d["count"]


def compute_gae(rewards, values, dones, next_value, gamma: float, lam: float):
    """GAE(γ, λ) (eq. 6) over a [T, N] rollout.

    ``dones[t]`` marks that the episode ended with the action at ``t`` (its successor value
    does not count; truncations have their bootstrap already folded into ``rewards[t]``);
    ``next_value`` is V of the observation after the last step.
    """
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(rewards.shape[0])):
        v_next = next_value if t == rewards.shape[0] - 1 else values[t + 1]
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * v_next * not_done - values[t]
        last = delta + gamma * lam * not_done * last
        advantages[t] = last
    return advantages


def make_env(cfg: PPOConfig, n_envs: int | None = None, seed: int | None = None):
    from sitl.vessel import NO_RANDOMISATION, VesselRandomisation
    from training.envs import make_vec_env

    rand = VesselRandomisation() if cfg.randomise_vessel else NO_RANDOMISATION
    extra = {}
    if cfg.task == "circle" and cfg.orbit_radius_range_m is not None:
        extra["orbit_radius_range_m"] = tuple(cfg.orbit_radius_range_m)
        extra["orbit_radius_nominal_fraction"] = cfg.orbit_radius_nominal_fraction
    if cfg.task == "circle":
        extra["orbit_rudder_limit_fraction"] = cfg.orbit_rudder_limit_fraction
    if cfg.task == "avoid" and cfg.encounter_weights is not None:
        extra["encounter_weights"] = tuple(cfg.encounter_weights)
    if cfg.task == "avoid" and cfg.slow_hull_fraction:
        extra["slow_hull_fraction"] = cfg.slow_hull_fraction
    if cfg.task == "avoid" and cfg.short_contact_fraction:
        extra["short_contact_fraction"] = cfg.short_contact_fraction
    if cfg.task == "avoid" and cfg.privileged_critic:
        extra["critic_state"] = True
    if cfg.task in ("goal", "circle") and cfg.actuation_delay_range_s is not None:
        extra["actuation_delay_range_s"] = tuple(cfg.actuation_delay_range_s)
    return make_vec_env(cfg.task, n_envs or cfg.n_envs, seed=cfg.seed if seed is None else seed,
                        randomisation=rand, image_size_px=cfg.image_size_px, **extra)


def make_model(cfg: PPOConfig, obs_example: dict[str, np.ndarray]) -> nn.Module:
    if cfg.task == "avoid":
        return N.AvoidActorCritic(cfg.image_size_px, obs_example["motion"].shape[-1],
                                  critic_state_dim=critic_state_dim(cfg))
    return N.NavActorCritic(obs_example["obs"].shape[-1])


def critic_state_dim(cfg: PPOConfig) -> int:
    from training.avoid_env import CRITIC_STATE_DIM

    return CRITIC_STATE_DIM if cfg.task == "avoid" and cfg.privileged_critic else 0


VECTOR_KEY = {"goal": "obs", "circle": "obs", "avoid": "motion"}


def as_dict(obs) -> dict[str, np.ndarray]:
    return obs if isinstance(obs, dict) else {"obs": obs}


def to_tensors(obs: dict[str, np.ndarray], device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, device=device) for k, v in obs.items()}


def save_checkpoint(path: Path, cfg, model, optimizer, obs_rms, ret_rms, global_step, update, extra=None):
    tmp = path.with_suffix(".tmp")
    torch.save({"config": dataclasses.asdict(cfg), "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                "obs_rms": obs_rms.state_dict(), "ret_rms": ret_rms.state_dict(), "global_step": global_step,
                "update": update, "extra": extra or {}}, tmp)
    os.replace(tmp, path)  # never leave a half-written checkpoint behind


def load_policy(path: str | Path, device: str = "cpu") -> tuple[nn.Module, PPOConfig, dict]:
    """A trained model (normalisation copied in, eval mode) and its config from a checkpoint."""
    ckpt = torch.load(path, map_location=device, weights_only=False)
    cfg = PPOConfig(**ckpt["config"])
    if cfg.task == "avoid":
        model = N.AvoidActorCritic(cfg.image_size_px, critic_state_dim=critic_state_dim(cfg))
    else:
        model = N.NavActorCritic(4 if cfg.task == "circle" else 3)
    model.load_state_dict(ckpt["model"])
    model.eval()
    return model, cfg, ckpt


def train(cfg: PPOConfig, out_dir: str | Path, resume: str | Path | None = None, progress: bool = True,
          log_fn=None) -> Path:
    """Train one policy; returns the path of the final checkpoint (``out_dir/checkpoint.pt``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.torch_threads)
    device = torch.device(cfg.device)
    torch.manual_seed(cfg.seed)
    np_rng = np.random.default_rng(cfg.seed)

    env = make_env(cfg)
    obs, _ = env.reset(seed=cfg.seed)
    obs = as_dict(obs)
    model = make_model(cfg, obs).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate, eps=1e-5)
    vec_key = VECTOR_KEY[cfg.task]
    obs_rms, ret_rms = RunningMeanStd(obs[vec_key].shape[-1:]), RunningMeanStd()
    global_step, start_update = 0, 0
    # provenance carried in every checkpoint (usv-distill's "distillation" record, say): a resume
    # keeps what its checkpoint held and appends itself to extra["resumes"]
    extra: dict = {}

    metrics_path = out_dir / "metrics.csv"
    if resume:
        ckpt = torch.load(resume, map_location=device, weights_only=False)
        extra = dict(ckpt.get("extra") or {})
        extra["resumes"] = list(extra.get("resumes", [])) + [
            {"from_global_step": int(ckpt["global_step"]), "config": dataclasses.asdict(cfg)}]
        model_state, optimizer_state = ckpt["model"], ckpt["optimizer"]
        saved_privileged = bool(ckpt["config"].get("privileged_critic", False))
        if cfg.task == "avoid" and cfg.privileged_critic and not saved_privileged:
            # a symmetric critic grows the new inputs with zero weights: the same values to start
            names = [name for name, _ in model.named_parameters()]
            model_state, optimizer_state = N.widen_critic_inputs(model_state, optimizer_state, names,
                                                                 critic_state_dim(cfg))
        elif saved_privileged and not cfg.privileged_critic:
            raise ValueError("the checkpoint's critic reads the privileged critic state; it cannot be dropped on resume")
        model.load_state_dict(model_state)
        optimizer.load_state_dict(optimizer_state)
        obs_rms.load_state_dict(ckpt["obs_rms"])
        ret_rms.load_state_dict(ckpt["ret_rms"])
        global_step, start_update = ckpt["global_step"], ckpt["update"]
        if metrics_path.exists():  # rows logged after the checkpoint are replayed: drop them
            with open(metrics_path, newline="") as f:
                rows = list(csv.DictReader(f))
            kept = [r for r in rows if int(r["global_step"]) <= global_step]
            if len(kept) < len(rows):
                with open(metrics_path, "w", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=list(rows[0]))
                    w.writeheader()
                    w.writerows(kept)
        # Episodes restart from a seed derived from the update index, so a resumed run
        # does not replay the episodes it has already seen.
        obs, _ = env.reset(seed=cfg.seed + 1_000_003 * start_update)
        obs = as_dict(obs)
    else:
        metrics_path.unlink(missing_ok=True)
    with open(out_dir / "config.json", "w") as f:  # the settings the run continues with
        json.dump(dataclasses.asdict(cfg), f, indent=2)
    # A resumed run may change its buffer (n_envs × num_steps): count the updates still to do
    # from the steps left, so the step budget, not the update count, ends the run.
    num_updates = start_update + max(0, math.ceil((cfg.total_steps - global_step) / cfg.buffer_size))

    n, T = cfg.n_envs, cfg.num_steps
    buf_obs = {k: np.zeros((T, n, *v.shape[1:]), dtype=v.dtype) for k, v in obs.items()}
    buf_action = torch.zeros((T, n), device=device)
    buf_logprob = torch.zeros((T, n), device=device)
    buf_reward = torch.zeros((T, n), device=device)
    buf_done = torch.zeros((T, n), device=device)
    buf_value = torch.zeros((T, n), device=device)

    running_return = np.zeros(n)        # discounted, for reward scaling
    episode_return = np.zeros(n)        # raw, for logging
    episode_len = np.zeros(n, dtype=int)
    recent = {"return": [], "success": [], "length": []}

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=global_step + (num_updates - start_update) * cfg.buffer_size, initial=global_step,
                   unit="step", dynamic_ncols=True, desc=f"train {cfg.task}")
    t_start, steps_at_start = time.time(), global_step
    last_checkpoint_step = global_step

    for update in range(start_update, num_updates):
        # 0. learning-rate schedule and the normalisation the policy sees this round
        if cfg.anneal_lr:  # linear in the steps taken (the same as in updates while the buffer is unchanged)
            for g in optimizer.param_groups:
                g["lr"] = cfg.learning_rate * max(0.0, 1.0 - global_step / cfg.total_steps)
        if cfg.normalise_obs:
            model.norm.mean.copy_(torch.as_tensor(obs_rms.mean, dtype=torch.float32))
            model.norm.std.copy_(torch.as_tensor(np.sqrt(obs_rms.var) + 1e-8, dtype=torch.float32))

        # 1. rollout
        for t in range(T):
            if cfg.normalise_obs:
                obs_rms.update(obs[vec_key])
            for k in obs:
                buf_obs[k][t] = obs[k]
            with torch.no_grad():
                value, dist = model.value_and_distribution(to_tensors(obs, device))
                action = dist.sample().clamp(1e-6, 1 - 1e-6)
                buf_logprob[t] = dist.log_prob(action)
            buf_value[t], buf_action[t] = value, action
            rudder = N.unit_to_rudder(action).cpu().numpy()
            next_obs, reward, terminated, truncated, info = env.step(rudder)
            next_obs = as_dict(next_obs)
            done = terminated | truncated

            episode_return += reward
            episode_len += 1
            if cfg.normalise_reward:
                running_return = running_return * cfg.gamma + reward
                ret_rms.update(running_return)
                scaled = reward / math.sqrt(ret_rms.var + 1e-8)
                running_return[done] = 0.0
            else:
                scaled = reward.astype(float)
            # 2. truncated episodes bootstrap from the value of the state they were cut in
            if truncated.any():
                final = as_dict(info["final_obs"])
                idx = np.flatnonzero(truncated)
                with torch.no_grad():
                    v_final = model.value(to_tensors({k: v[idx] for k, v in final.items()}, device)).cpu().numpy()
                scaled = scaled.copy()
                scaled[idx] += cfg.gamma * v_final
            buf_reward[t] = torch.as_tensor(scaled, dtype=torch.float32, device=device)
            buf_done[t] = torch.as_tensor(done, dtype=torch.float32, device=device)
            for i in np.flatnonzero(done):
                recent["return"].append(episode_return[i])
                recent["success"].append(bool(info["success"][i]))
                recent["length"].append(int(episode_len[i]))
            episode_return[done], episode_len[done] = 0.0, 0
            obs = next_obs
        global_step += cfg.buffer_size

        # 3. generalised advantage estimation (eq. 6)
        with torch.no_grad():
            next_value = model.value(to_tensors(obs, device))
            advantages = compute_gae(buf_reward, buf_value, buf_done, next_value, cfg.gamma, cfg.gae_lambda)
            returns = advantages + buf_value

        # 4. clipped-surrogate updates (eq. 7)
        flat_obs = {k: torch.as_tensor(v.reshape(T * n, *v.shape[2:]), device=device) for k, v in buf_obs.items()}
        b_action, b_logprob = buf_action.reshape(-1), buf_logprob.reshape(-1)
        b_adv, b_ret, b_val = advantages.reshape(-1), returns.reshape(-1), buf_value.reshape(-1)
        clipfracs, approx_kl = [], torch.tensor(0.0)
        for _epoch in range(cfg.epochs):
            perm = torch.as_tensor(np_rng.permutation(T * n), device=device)
            for start in range(0, T * n, cfg.minibatch_size):
                mb = perm[start:start + cfg.minibatch_size]
                new_value, dist = model.value_and_distribution({k: v[mb] for k, v in flat_obs.items()})
                new_logprob = dist.log_prob(b_action[mb])
                log_ratio = new_logprob - b_logprob[mb]
                ratio = log_ratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - log_ratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > cfg.clip_coef).float().mean().item())
                adv = b_adv[mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                if cfg.clip_value_loss:
                    v_clipped = b_val[mb] + (new_value - b_val[mb]).clamp(-cfg.clip_coef, cfg.clip_coef)
                    v_loss = 0.5 * torch.max((new_value - b_ret[mb]) ** 2, (v_clipped - b_ret[mb]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((new_value - b_ret[mb]) ** 2).mean()
                entropy = dist.entropy().mean()
                loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
                optimizer.step()
            if cfg.target_kl is not None and approx_kl > cfg.target_kl:
                break

        # 5. log
        window = {k: v[-100:] for k, v in recent.items()}
        recent = window
        sps = (global_step - steps_at_start) / max(time.time() - t_start, 1e-9)
        row = {
            "update": update + 1, "global_step": global_step, "steps_per_s": round(sps, 1),
            "mean_return": float(np.mean(window["return"])) if window["return"] else float("nan"),
            "success_rate": float(np.mean(window["success"])) if window["success"] else float("nan"),
            "mean_length": float(np.mean(window["length"])) if window["length"] else float("nan"),
            "policy_loss": pg_loss.item(), "value_loss": v_loss.item(), "entropy": entropy.item(),
            "approx_kl": approx_kl.item(), "clipfrac": float(np.mean(clipfracs)),
            "lr": optimizer.param_groups[0]["lr"],
        }
        new_file = not metrics_path.exists()
        with open(metrics_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new_file:
                w.writeheader()
            w.writerow(row)
        if log_fn:
            log_fn(row)
        if bar is not None:
            bar.update(cfg.buffer_size)
            bar.set_postfix(sps=f"{sps:.0f}", ret=f"{row['mean_return']:.0f}", succ=f"{row['success_rate']:.2f}")

        # 6. checkpoint
        if (update + 1) % cfg.checkpoint_every == 0 or update + 1 == num_updates:
            if cfg.normalise_obs:  # the saved model carries the statistics it will be deployed with
                model.norm.mean.copy_(torch.as_tensor(obs_rms.mean, dtype=torch.float32))
                model.norm.std.copy_(torch.as_tensor(np.sqrt(obs_rms.var) + 1e-8, dtype=torch.float32))
            save_checkpoint(out_dir / "checkpoint.pt", cfg, model, optimizer, obs_rms, ret_rms, global_step, update + 1,
                            extra)
            if cfg.snapshot_every_steps and (global_step // cfg.snapshot_every_steps
                                             > last_checkpoint_step // cfg.snapshot_every_steps):
                shutil.copyfile(out_dir / "checkpoint.pt", out_dir / f"checkpoint_{global_step}.pt")
            last_checkpoint_step = global_step
    if bar is not None:
        bar.close()
    return out_dir / "checkpoint.pt"
