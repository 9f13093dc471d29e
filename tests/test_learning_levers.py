"""The learning-speed levers of issue 10 (SACConfig): critic LayerNorm, running observation
normalisation, goal features and reward scale. Each defaults to off and changes the networks or
the update in the documented way; their effect on learning is measured in tools/bench_learning.py."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from rvop_dist.config import SACConfig
from rvop_dist.sac import losses
from rvop_dist.sac.learner import SACLearner
from rvop_dist.sac.networks import ObsNormalizer, network_input
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.types import Batch

OBS, ACT = 6, 2
TINY = SACConfig(preset="custom", hidden_sizes=(16, 16), batch_size=64)


@pytest.fixture(autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def batch(n: int = 64, seed: int = 0, mean: float = 0.0, std: float = 1.0) -> Batch:
    rng = np.random.default_rng(seed)
    obs = (mean + std * rng.standard_normal((n, OBS))).astype(np.float32)
    return Batch(
        obs=obs,
        action=rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        reward=np.ones(n, np.float32),
        next_obs=obs.copy(),
        done=np.zeros(n, np.float32),
        policy_version=np.zeros(n, np.int64),
    )


def layer_norms(module: nn.Module) -> int:
    return sum(isinstance(m, nn.LayerNorm) for m in module.modules())


def test_defaults_change_nothing():
    learner = SACLearner(TINY, obs_dim=OBS, act_dim=ACT)
    assert layer_norms(learner.critic) == 0 and not learner.actor.goal_features
    learner.update(batch())
    obs = torch.randn(5, OBS)
    assert not bool(learner.actor.normalizer.active)
    assert torch.equal(learner.actor.normalizer(obs), obs)  # identity: the raw observation


def test_critic_layer_norm_only_in_the_critics():
    learner = SACLearner(dataclasses.replace(TINY, critic_layer_norm=True), obs_dim=OBS, act_dim=ACT)
    assert (
        layer_norms(learner.critic) == 4 and layer_norms(learner.critic_target) == 4
    )  # 2 layers x 2 critics
    assert layer_norms(learner.actor) == 0
    metrics = learner.update(batch())
    assert np.isfinite(metrics["losses/critic"])


def test_running_obs_norm_tracks_the_data_and_travels_with_weights_and_state():
    cfg = dataclasses.replace(TINY, obs_norm="running")
    learner = SACLearner(cfg, obs_dim=OBS, act_dim=ACT)
    for i in range(20):
        learner.update(batch(seed=i, mean=3.0, std=2.0))
    for module in (learner.actor, learner.critic, learner.critic_target):
        np.testing.assert_allclose(module.normalizer.shift.numpy(), 3.0, atol=0.2)
        np.testing.assert_allclose(module.normalizer.scale.numpy(), 0.5, atol=0.05)

    obs = batch(seed=99, mean=3.0, std=2.0).obs
    policy = InferencePolicy(OBS, ACT, TINY.hidden_sizes)
    policy.set_weights(learner.get_weights())  # rollout workers and eval get the same normalisation
    expected = learner.actor(torch.from_numpy(obs), deterministic=True)[0].detach().numpy()
    np.testing.assert_allclose(policy.act(obs, deterministic=True), expected, atol=1e-6)

    restored = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=5)
    restored.load_state_dict(learner.state_dict())
    assert float(restored.obs_count) == float(learner.obs_count) == 20 * 64
    np.testing.assert_allclose(restored.obs_mean.numpy(), learner.obs_mean.numpy())


def test_normalizer_floors_tiny_variance_and_clips():
    norm = ObsNormalizer(2)
    norm.set(torch.zeros(2), torch.tensor([1.0, 1e6]))
    out = norm(torch.tensor([[1.0, 1.0]]))
    assert out[0, 0] == 1.0 and out[0, 1] == 10.0  # clipped at OBS_CLIP


def test_goal_features_are_scale_free_and_inference_reads_them_from_the_weights():
    obs = torch.zeros(2, OBS)
    obs[0, :2] = torch.tensor([0.01, 0.01])  # 1.4 cm from the goal
    obs[1, :2] = torch.tensor([3.0, 3.0])
    x = network_input(obs, ObsNormalizer(OBS), goal_features=True)
    assert x.shape == (2, OBS + 3)
    torch.testing.assert_close(x[0, OBS : OBS + 2], x[1, OBS : OBS + 2])  # same direction at any distance
    assert x[0, -1] < 0.05 and x[1, -1] > 0.99

    learner = SACLearner(dataclasses.replace(TINY, goal_features=True), obs_dim=OBS, act_dim=ACT)
    learner.update(batch())
    policy = InferencePolicy(OBS, ACT, TINY.hidden_sizes)  # built without knowing the option
    policy.set_weights(learner.get_weights())
    obs_np = batch(seed=3).obs
    expected = learner.actor(torch.from_numpy(obs_np), deterministic=True)[0].detach().numpy()
    np.testing.assert_allclose(policy.act(obs_np, deterministic=True), expected, atol=1e-6)


def test_reward_scale_multiplies_the_reward_in_the_target(monkeypatch):
    seen = []
    original = losses.critic_target

    def spy(reward, *args, **kwargs):
        seen.append(reward.clone())
        return original(reward, *args, **kwargs)

    monkeypatch.setattr(losses, "critic_target", spy)
    SACLearner(dataclasses.replace(TINY, reward_scale=0.1), obs_dim=OBS, act_dim=ACT).update(batch())
    torch.testing.assert_close(seen[0], torch.full((64,), 0.1))
