"""PPO with a Beta policy, every step in order (after CleanRL's ``ppo_continuous_action.py``).

Paper §2.3 (clipped objective, eq. 7), GAE (eq. 6) and Table 2 (hyperparameters, declared
once in :class:`training.config.PPOConfig`). One call of :func:`train` runs, per update:
:func:`anneal_learning_rate` → :func:`collect_rollout` (truncated episodes bootstrapped) →
:func:`advantages_and_returns` (GAE) → :func:`update_policy` (``epochs`` passes of minibatch
clipped-surrogate steps) → :func:`log_update` → :func:`maybe_checkpoint`.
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
from tqdm import tqdm

from sitl.vessel import NO_RANDOMISATION, VesselRandomisation
from training import networks as N
from training.avoid_env import CRITIC_STATE_DIM
from training.config import TASK_DEFAULTS, TASKS, PPOConfig  # noqa: F401  (re-exported: training.ppo.PPOConfig)
from training.envs import make_vec_env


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
    """The batched training environment of ``cfg`` (its task's options only)."""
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
    if cfg.task == "avoid" and cfg.traffic_behaviours:
        extra["traffic_behaviours"] = tuple(cfg.traffic_behaviours)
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


# ============================================================================ the loop
@dataclass
class Learner:
    """What the updates change: the network, its optimizer, the normalisation statistics, the
    step and update counts and the provenance carried in every checkpoint (``extra``)."""

    model: nn.Module
    optimizer: torch.optim.Optimizer
    obs_rms: RunningMeanStd
    ret_rms: RunningMeanStd
    global_step: int = 0
    update: int = 0
    extra: dict = field(default_factory=dict)


@dataclass
class EpisodeTracker:
    """Per-env running sums between resets: the discounted return (reward scaling) and the raw
    return and length (logging), and the last finished episodes for the log window."""

    running_return: np.ndarray
    episode_return: np.ndarray
    episode_len: np.ndarray
    recent: dict = field(default_factory=lambda: {"return": [], "success": [], "length": []})

    @classmethod
    def zeros(cls, n: int) -> "EpisodeTracker":
        return cls(np.zeros(n), np.zeros(n), np.zeros(n, dtype=int))


@dataclass
class Rollout:
    """One update's experience, [T, N] (observations as numpy, the rest as tensors)."""

    obs: dict[str, np.ndarray]
    action: torch.Tensor
    logprob: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    value: torch.Tensor


def resume_learner(learner: Learner, cfg: PPOConfig, path: Path, metrics_path: Path) -> None:
    """Load the checkpoint at ``path`` into ``learner``; a resume keeps what the checkpoint's
    ``extra`` held and appends itself to ``extra["resumes"]``."""
    ckpt = torch.load(path, map_location=cfg.device, weights_only=False)
    extra = dict(ckpt.get("extra") or {})
    extra["resumes"] = list(extra.get("resumes", [])) + [
        {"from_global_step": int(ckpt["global_step"]), "config": dataclasses.asdict(cfg)}]
    model_state, optimizer_state = ckpt["model"], ckpt["optimizer"]
    saved_privileged = bool(ckpt["config"].get("privileged_critic", False))
    if cfg.task == "avoid" and cfg.privileged_critic and not saved_privileged:
        # a symmetric critic grows the new inputs with zero weights: the same values to start
        names = [name for name, _ in learner.model.named_parameters()]
        model_state, optimizer_state = N.widen_critic_inputs(model_state, optimizer_state, names,
                                                             critic_state_dim(cfg))
    elif saved_privileged and not cfg.privileged_critic:
        raise ValueError("the checkpoint's critic reads the privileged critic state; it cannot be dropped on resume")
    learner.model.load_state_dict(model_state)
    learner.optimizer.load_state_dict(optimizer_state)
    learner.obs_rms.load_state_dict(ckpt["obs_rms"])
    learner.ret_rms.load_state_dict(ckpt["ret_rms"])
    learner.global_step, learner.update, learner.extra = ckpt["global_step"], ckpt["update"], extra
    drop_rows_after(metrics_path, learner.global_step)


def drop_rows_after(metrics_path: Path, global_step: int) -> None:
    """Rows logged after the checkpoint are replayed on resume: drop them from ``metrics.csv``."""
    if not metrics_path.exists():
        return
    with open(metrics_path, newline="") as f:
        rows = list(csv.DictReader(f))
    kept = [r for r in rows if int(r["global_step"]) <= global_step]
    if len(kept) < len(rows):
        with open(metrics_path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(kept)


def anneal_learning_rate(cfg: PPOConfig, learner: Learner) -> None:
    """Linear in the steps taken (the same as in updates while the buffer is unchanged)."""
    if cfg.anneal_lr:
        for g in learner.optimizer.param_groups:
            g["lr"] = cfg.learning_rate * max(0.0, 1.0 - learner.global_step / cfg.total_steps)


def sync_normalisation(cfg: PPOConfig, learner: Learner) -> None:
    """Copy the running observation statistics into the model's input normalisation."""
    if cfg.normalise_obs:
        rms, norm = learner.obs_rms, learner.model.norm
        norm.mean.copy_(torch.as_tensor(rms.mean, dtype=torch.float32))
        norm.std.copy_(torch.as_tensor(np.sqrt(rms.var) + 1e-8, dtype=torch.float32))


def scale_rewards(cfg: PPOConfig, learner: Learner, tracker: EpisodeTracker, reward, done) -> np.ndarray:
    """Rewards divided by the running std of the discounted return (when ``normalise_reward``)."""
    if not cfg.normalise_reward:
        return reward.astype(float)
    tracker.running_return = tracker.running_return * cfg.gamma + reward
    learner.ret_rms.update(tracker.running_return)
    scaled = reward / math.sqrt(learner.ret_rms.var + 1e-8)
    tracker.running_return[done] = 0.0
    return scaled


def bootstrap_truncated(cfg: PPOConfig, model, scaled, truncated, info, device) -> np.ndarray:
    """Truncated episodes bootstrap from the value of the state they were cut in: + γ·V(s_T)."""
    if not truncated.any():
        return scaled
    final = as_dict(info["final_obs"])
    idx = np.flatnonzero(truncated)
    with torch.no_grad():
        v_final = model.value(to_tensors({k: v[idx] for k, v in final.items()}, device)).cpu().numpy()
    scaled = scaled.copy()
    scaled[idx] += cfg.gamma * v_final
    return scaled


def collect_rollout(cfg: PPOConfig, env, obs: dict, learner: Learner, tracker: EpisodeTracker,
                    device) -> tuple[Rollout, dict]:
    """``num_steps`` steps of every env under the current policy; the rollout and the next observation."""
    T, n, model = cfg.num_steps, cfg.n_envs, learner.model
    zeros = lambda: torch.zeros((T, n), device=device)  # noqa: E731
    ro = Rollout({k: np.zeros((T, n, *v.shape[1:]), dtype=v.dtype) for k, v in obs.items()},
                 zeros(), zeros(), zeros(), zeros(), zeros())
    for t in range(T):
        if cfg.normalise_obs:
            learner.obs_rms.update(obs[VECTOR_KEY[cfg.task]])
        for k in obs:
            ro.obs[k][t] = obs[k]
        with torch.no_grad():
            value, dist = model.value_and_distribution(to_tensors(obs, device))
            action = dist.sample().clamp(1e-6, 1 - 1e-6)
            ro.logprob[t] = dist.log_prob(action)
        ro.value[t], ro.action[t] = value, action
        next_obs, reward, terminated, truncated, info = env.step(N.unit_to_rudder(action).cpu().numpy())
        done = terminated | truncated
        tracker.episode_return += reward
        tracker.episode_len += 1
        scaled = scale_rewards(cfg, learner, tracker, reward, done)
        scaled = bootstrap_truncated(cfg, model, scaled, truncated, info, device)
        ro.reward[t] = torch.as_tensor(scaled, dtype=torch.float32, device=device)
        ro.done[t] = torch.as_tensor(done, dtype=torch.float32, device=device)
        for i in np.flatnonzero(done):
            tracker.recent["return"].append(tracker.episode_return[i])
            tracker.recent["success"].append(bool(info["success"][i]))
            tracker.recent["length"].append(int(tracker.episode_len[i]))
        tracker.episode_return[done], tracker.episode_len[done] = 0.0, 0
        obs = as_dict(next_obs)
    learner.global_step += cfg.buffer_size
    return ro, obs


def advantages_and_returns(cfg: PPOConfig, model, ro: Rollout, next_obs: dict, device):
    """GAE advantages (eq. 6) and the value targets A + V."""
    with torch.no_grad():
        next_value = model.value(to_tensors(next_obs, device))
        advantages = compute_gae(ro.reward, ro.value, ro.done, next_value, cfg.gamma, cfg.gae_lambda)
    return advantages, advantages + ro.value


def clipped_losses(cfg: PPOConfig, model, mb_obs, action, logprob, adv, ret, old_value):
    """The clipped surrogate (eq. 7), the (clipped) value loss, the entropy and the KL estimate."""
    new_value, dist = model.value_and_distribution(mb_obs)
    log_ratio = dist.log_prob(action) - logprob
    ratio = log_ratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1) - log_ratio).mean()
        clipfrac = ((ratio - 1.0).abs() > cfg.clip_coef).float().mean().item()
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
    if cfg.clip_value_loss:
        v_clipped = old_value + (new_value - old_value).clamp(-cfg.clip_coef, cfg.clip_coef)
        v_loss = 0.5 * torch.max((new_value - ret) ** 2, (v_clipped - ret) ** 2).mean()
    else:
        v_loss = 0.5 * ((new_value - ret) ** 2).mean()
    return pg_loss, v_loss, dist.entropy().mean(), approx_kl, clipfrac


def update_policy(cfg: PPOConfig, learner: Learner, ro: Rollout, advantages, returns, np_rng, device) -> dict:
    """``epochs`` passes of minibatch clipped-surrogate steps over the rollout; the last step's figures."""
    model, optimizer, size = learner.model, learner.optimizer, cfg.buffer_size
    flat_obs = {k: torch.as_tensor(v.reshape(size, *v.shape[2:]), device=device) for k, v in ro.obs.items()}
    b_action, b_logprob, b_val = ro.action.reshape(-1), ro.logprob.reshape(-1), ro.value.reshape(-1)
    b_adv, b_ret = advantages.reshape(-1), returns.reshape(-1)
    clipfracs, approx_kl = [], torch.tensor(0.0)
    for _epoch in range(cfg.epochs):
        perm = torch.as_tensor(np_rng.permutation(size), device=device)
        for start in range(0, size, cfg.minibatch_size):
            mb = perm[start:start + cfg.minibatch_size]
            pg_loss, v_loss, entropy, approx_kl, clipfrac = clipped_losses(
                cfg, model, {k: v[mb] for k, v in flat_obs.items()}, b_action[mb], b_logprob[mb], b_adv[mb],
                b_ret[mb], b_val[mb])
            clipfracs.append(clipfrac)
            loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optimizer.step()
        if cfg.target_kl is not None and approx_kl > cfg.target_kl:
            break
    return {"policy_loss": pg_loss.item(), "value_loss": v_loss.item(), "entropy": entropy.item(),
            "approx_kl": approx_kl.item(), "clipfrac": float(np.mean(clipfracs))}


def log_update(metrics_path: Path, learner: Learner, tracker: EpisodeTracker, losses: dict, sps: float) -> dict:
    """Append the update's row (the last 100 episodes' figures, the losses) to ``metrics.csv``."""
    window = tracker.recent = {k: v[-100:] for k, v in tracker.recent.items()}

    def mean(key):
        return float(np.mean(window[key])) if window[key] else float("nan")

    row = {"update": learner.update, "global_step": learner.global_step, "steps_per_s": round(sps, 1),
           "mean_return": mean("return"), "success_rate": mean("success"), "mean_length": mean("length"),
           **losses, "lr": learner.optimizer.param_groups[0]["lr"]}
    new_file = not metrics_path.exists()
    with open(metrics_path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new_file:
            w.writeheader()
        w.writerow(row)
    return row


def maybe_checkpoint(cfg: PPOConfig, learner: Learner, out_dir: Path, num_updates: int, last_step: int) -> int:
    """Every ``checkpoint_every`` updates and after the last: ``checkpoint.pt`` (and a
    ``checkpoint_<steps>.pt`` snapshot when a ``snapshot_every_steps`` boundary was crossed).
    Returns the step of the last checkpoint."""
    if learner.update % cfg.checkpoint_every and learner.update != num_updates:
        return last_step
    sync_normalisation(cfg, learner)  # the saved model carries the statistics it will be deployed with
    path, step = out_dir / "checkpoint.pt", learner.global_step
    save_checkpoint(path, cfg, learner.model, learner.optimizer, learner.obs_rms, learner.ret_rms, step,
                    learner.update, learner.extra)
    every = cfg.snapshot_every_steps
    if every and step // every > last_step // every:
        shutil.copyfile(path, out_dir / f"checkpoint_{step}.pt")
    return step


def progress_bar(cfg: PPOConfig, learner: Learner, num_updates: int):
    return tqdm(total=learner.global_step + (num_updates - learner.update) * cfg.buffer_size,
                initial=learner.global_step, unit="step", dynamic_ncols=True, desc=f"train {cfg.task}")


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
    obs = as_dict(env.reset(seed=cfg.seed)[0])
    model = make_model(cfg, obs).to(device)
    learner = Learner(model, torch.optim.Adam(model.parameters(), lr=cfg.learning_rate, eps=1e-5),
                      RunningMeanStd(obs[VECTOR_KEY[cfg.task]].shape[-1:]), RunningMeanStd())
    metrics_path = out_dir / "metrics.csv"
    if resume:
        resume_learner(learner, cfg, Path(resume), metrics_path)
        # episodes restart from a seed derived from the update index: no replay of seen episodes
        obs = as_dict(env.reset(seed=cfg.seed + 1_000_003 * learner.update)[0])
    else:
        metrics_path.unlink(missing_ok=True)
    with open(out_dir / "config.json", "w") as f:  # the settings the run continues with
        json.dump(dataclasses.asdict(cfg), f, indent=2)
    # a resumed run may change its buffer: the step budget, not the update count, ends the run
    num_updates = learner.update + max(0, math.ceil((cfg.total_steps - learner.global_step) / cfg.buffer_size))
    tracker = EpisodeTracker.zeros(cfg.n_envs)
    bar = progress_bar(cfg, learner, num_updates) if progress else None
    t_start, steps_at_start = time.time(), learner.global_step
    last_checkpoint_step = learner.global_step
    while learner.update < num_updates:
        anneal_learning_rate(cfg, learner)
        sync_normalisation(cfg, learner)
        ro, obs = collect_rollout(cfg, env, obs, learner, tracker, device)
        advantages, returns = advantages_and_returns(cfg, model, ro, obs, device)
        losses = update_policy(cfg, learner, ro, advantages, returns, np_rng, device)
        learner.update += 1
        sps = (learner.global_step - steps_at_start) / max(time.time() - t_start, 1e-9)
        row = log_update(metrics_path, learner, tracker, losses, sps)
        if log_fn:
            log_fn(row)
        if bar is not None:
            bar.update(cfg.buffer_size)
            bar.set_postfix(sps=f"{sps:.0f}", ret=f"{row['mean_return']:.0f}", succ=f"{row['success_rate']:.2f}")
        last_checkpoint_step = maybe_checkpoint(cfg, learner, out_dir, num_updates, last_checkpoint_step)
    if bar is not None:
        bar.close()
    return out_dir / "checkpoint.pt"
