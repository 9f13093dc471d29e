"""SAC networks: parameter counts (docs/reference.md#actor, docs/reference.md#critics), squashing,
log-prob, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.sac.networks import LOG_STD_MAX, LOG_STD_MIN, TanhGaussianActor, TwinQCritic, squash_sample
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.types import PolicyWeights

PAPER = (1024,) * 4


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_paper_preset_parameter_counts():
    assert count(TanhGaussianActor(180, 2, PAPER)) == 3_338_244
    critic = TwinQCritic(180, 2, PAPER)
    assert count(critic.q1) == count(critic.q2) == 3_337_217
    assert count(critic) == 2 * 3_337_217


def test_committed_three_layer_actor_count():
    # 3 hidden layers, as the committed config of the original; its thesis run had 4 (3,338,244)
    assert count(TanhGaussianActor(180, 2, (1024,) * 3)) == 2_288_644


def test_trunk_has_relu_after_last_hidden_layer():
    actor = TanhGaussianActor(5, 2, (8, 8))
    assert isinstance(actor.trunk[-1], torch.nn.ReLU)
    assert len(actor.trunk) == 4


def test_shapes_and_action_bounds():
    torch.manual_seed(0)
    actor, critic = TanhGaussianActor(7, 2, (16,)), TwinQCritic(7, 2, (16,))
    obs = torch.randn(11, 7) * 100  # large inputs saturate tanh
    action, log_prob = actor(obs)
    assert action.shape == (11, 2) and log_prob.shape == (11,)
    assert bool(((action >= -1) & (action <= 1)).all())
    assert torch.isfinite(log_prob).all()
    q1, q2 = critic(obs, action)
    assert q1.shape == q2.shape == (11,)
    assert not torch.equal(q1, q2)  # independent networks


def test_log_std_is_clamped():
    actor = TanhGaussianActor(3, 2, (4,))
    with torch.no_grad():
        actor.log_std_head.bias.fill_(1e3)
        _, high = actor.distribution_params(torch.zeros(2, 3))
        actor.log_std_head.bias.fill_(-1e3)
        _, low = actor.distribution_params(torch.zeros(2, 3))
    assert torch.all(high == LOG_STD_MAX) and torch.all(low == LOG_STD_MIN)


@settings(max_examples=50, deadline=None)
@given(
    mu=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
    log_std=st.lists(st.floats(-3, 1), min_size=2, max_size=2),
    noise=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
)
def test_log_prob_matches_change_of_variables(mu, log_std, noise):
    mu_t, ls_t, eps = (torch.tensor([v], dtype=torch.float64) for v in (mu, log_std, noise))
    action, log_prob = squash_sample(mu_t, ls_t, eps)
    u = mu_t + ls_t.exp() * eps
    normal = torch.distributions.Normal(mu_t, ls_t.exp())
    naive = (normal.log_prob(u) - torch.log1p(-(torch.tanh(u) ** 2))).sum(-1)
    torch.testing.assert_close(log_prob, naive, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(action, torch.tanh(u))


def test_log_prob_hand_value_at_the_mean():
    # u = 0: log N(0; 0, 1) per dim = -0.5 log(2 pi); the tanh correction is log(1 - 0) = 0
    _, log_prob = squash_sample(torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2))
    assert log_prob.item() == pytest.approx(-math.log(2 * math.pi), abs=1e-6)


def test_deterministic_action_is_tanh_mu_and_generator_reproduces_noise():
    torch.manual_seed(1)
    actor = TanhGaussianActor(4, 2, (8,))
    obs = torch.randn(5, 4)
    mu, _ = actor.distribution_params(obs)
    det, _ = actor(obs, deterministic=True)
    torch.testing.assert_close(det, torch.tanh(mu))
    a1, _ = actor(obs, generator=torch.Generator().manual_seed(3))
    a2, _ = actor(obs, generator=torch.Generator().manual_seed(3))
    a3, _ = actor(obs, generator=torch.Generator().manual_seed(4))
    assert torch.equal(a1, a2) and not torch.equal(a1, a3)


def _weights_from(actor: TanhGaussianActor, version: int) -> PolicyWeights:
    return PolicyWeights(version, {k: v.detach().numpy().copy() for k, v in actor.state_dict().items()})


def test_inference_policy_matches_actor_and_is_seeded():
    torch.manual_seed(2)
    actor = TanhGaussianActor(6, 2, (16, 16))
    policy = InferencePolicy(6, 2, (16, 16))
    assert policy.version == -1
    policy.set_weights(_weights_from(actor, 7))
    assert policy.version == 7
    obs = np.random.default_rng(0).standard_normal((9, 6)).astype(np.float32)
    det = policy.act(obs, deterministic=True)
    expected = actor(torch.from_numpy(obs), deterministic=True)[0].detach().numpy()
    np.testing.assert_allclose(det, expected, rtol=1e-6, atol=1e-6)
    assert det.dtype == np.float32 and det.shape == (9, 2)

    s1 = policy.act(obs, rng=np.random.default_rng(5))
    s2 = policy.act(obs, rng=np.random.default_rng(5))
    s3 = policy.act(obs, rng=np.random.default_rng(6))
    np.testing.assert_array_equal(s1, s2)
    assert not np.array_equal(s1, s3) and np.abs(s1).max() <= 1.0
    # rng=None uses the policy's own seeded generator
    p1, p2 = InferencePolicy(6, 2, (16, 16), seed=9), InferencePolicy(6, 2, (16, 16), seed=9)
    p1.set_weights(_weights_from(actor, 0))
    p2.set_weights(_weights_from(actor, 0))
    np.testing.assert_array_equal(p1.act(obs), p2.act(obs))


def test_inference_policy_rejects_wrong_shapes():
    policy = InferencePolicy(6, 2, (16,))
    with pytest.raises(ValueError, match=r"\(B, 6\)"):
        policy.act(np.zeros((3, 5), np.float32), deterministic=True)
    with pytest.raises(RuntimeError):
        policy.set_weights(_weights_from(TanhGaussianActor(6, 2, (8,)), 0))
