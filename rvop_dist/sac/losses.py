"""SAC losses as pure functions (docs/reference.md#sac-update).

Equation numbers refer to Haarnoja et al., "Soft Actor-Critic Algorithms and Applications"
(arXiv:1812.05905, 2019), which adds automatic temperature tuning to the 2018 paper
(arXiv:1801.01290). All batch tensors are (B,); scalars are returned as 0-d tensors.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn


def _as_constant(value: torch.Tensor | float) -> torch.Tensor | float:
    """Temperature alpha enters the critic and actor losses as a constant (no gradient to log alpha)."""
    return value.detach() if isinstance(value, torch.Tensor) else value


def critic_target(
    reward: torch.Tensor,
    done: torch.Tensor,
    next_q1: torch.Tensor,
    next_q2: torch.Tensor,
    next_log_prob: torch.Tensor,
    alpha: torch.Tensor | float,
    gamma: float,
) -> torch.Tensor:
    """Soft Bellman target y = r + gamma (1 - done) (min(Q1', Q2') - alpha log pi(a'|s')).

    Eqs. 2-3 of the 2019 paper (the soft state value V(s') = E[Q(s', a') - alpha log pi(a'|s')]),
    with the clipped double-Q minimum over the two target critics. ``done`` is 1.0 only for true
    terminal steps (goal reached); time-outs bootstrap. With ``train.n_step`` > 1 ``done`` also
    carries the bootstrap power: 1 - done = gamma^(m-1) for an m-step row (train/nstep.py). The
    result is detached: it is a regression target, no gradient flows into the target critics or the
    actor through it.
    """
    soft_value = torch.minimum(next_q1, next_q2) - _as_constant(alpha) * next_log_prob
    return (reward + gamma * (1.0 - done) * soft_value).detach()


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """J_Q = mean (Q1 - y)^2 + mean (Q2 - y)^2 (eq. 5 for each critic, summed; docs/reference.md#sac-update).

    The 1/2 of eq. 5 is dropped, as in the original code; it only rescales the learning rate.
    """
    target = target.detach()
    return (q1 - target).square().mean() + (q2 - target).square().mean()


def actor_loss(
    log_prob: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor, alpha: torch.Tensor | float
) -> torch.Tensor:
    """J_pi = mean(alpha log pi(a~|s) - min(Q1, Q2)(s, a~)), a~ reparameterised (eq. 7 / eq. 9).

    The caller freezes the critics so that the gradient reaches only the actor (through log_prob
    and through a~ in q1, q2); alpha is treated as a constant here.
    """
    return (_as_constant(alpha) * log_prob - torch.minimum(q1, q2)).mean()


def alpha_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """J(alpha) = -mean(log alpha * (log pi(a~|s) + H_target)) (eq. 18, parameterised by log alpha).

    Standard form: the multiplier is log alpha (so alpha = exp(log alpha) stays positive) and
    log_prob is from the *current* states' actions, detached. The original's alpha multiplier and
    next-state log-prob are defect 10 of docs/reference.md#known-defects-of-the-original. Lowers
    alpha when the entropy -E[log pi] is above H_target and raises it when below.
    """
    return -(log_alpha * (log_prob + target_entropy).detach()).mean()


@torch.no_grad()
def polyak_update(
    target: nn.Module | Iterable[torch.Tensor], source: nn.Module | Iterable[torch.Tensor], tau: float
) -> None:
    """In place: theta_target <- (1 - tau) theta_target + tau theta_source (2019 paper, Algorithm 1).

    tau = 1 copies exactly and tau = 0 keeps the target (lerp is exact at both ends). Modules are
    matched parameter by parameter in registration order.
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must lie in [0, 1], got {tau}")
    target_params = list(target.parameters() if isinstance(target, nn.Module) else target)
    source_params = list(source.parameters() if isinstance(source, nn.Module) else source)
    if len(target_params) != len(source_params):
        raise ValueError(
            f"parameter count mismatch: target {len(target_params)}, source {len(source_params)}"
        )
    torch._foreach_lerp_(target_params, source_params, tau)
