"""SAC losses against hand-computed values; gradient isolation; Polyak averaging."""

from __future__ import annotations

import math

import pytest
import torch

from rvop_dist.sac import losses
from rvop_dist.sac.networks import TanhGaussianActor, TwinQCritic


def t(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64)


def test_critic_target_hand_values():
    # y = r + gamma (1 - done) (min(q1', q2') - alpha logp')
    y = losses.critic_target(
        reward=t(1.0, -2.0, 0.5),
        done=t(0.0, 1.0, 0.0),
        next_q1=t(3.0, 10.0, -1.0),
        next_q2=t(2.0, 20.0, -4.0),
        next_log_prob=t(-1.0, 5.0, 2.0),
        alpha=0.5,
        gamma=0.9,
    )
    expected = [1.0 + 0.9 * (2.0 + 0.5), -2.0, 0.5 + 0.9 * (-4.0 - 1.0)]
    torch.testing.assert_close(y, t(*expected))


def test_critic_target_is_detached_even_with_tensor_alpha():
    next_q = t(1.0, 2.0).requires_grad_()
    log_alpha = torch.zeros((), dtype=torch.float64, requires_grad=True)
    y = losses.critic_target(t(0.0, 0.0), t(0.0, 0.0), next_q, next_q, t(1.0, 1.0), log_alpha.exp(), 0.99)
    assert not y.requires_grad


def test_critic_loss_is_sum_of_two_mses():
    loss = losses.critic_loss(t(1.0, 2.0, 3.0), t(0.0, 0.0, 0.0), t(1.0, 1.0, 1.0))
    # MSE(q1) = (0 + 1 + 4)/3, MSE(q2) = 1
    assert loss.item() == pytest.approx(5.0 / 3.0 + 1.0)


def test_actor_loss_hand_values():
    loss = losses.actor_loss(t(-1.0, 2.0), t(3.0, 0.0), t(1.0, 4.0), alpha=0.5)
    # mean(0.5*(-1) - 1, 0.5*2 - 0) = mean(-1.5, 1.0)
    assert loss.item() == pytest.approx(-0.25)


def test_alpha_loss_hand_value_and_sign():
    log_alpha = torch.tensor(math.log(2.0), dtype=torch.float64, requires_grad=True)
    log_prob = t(-1.0, -3.0)  # entropy 2 is above the target -2; log_prob + H_target = (-3, -5)
    loss = losses.alpha_loss(log_alpha, log_prob, target_entropy=-2.0)
    assert loss.item() == pytest.approx(-math.log(2.0) * (-4.0))
    loss.backward()
    assert log_alpha.grad.item() == pytest.approx(4.0)  # positive gradient: descent lowers alpha
    # entropy below target (log_prob high) -> negative gradient, alpha rises
    log_alpha.grad = None
    losses.alpha_loss(log_alpha, t(5.0), target_entropy=-2.0).backward()
    assert log_alpha.grad.item() < 0


def test_alpha_loss_does_not_reach_the_actor():
    torch.manual_seed(0)
    actor = TanhGaussianActor(3, 2, (8,))
    _, log_prob = actor(torch.randn(4, 3))
    log_alpha = torch.zeros((), requires_grad=True)
    losses.alpha_loss(log_alpha, log_prob, -2.0).backward()
    assert log_alpha.grad is not None
    assert all(p.grad is None for p in actor.parameters())


def test_actor_loss_reaches_only_the_actor_when_critics_frozen():
    torch.manual_seed(0)
    actor, critic = TanhGaussianActor(3, 2, (8,)), TwinQCritic(3, 2, (8,))
    log_alpha = torch.zeros((), requires_grad=True)
    obs = torch.randn(4, 3)
    critic.requires_grad_(False)
    action, log_prob = actor(obs)
    loss = losses.actor_loss(log_prob, *critic(obs, action), log_alpha.exp())
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.trunk.parameters())
    assert all(p.grad is None for p in critic.parameters())
    assert log_alpha.grad is None


def test_critic_loss_reaches_only_the_online_critic():
    torch.manual_seed(0)
    actor = TanhGaussianActor(3, 2, (8,))
    critic, target_critic = TwinQCritic(3, 2, (8,)), TwinQCritic(3, 2, (8,))
    obs, next_obs, act = torch.randn(4, 3), torch.randn(4, 3), torch.rand(4, 2) * 2 - 1
    next_action, next_log_prob = actor(next_obs)  # deliberately not under no_grad
    next_q1, next_q2 = target_critic(next_obs, next_action)
    y = losses.critic_target(torch.ones(4), torch.zeros(4), next_q1, next_q2, next_log_prob, 0.2, 0.99)
    losses.critic_loss(*critic(obs, act), y).backward()
    assert all(p.grad is not None for p in critic.parameters())
    assert all(p.grad is None for p in target_critic.parameters())
    assert all(p.grad is None for p in actor.parameters())


def test_polyak_endpoints_and_midpoint():
    torch.manual_seed(0)
    source, target = TwinQCritic(3, 2, (8,)), TwinQCritic(3, 2, (8,))
    before = [p.clone() for p in target.parameters()]
    losses.polyak_update(target, source, 0.0)
    assert all(torch.equal(a, b) for a, b in zip(target.parameters(), before, strict=True))
    losses.polyak_update(target, source, 0.25)
    for new, old, src in zip(target.parameters(), before, source.parameters(), strict=True):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * src)
    losses.polyak_update(target, source, 1.0)
    assert all(torch.equal(a, b) for a, b in zip(target.parameters(), source.parameters(), strict=True))
    assert not any(p.requires_grad and p.grad is not None for p in target.parameters())


def test_polyak_rejects_bad_tau_and_mismatched_modules():
    a, b = TwinQCritic(3, 2, (8,)), TwinQCritic(3, 2, (8, 8))
    with pytest.raises(ValueError, match="tau"):
        losses.polyak_update(a, a, 1.5)
    with pytest.raises(ValueError, match="mismatch"):
        losses.polyak_update(a, b, 0.5)
