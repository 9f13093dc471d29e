"""SAC networks (spec §5.1–5.2): a tanh-squashed Gaussian actor and twin Q critics.

Shapes: obs (B, obs_dim) float32 in the robot frame, actions (B, act_dim) in [-1, 1]
(the body-frame velocity command divided by v_max). Initialisation is PyTorch's default, as
in the original.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


def mlp_trunk(in_dim: int, hidden_sizes: Sequence[int]) -> nn.Sequential:
    """Linear-ReLU layers, with a ReLU after the last hidden layer too (spec §5.1)."""
    if not hidden_sizes:
        raise ValueError("hidden_sizes must name at least one hidden layer")
    layers: list[nn.Module] = []
    for width in hidden_sizes:
        layers += [nn.Linear(in_dim, int(width)), nn.ReLU()]
        in_dim = int(width)
    return nn.Sequential(*layers)


def squash_sample(
    mu: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tanh-squashed Gaussian sample and its log-density (spec §5.1; Haarnoja et al. 2018, appendix C).

    u = mu + sigma * noise (noise ~ N(0, I), reparameterised; ``None`` gives u = mu), a = tanh(u),
    log pi(a) = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)], with the numerically stable
    log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).

    mu, log_std, noise: (B, act_dim). Returns action (B, act_dim) in [-1, 1] and log_prob (B,).
    """
    if noise is None:
        u = mu
        gaussian = -log_std - _HALF_LOG_2PI  # the density at the mean: noise = 0
    else:
        u = mu + log_std.exp() * noise
        gaussian = -0.5 * noise.square() - log_std - _HALF_LOG_2PI
    tanh_correction = 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))
    log_prob = (gaussian - tanh_correction).sum(dim=-1)
    return torch.tanh(u), log_prob


class TanhGaussianActor(nn.Module):
    """pi(a|s): ReLU MLP trunk, then mean and log-std heads (log-std clamped to [-20, 2]).

    With obs_dim 180, act_dim 2 and hidden (1024,) * 4 it has 3,338,244 parameters (spec §5.1).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.trunk = mlp_trunk(self.obs_dim, hidden_sizes)
        self.mu_head = nn.Linear(int(hidden_sizes[-1]), self.act_dim)
        self.log_std_head = nn.Linear(int(hidden_sizes[-1]), self.act_dim)

    def distribution_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim) -> mu (B, act_dim), log_std (B, act_dim) clamped to [-20, 2]."""
        features = self.trunk(obs)
        log_std = self.log_std_head(features).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mu_head(features), log_std

    def forward(
        self,
        obs: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim) -> action (B, act_dim) in [-1, 1], log_prob (B,).

        ``deterministic`` returns tanh(mu) (and its log-density). ``generator`` makes the
        noise reproducible without touching torch's global RNG.
        """
        mu, log_std = self.distribution_params(obs)
        noise = None
        if not deterministic:
            noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return squash_sample(mu, log_std, noise)


class QNetwork(nn.Module):
    """Q(s, a): ReLU MLP on [obs, action] -> scalar (spec §5.2).

    3,337,217 parameters for the paper preset.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.trunk = mlp_trunk(int(obs_dim) + int(act_dim), hidden_sizes)
        self.head = nn.Linear(int(hidden_sizes[-1]), 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """obs (B, obs_dim), action (B, act_dim) -> q (B,)."""
        return self.head(self.trunk(torch.cat([obs, action], dim=-1))).squeeze(-1)


class TwinQCritic(nn.Module):
    """Two independent Q networks (clipped double-Q, Fujimoto et al. 2018; SAC 2019 §5)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.q1 = QNetwork(obs_dim, act_dim, hidden_sizes)
        self.q2 = QNetwork(obs_dim, act_dim, hidden_sizes)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim), action (B, act_dim) -> (q1 (B,), q2 (B,))."""
        return self.q1(obs, action), self.q2(obs, action)
