"""The update's speed paths (issue 26): sac.policy_delay against the undelayed update, and the
twin critics evaluated together (one batched product per layer, the observation's share of the
first layer reused) against each head alone."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from test_learner import one_torch_thread  # noqa: F401  (autouse: tiny networks, one thread)

from rvop_dist.config import SACConfig
from rvop_dist.sac.learner import SACLearner
from rvop_dist.sac.networks import network_input
from rvop_dist.types import ACTION_DIM

from conftest import random_batch

OBS, ACT = 6, ACTION_DIM
# grad clip on, so the grad-norm metrics and clipping are part of every comparison
TINY = SACConfig(preset="custom", hidden_sizes=(32, 32), batch_size=64, grad_clip=10.0)


def tensors(learner: SACLearner) -> list[torch.Tensor]:
    """Every parameter and buffer of the three networks, log alpha and the Adam moments."""
    out = [t for m in (learner.actor, learner.critic, learner.critic_target) for t in m.state_dict().values()]
    out.append(learner.log_alpha.detach())
    for opt in (learner.actor_opt, learner.critic_opt, learner.alpha_opt):
        for state in opt.state_dict()["state"].values():
            out += [state["exp_avg"], state["exp_avg_sq"], torch.as_tensor(state["step"])]
    return out


def run(cfg: SACConfig, updates: int, seed: int = 0) -> tuple[SACLearner, list[dict[str, float]]]:
    learner = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=seed)
    return learner, [learner.update(random_batch(64, OBS, seed=i)) for i in range(updates)]


def assert_same_to_rounding(mine: SACLearner, mine_metrics: list, ref: SACLearner, ref_metrics: list) -> None:
    """Every update's metrics and every final tensor equal to rounding (not bit for bit)."""
    for got, want in zip(mine_metrics, ref_metrics, strict=True):
        assert got.keys() == want.keys()
        for key in want:
            assert got[key] == pytest.approx(want[key], rel=1e-5, abs=1e-6), key
    for a, b in zip(tensors(mine), tensors(ref), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("extra", [{}, {"obs_norm": "running", "critic_layer_norm": True}])
def test_policy_delay_1_is_bit_identical_to_the_default_update(extra):
    assert TINY.policy_delay == 1  # the default
    today, today_metrics = run(dataclasses.replace(TINY, **extra), 6)
    delayed, delayed_metrics = run(dataclasses.replace(TINY, policy_delay=1, **extra), 6)
    assert delayed_metrics == today_metrics  # floats compared exactly
    assert all(torch.equal(a, b) for a, b in zip(tensors(delayed), tensors(today), strict=True))


def test_policy_delay_2_steps_the_actor_and_alpha_on_even_updates_only():
    cfg = dataclasses.replace(TINY, policy_delay=2)
    learner = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=0)
    reference = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=0)  # k = 1, same init

    def actor_state() -> list[torch.Tensor]:
        return [p.detach().clone() for p in learner.actor.parameters()] + [learner.log_alpha.detach().clone()]

    before = actor_state()
    first = learner.update(random_batch(64, OBS, seed=0))  # update 1 (odd): critics only
    reference.update(random_batch(64, OBS, seed=0))
    assert all(torch.equal(a, b) for a, b in zip(actor_state(), before, strict=True))
    assert not learner.actor_opt.state and not learner.alpha_opt.state  # no Adam step taken
    assert "losses/actor" not in first and "grad_norm/actor" not in first and "losses/critic" in first
    # the critic step does not depend on the actor step (both use the pre-update critics), and the
    # target noise is drawn first, so the critics match the k = 1 learner's after one update
    for mine, ref in ((learner.critic, reference.critic), (learner.critic_target, reference.critic_target)):
        assert all(torch.equal(a, b) for a, b in zip(mine.parameters(), ref.parameters(), strict=True))

    second = learner.update(random_batch(64, OBS, seed=1))  # update 2 (even): actor and alpha too
    after_second = actor_state()
    assert all(not torch.equal(a, b) for a, b in zip(after_second, before, strict=True))
    third = learner.update(random_batch(64, OBS, seed=2))  # update 3: actor unchanged again
    assert all(torch.equal(a, b) for a, b in zip(actor_state(), after_second, strict=True))
    # critic-only updates repeat the last actor step's statistics (the loop averages per update)
    for key in ("losses/actor", "losses/alpha", "entropy", "grad_norm/actor"):
        assert third[key] == second[key]
    assert third["losses/critic"] != second["losses/critic"]
    assert learner.version == 3 and learner.actor_opt.state_dict()["state"][0]["step"] == 1


def test_policy_delay_schedule_survives_a_state_round_trip():
    cfg = dataclasses.replace(TINY, policy_delay=3)
    learner, _ = run(cfg, 4)
    restored = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=9)
    restored.load_state_dict(copy.deepcopy(learner.state_dict()))  # state_dict() holds live tensors
    for i in range(4, 8):
        learner.update(random_batch(64, OBS, seed=i))
        restored.update(random_batch(64, OBS, seed=i))
    assert all(torch.equal(a, b) for a, b in zip(tensors(restored), tensors(learner), strict=True))


@pytest.mark.parametrize(
    "extra", [{}, {"critic_layer_norm": True, "goal_features": True, "obs_norm": "running"}]
)
def test_both_critics_together_match_each_head_alone_to_rounding(extra):
    learner, _ = run(dataclasses.replace(TINY, **extra), 4)  # trained: the normaliser is set too
    critic = learner.critic
    obs, action = torch.randn(64, OBS), torch.rand(64, ACT) * 2 - 1
    x = network_input(obs, critic.normalizer, critic.goal_features)
    heads = critic.q1(x, action), critic.q2(x, action)
    # Not bit-identical: one bmm per layer rounds differently from two mm (measured ~6e-8 in q).
    for together in (critic(obs, action), critic.from_obs_features(critic.obs_features(obs), action)):
        for a, b in zip(together, heads, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)


def test_the_critics_are_saved_per_head():
    learner, _ = run(TINY, 2)
    head = {k: v.shape for k, v in learner.critic.q1.state_dict().items()}
    for key in ("critic", "critic_target"):
        saved = learner.state_dict()[key]
        for name in ("q1", "q2"):
            assert {
                k.removeprefix(f"{name}."): v.shape for k, v in saved.items() if k.startswith(f"{name}.")
            } == head
