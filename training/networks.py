"""Actor–critic networks with a Beta rudder distribution (paper §3.2.5, §3.3.5).

The actor outputs (α, β) > 1 of a Beta distribution on [0, 1], mapped linearly to the
rudder range [-π/2, π/2]. The deterministic action the exported graphs return is the
distribution's **mean** α/(α + β), not the mode the paper names (§3.2.5): trained
policies put α ≈ 1 on the orbit, where the mode (α − 1)/(α + β − 2) jumps to the rudder
stop while the mean stays at the intended angle, so the mean flies the orbit the policy
learnt. docs/interfaces.md (model files) allows either.

Observation normalisation is part of the module (buffers ``obs_mean``/``obs_std``) so
the exported graph takes physical units.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.distributions import Beta

from runtime.conventions import RUDDER_LIMIT_RAD


def layer_init(layer: nn.Module, std: float = math.sqrt(2), bias: float = 0.0) -> nn.Module:
    """Orthogonal weights, constant bias (as CleanRL)."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


def beta_params(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two raw outputs → (α, β) = 1 + softplus(raw) + 10⁻³, both > 1 even in float32."""
    ab = 1.001 + nn.functional.softplus(raw)
    return ab[..., 0], ab[..., 1]


def beta_mode(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    return (alpha - 1.0) / (alpha + beta - 2.0).clamp_min(1e-6)


def beta_mean(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    return alpha / (alpha + beta)


def unit_to_rudder(a: torch.Tensor) -> torch.Tensor:
    """[0, 1] → [-π/2, π/2]."""
    return (2.0 * a - 1.0) * RUDDER_LIMIT_RAD


def rudder_to_unit(rudder: torch.Tensor) -> torch.Tensor:
    return (rudder / RUDDER_LIMIT_RAD + 1.0) / 2.0


def mlp(in_dim: int, hidden: int, out_dim: int, out_std: float) -> nn.Sequential:
    return nn.Sequential(
        layer_init(nn.Linear(in_dim, hidden)), nn.Tanh(),
        layer_init(nn.Linear(hidden, hidden)), nn.Tanh(),
        layer_init(nn.Linear(hidden, out_dim), std=out_std),
    )


class Normaliser(nn.Module):
    """Fixed affine normalisation (copied from the running statistics), clipped to ±clip."""

    def __init__(self, dim: int, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.clip = clip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)


class NavActorCritic(nn.Module):
    """Separate actor and critic, two 128-unit tanh layers each (§3.2.5, Figure 8)."""

    def __init__(self, obs_dim: int, hidden: int = 128):
        super().__init__()
        self.obs_dim = obs_dim
        self.norm = Normaliser(obs_dim)
        self.actor = mlp(obs_dim, hidden, 2, out_std=0.01)
        self.critic = mlp(obs_dim, hidden, 1, out_std=1.0)

    def value(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.critic(self.norm(obs["obs"])).squeeze(-1)

    def distribution(self, obs: dict[str, torch.Tensor]) -> Beta:
        return Beta(*beta_params(self.actor(self.norm(obs["obs"]))))

    def value_and_distribution(self, obs: dict[str, torch.Tensor]):
        return self.value(obs), self.distribution(obs)

    def deterministic_rudder(self, obs: torch.Tensor) -> torch.Tensor:
        """Physical observation [B, D] → rudder [B, 1] rad (what the ONNX graph computes)."""
        alpha, beta = beta_params(self.actor(self.norm(obs)))
        return unit_to_rudder(beta_mean(alpha, beta)).unsqueeze(-1)


def conv_trunk(image_size_px: int, channels: tuple[int, ...] = (16, 32, 64, 64)) -> tuple[nn.Sequential, int]:
    """Convolution–pooling stack reducing a square image to 4×4×64 (§3.3.5, Figure 14).

    Images of 64 px and more first pass an 8×8 stride-4 convolution, so that no layer
    convolves the full-resolution image with many channels (a plain conv-pool stack costs
    several times more per sample); then one 3×3 conv + 2×2 max-pool per halving down to 4×4.
    """
    if image_size_px < 8 or image_size_px & (image_size_px - 1):
        raise ValueError(f"radar image size must be a power of two ≥ 8, got {image_size_px}")
    layers: list[nn.Module] = []
    in_ch, size = 1, image_size_px
    if size >= 64:
        layers += [layer_init(nn.Conv2d(1, channels[0], 8, stride=4, padding=2)), nn.ReLU()]
        in_ch, size = channels[0], size // 4
    n_stages = int(math.log2(size // 4))
    stage_channels = list(channels[-n_stages:]) if n_stages <= len(channels) else [channels[0]] * (n_stages - len(channels)) + list(channels)
    for ch in stage_channels:
        layers += [layer_init(nn.Conv2d(in_ch, ch, 3, padding=1)), nn.ReLU(), nn.MaxPool2d(2)]
        in_ch = ch
    layers.append(nn.Flatten())
    return nn.Sequential(*layers), in_ch * 4 * 4


class DenseWithSkips(nn.Module):
    """Fully connected layers of decreasing width; the motion vector is re-fed to each (§3.3.5)."""

    def __init__(self, feat_dim: int, motion_dim: int, widths: tuple[int, ...], out_dim: int, out_std: float):
        super().__init__()
        dims = [feat_dim] + list(widths)
        self.hidden = nn.ModuleList(layer_init(nn.Linear(d + motion_dim, w)) for d, w in zip(dims[:-1], dims[1:]))
        self.out = layer_init(nn.Linear(widths[-1] + motion_dim, out_dim), std=out_std)

    def forward(self, features: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
        h = features
        for layer in self.hidden:
            h = torch.tanh(layer(torch.cat([h, motion], dim=-1)))
        return self.out(torch.cat([h, motion], dim=-1))


class AvoidActorCritic(nn.Module):
    """CNN on the radar image shared by actor and critic, motion vector fed to every dense layer (§3.3.5).

    ``critic_state_dim`` > 0 makes the critic asymmetric: it also reads ``obs["critic_state"]``,
    simulator truth the actor never sees (:meth:`training.avoid_env.AvoidVecEnv.critic_state`),
    fed to each of its dense layers beside the motion vector. Only the actor is exported, so the
    deployed policy's inputs are those of the paper."""

    def __init__(self, image_size_px: int, motion_dim: int = 6, widths: tuple[int, ...] = (256, 128, 64),
                 critic_state_dim: int = 0):
        super().__init__()
        self.image_size_px, self.motion_dim, self.critic_state_dim = image_size_px, motion_dim, critic_state_dim
        self.trunk, feat_dim = conv_trunk(image_size_px)
        self.norm = Normaliser(motion_dim)
        self.actor = DenseWithSkips(feat_dim, motion_dim, widths, 2, out_std=0.01)
        self.critic = DenseWithSkips(feat_dim, motion_dim + critic_state_dim, widths, 1, out_std=1.0)

    def _features(self, image: torch.Tensor, motion: torch.Tensor):
        return self.trunk(image.float() / 255.0), self.norm(motion)

    def _critic(self, f, m, obs) -> torch.Tensor:
        if self.critic_state_dim:
            m = torch.cat([m, obs["critic_state"].float()], dim=-1)
        return self.critic(f, m).squeeze(-1)

    def value(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        f, m = self._features(obs["radar_image"], obs["motion"])
        return self._critic(f, m, obs)

    def distribution(self, obs: dict[str, torch.Tensor]) -> Beta:
        f, m = self._features(obs["radar_image"], obs["motion"])
        return Beta(*beta_params(self.actor(f, m)))

    def value_and_distribution(self, obs: dict[str, torch.Tensor]):
        f, m = self._features(obs["radar_image"], obs["motion"])
        return self._critic(f, m, obs), Beta(*beta_params(self.actor(f, m)))

    def deterministic_rudder(self, radar_image: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
        f, m = self._features(radar_image, motion)
        alpha, beta = beta_params(self.actor(f, m))
        return unit_to_rudder(beta_mean(alpha, beta)).unsqueeze(-1)


def widen_critic_inputs(state: dict, optimizer_state: dict | None, param_names: list[str], extra: int):
    """Give a symmetric avoidance critic's saved weights ``extra`` more low-dimensional inputs
    (an asymmetric critic resumed from a symmetric checkpoint). Each critic layer reads
    [h, motion] and now [h, motion, critic_state]: zero columns are appended, so the critic's
    value is unchanged until training moves them. Adam's moments of those weights get zero
    columns too (``param_names`` in ``model.parameters()`` order). Returns both, widened."""
    state = dict(state)
    widened = set()
    for name, w in list(state.items()):
        if name.startswith("critic.") and name.endswith(".weight"):
            state[name] = torch.cat([w, w.new_zeros(w.shape[0], extra)], dim=1)
            widened.add(name)
    if optimizer_state is not None:
        optimizer_state = {"state": {k: dict(v) for k, v in optimizer_state["state"].items()},
                           "param_groups": optimizer_state["param_groups"]}
        for index, moments in optimizer_state["state"].items():
            if param_names[int(index)] in widened:
                for key in ("exp_avg", "exp_avg_sq"):
                    m = moments[key]
                    moments[key] = torch.cat([m, m.new_zeros(m.shape[0], extra)], dim=1)
    return state, optimizer_state
