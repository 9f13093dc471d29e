"""SAC networks: a tanh-squashed Gaussian actor and twin Q critics (docs/reference.md#actor,
docs/reference.md#critics).

Shapes: obs (B, obs_dim) float32 in the robot frame, actions (B, act_dim) in [-1, 1]
(the body-frame velocity command divided by v_max). Initialisation is PyTorch's default, as
in the original.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


OBS_CLIP = 10.0  # normalised inputs are clipped to +-this: a rarely seen feature cannot blow up


def mlp_trunk(in_dim: int, hidden_sizes: Sequence[int], *, layer_norm: bool = False) -> nn.Sequential:
    """Linear-ReLU layers, with a ReLU after the last hidden layer too (docs/reference.md#actor).

    ``layer_norm`` puts a LayerNorm between each Linear and its ReLU (as RLPD and DroQ do in the
    critics: it bounds the features, so Q cannot run away on rarely seen inputs).
    """
    if not hidden_sizes:
        raise ValueError("hidden_sizes must name at least one hidden layer")
    layers: list[nn.Module] = []
    for width in hidden_sizes:
        layers.append(nn.Linear(in_dim, int(width)))
        if layer_norm:
            layers.append(nn.LayerNorm(int(width)))
        layers.append(nn.ReLU())
        in_dim = int(width)
    return nn.Sequential(*layers)


class ObsNormalizer(nn.Module):
    """x -> clip((x - shift) * scale, +-OBS_CLIP), per observation dimension.

    The shift and scale are buffers, not parameters: the learner sets them (fixed scales or
    running statistics, ``SACConfig.obs_norm``) and they travel inside every state dict, so
    rollout workers, checkpoints and evaluation apply exactly the learner's normalisation. The
    defaults (0, 1) are the identity; without normalisation the input passes untouched.
    """

    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.register_buffer("shift", torch.zeros(int(obs_dim)))
        self.register_buffer("scale", torch.ones(int(obs_dim)))
        self.register_buffer("active", torch.zeros((), dtype=torch.bool))
        self.shift: torch.Tensor
        self.scale: torch.Tensor
        self.active: torch.Tensor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not bool(self.active):
            return obs
        return ((obs - self.shift) * self.scale).clamp(-OBS_CLIP, OBS_CLIP)

    @torch.no_grad()
    def set(self, shift: torch.Tensor, scale: torch.Tensor) -> None:
        self.shift.copy_(shift)
        self.scale.copy_(scale)
        self.active.fill_(True)


def squash_sample(
    mu: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tanh-squashed Gaussian sample and its log-density (docs/reference.md#actor; Haarnoja et al.
    2018, appendix C).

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


GOAL_FEATURES = 3  # appended by ``network_input`` when goal features are on


def network_input(obs: torch.Tensor, normalizer: ObsNormalizer, goal_features: bool) -> torch.Tensor:
    """The first layer's input: the normalised observation, plus with ``goal_features`` the goal
    direction as a unit vector and tanh(goal distance), computed from the raw goal vector (obs
    columns 0-1, robot frame).

    Why: the direction to the goal is what a go-to-goal action needs, but in the raw goal vector
    it is carried by two numbers that shrink to zero at the goal, so near the goal a small MLP
    turns it into a direction poorly (measured: 55 deg median heading error within 0.3 m). The
    unit vector keeps that direction at full scale at every distance.
    """
    x = normalizer(obs)
    if not goal_features:
        return x
    goal = obs[:, :2]
    distance = goal.norm(dim=1, keepdim=True)
    unit = goal / distance.clamp_min(1e-6)
    return torch.cat([x, unit, torch.tanh(distance)], dim=1)


class TanhGaussianActor(nn.Module):
    """pi(a|s): ReLU MLP trunk, then mean and log-std heads (log-std clamped to [-20, 2]).

    With obs_dim 180, act_dim 2 and hidden (1024,) * 4 it has 3,338,244 parameters (docs/reference.md#actor).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int],
        *,
        goal_features: bool = False,
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.goal_features = bool(goal_features)
        self.normalizer = ObsNormalizer(self.obs_dim)
        self.trunk = mlp_trunk(self.obs_dim + GOAL_FEATURES * self.goal_features, hidden_sizes)
        self.mu_head = nn.Linear(int(hidden_sizes[-1]), self.act_dim)
        self.log_std_head = nn.Linear(int(hidden_sizes[-1]), self.act_dim)

    def distribution_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim) -> mu (B, act_dim), log_std (B, act_dim) clamped to [-20, 2]."""
        features = self.trunk(network_input(obs, self.normalizer, self.goal_features))
        log_std = self.log_std_head(features).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mu_head(features), log_std

    def forward(
        self,
        obs: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim) -> action (B, act_dim) in [-1, 1], log_prob (B,).

        ``deterministic`` returns tanh(mu) (and its log-density). ``generator`` makes the
        noise reproducible without touching torch's global RNG; ``noise`` (B, act_dim) is the
        standard normal draw itself (a learner group draws it for the whole batch).
        """
        mu, log_std = self.distribution_params(obs)
        if deterministic:
            noise = None
        elif noise is None:
            noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return squash_sample(mu, log_std, noise)


class QNetwork(nn.Module):
    """Q(s, a): ReLU MLP on [obs, action] -> scalar (docs/reference.md#critics).

    3,337,217 parameters for the paper preset.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int],
        *,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.trunk = mlp_trunk(int(obs_dim) + int(act_dim), hidden_sizes, layer_norm=layer_norm)
        self.head = nn.Linear(int(hidden_sizes[-1]), 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """obs (B, obs_dim) already normalised, action (B, act_dim) -> q (B,)."""
        return self.head(self.trunk(torch.cat([obs, action], dim=-1))).squeeze(-1)


class TwinQCritic(nn.Module):
    """Two independent Q networks (clipped double-Q, Fujimoto et al. 2018; SAC 2019 §5), evaluated
    together: one batched matrix product per layer (``_ensemble_rest``). The parameters stay the two
    heads' own (``q1.*``, ``q2.*``), so ``q1(x, a)``, ``q2(x, a)`` compute the same maths one head at a
    time (the rounding differs at ~1e-7)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int],
        *,
        layer_norm: bool = False,
        goal_features: bool = False,
    ) -> None:
        super().__init__()
        self.goal_features = bool(goal_features)
        self.normalizer = ObsNormalizer(obs_dim)  # the same shift/scale as the actor's (learner sets both)
        in_dim = int(obs_dim) + GOAL_FEATURES * self.goal_features
        self.q1 = QNetwork(in_dim, act_dim, hidden_sizes, layer_norm=layer_norm)
        self.q2 = QNetwork(in_dim, act_dim, hidden_sizes, layer_norm=layer_norm)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, obs_dim), action (B, act_dim) -> (q1 (B,), q2 (B,))."""
        x = network_input(obs, self.normalizer, self.goal_features)
        # the first layer's input is the same for both heads: one (B, in) x (in, 2 width) product,
        # and the [x, action] concatenation once, not once per head
        weight, bias = self._first_layer()
        return self._ensemble_rest(F.linear(torch.cat([x, action], dim=-1), weight, bias))

    def obs_features(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, 2 width): the observation's share of both heads' first layer.

        The first layer is linear in [x, action], so this share can be computed once per batch and
        reused for another action (``from_obs_features``): the learner's actor step evaluates the
        critics on the batch's observations again, with the policy's actions.
        """
        x = network_input(obs, self.normalizer, self.goal_features)
        weight, _ = self._first_layer()
        return F.linear(x, weight[:, : x.shape[1]])

    def from_obs_features(
        self, features: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(q1, q2) from ``obs_features`` and the action; the same maths as ``forward``."""
        weight, bias = self._first_layer()
        return self._ensemble_rest(features + F.linear(action, weight[:, -action.shape[1] :], bias))

    def _first_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Both heads' first Linear stacked along the output: (2 width, in), (2 width,)."""
        first1, first2 = self.q1.trunk[0], self.q2.trunk[0]
        assert isinstance(first1, nn.Linear) and isinstance(first2, nn.Linear)
        return torch.cat([first1.weight, first2.weight]), torch.cat([first1.bias, first2.bias])

    def _ensemble_rest(self, first: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both heads after the first Linear, one batched product per layer on (2, in, out) weights
        stacked from q1, q2. ``first``: (B, 2 width), the first Linear's output.

        The weights are stacked on every call rather than stored stacked, so the parameters, the
        state dict, the optimiser state and Polyak stay per head; the stack is a copy of ~80k
        floats, small next to the products. Same maths as the heads one at a time; the rounding
        differs (bmm against two mm).
        """
        h = first.view(len(first), 2, -1).transpose(0, 1)  # (2, B, width)
        for m1, m2 in zip(list(self.q1.trunk)[1:], list(self.q2.trunk)[1:], strict=True):
            if isinstance(m1, nn.Linear) and isinstance(m2, nn.Linear):
                h = _ensemble_linear(h, m1, m2)
            elif isinstance(m1, nn.LayerNorm) and isinstance(m2, nn.LayerNorm):
                h = F.layer_norm(h, m1.normalized_shape, eps=m1.eps)
                weight = torch.stack([m1.weight, m2.weight]).unsqueeze(1)
                h = torch.addcmul(torch.stack([m1.bias, m2.bias]).unsqueeze(1), h, weight)
            else:
                h = torch.relu(h)
        q = _ensemble_linear(h, self.q1.head, self.q2.head).squeeze(-1)  # (2, B)
        return q[0], q[1]


def _ensemble_linear(h: torch.Tensor, m1: nn.Linear, m2: nn.Linear) -> torch.Tensor:
    """h (2, B, in) -> (2, B, out): member i through layer m_i, as one baddbmm."""
    weight = torch.stack([m1.weight, m2.weight]).transpose(1, 2)  # (2, in, out)
    return torch.baddbmm(torch.stack([m1.bias, m2.bias]).unsqueeze(1), h, weight)


def has_goal_features(actor_state: dict[str, Any], obs_dim: int) -> bool:
    """Whether saved actor weights were built with goal features (read from the first layer's width)."""
    return int(actor_state["trunk.0.weight"].shape[1]) == int(obs_dim) + GOAL_FEATURES
