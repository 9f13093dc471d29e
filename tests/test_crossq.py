"""CrossQ (``sac.crossq``, issue 26 item 3): batch renormalisation, the joint critic pass without
target networks, the paper's optimiser settings, the statistics travelling with the weights, and a
"learns a trivial task" case."""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np
import pytest
import torch
from test_learner import REACH_CFG, _train_reach, one_torch_thread  # noqa: F401 (autouse)

from rvop_dist.config import SACConfig, UserError, load_config
from rvop_dist.sac import losses
from rvop_dist.sac.learner import SACLearner
from rvop_dist.sac.networks import (
    BRN_EPS,
    BatchRenorm,
    TanhGaussianActor,
    fold_batch_renorm,
    has_batch_renorm,
    renorm_limits,
)
from rvop_dist.sac.policy import InferencePolicy

from conftest import random_batch


def crossq_cfg(**kw) -> SACConfig:
    return SACConfig(preset="custom", hidden_sizes=(32, 32), crossq=True, **kw)


# ------------------------------------------------------------------ the BatchRenorm layer


def test_renorm_limits_follow_ioffes_schedule():
    def limits(step: int) -> tuple[float, float]:
        r_max, d_max = renorm_limits(step)
        return float(r_max), float(d_max)

    assert limits(0) == (1.0, 0.0)  # plain batch norm first
    assert limits(5_000) == (1.0, 0.0)
    r, d = limits(15_000)  # 10k of the 35k (r) and 20k (d) ramps
    assert r == pytest.approx(1.0 + 2.0 * 10 / 35) and d == pytest.approx(5.0 * 10 / 20)
    assert limits(25_000)[1] == 5.0 and limits(40_000) == (3.0, 5.0)
    assert limits(10**7) == (3.0, 5.0)


def test_batch_renorm_step_by_hand():
    """One train-mode step on 4 rows x 3 features, running statistics chosen so that r clips at
    r_max in feature 0 and at 1 / r_max in feature 1, d clips at d_max in feature 2; all numbers
    derived below in float64 numpy from the formulas of Ioffe 2017, Algorithm 1."""
    x = np.array([[1.0, 0.1, 10.0], [3.0, 0.3, 12.0], [5.0, 0.2, 11.0], [7.0, 0.4, 13.0]])
    mean0, var0 = np.array([4.0, 0.0, 1.0]), np.array([0.1, 4.0, 1.0])
    weight, bias = np.array([2.0, 0.5, -1.0]), np.array([0.1, -0.2, 0.3])
    layer = BatchRenorm(3, momentum=0.25).double()
    with torch.no_grad():
        layer.running_mean.copy_(torch.tensor(mean0))
        layer.running_var.copy_(torch.tensor(var0))
        layer.weight.copy_(torch.tensor(weight))
        layer.bias.copy_(torch.tensor(bias))
        layer.steps.fill_(40_000)  # r_max 3, d_max 5
    layer.train()
    y = layer(torch.tensor(x)).detach().numpy()

    # by hand: batch mean (4, 0.25, 11.5), biased variance (5, 0.0125, 1.25)
    m_b, v_b = np.array([4.0, 0.25, 11.5]), np.array([5.0, 0.0125, 1.25])
    np.testing.assert_allclose(x.mean(0), m_b)
    np.testing.assert_allclose(x.var(0), v_b)
    s_b, s = np.sqrt(v_b + BRN_EPS), np.sqrt(var0 + BRN_EPS)
    r_raw, d_raw = s_b / s, (m_b - mean0) / s
    assert r_raw[0] > 3 and r_raw[1] < 1 / 3 and d_raw[2] > 5  # each clip is exercised
    r = np.array([3.0, 1 / 3, r_raw[2]])
    d = np.array([d_raw[0], d_raw[1], 5.0])
    assert d[0] == 0.0 and 0 < d[1] < 5 and 1 / 3 < r[2] < 3
    expected = weight * ((x - m_b) / s_b * r + d) + bias
    np.testing.assert_allclose(y, expected, rtol=1e-12)
    np.testing.assert_allclose(y[0], [0.1 + 2 * (-3 / np.sqrt(5.001) * 3), *expected[0, 1:]], rtol=1e-12)

    # running statistics moved a quarter of the way to the batch's (biased) ones; one step counted
    np.testing.assert_allclose(layer.running_mean.numpy(), mean0 + 0.25 * (m_b - mean0), rtol=1e-12)
    np.testing.assert_allclose(layer.running_var.numpy(), var0 + 0.25 * (v_b - var0), rtol=1e-12)
    assert int(layer.steps) == 40_001

    # eval mode: the affine map with the updated running statistics; nothing moves
    layer.eval()
    mean1, var1 = mean0 + 0.25 * (m_b - mean0), var0 + 0.25 * (v_b - var0)
    z = layer(torch.tensor(x)).detach().numpy()
    np.testing.assert_allclose(z, weight * (x - mean1) / np.sqrt(var1 + BRN_EPS) + bias, rtol=1e-12)
    np.testing.assert_allclose(layer.running_mean.numpy(), mean1, rtol=0)
    assert int(layer.steps) == 40_001


def test_batch_renorm_is_batch_norm_before_the_relaxation_and_r_d_carry_no_gradient():
    x = torch.randn(16, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 3 + 1
    layer = BatchRenorm(5).double().train()
    with torch.no_grad():
        layer.running_mean.fill_(7.0)  # far off: with r_max 1, d_max 0 it must not matter
    y = layer(x.requires_grad_(True))
    plain = torch.nn.functional.batch_norm(
        x, None, None, training=True, eps=BRN_EPS, weight=layer.weight, bias=layer.bias
    )
    torch.testing.assert_close(y, plain)
    # with r, d constants the gradient is plain batch norm's too (it is when r = 1, d = 0)
    (g,) = torch.autograd.grad((y * torch.arange(5.0, dtype=torch.float64)).sum(), x)
    (g_plain,) = torch.autograd.grad((plain * torch.arange(5.0, dtype=torch.float64)).sum(), x)
    torch.testing.assert_close(g, g_plain)


def test_fold_batch_renorm_equals_the_eval_mode_actor():
    gen = torch.Generator().manual_seed(1)
    actor = TanhGaussianActor(10, 2, (16, 16), goal_features=True, batch_renorm=True).double()
    with torch.no_grad():
        for m in actor.trunk:
            if isinstance(m, BatchRenorm):
                m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=gen))
                m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) * 3 + 0.1)
                m.weight.copy_(torch.randn(m.weight.shape, generator=gen))
                m.bias.copy_(torch.randn(m.bias.shape, generator=gen))
    actor.eval()
    folded = fold_batch_renorm(actor).double()
    assert not folded.batch_renorm and not has_batch_renorm(folded.state_dict())
    obs = torch.randn(20, 10, dtype=torch.float64, generator=gen)
    for a, b in zip(actor.distribution_params(obs), folded.distribution_params(obs), strict=True):
        torch.testing.assert_close(a, b)


# ------------------------------------------------------------------ config


def test_config_crossq_settings_and_checks():
    cfg = load_config([], ["sac.crossq=true"]).sac
    assert cfg.crossq and cfg.actor_delay == 3 and cfg.crossq_lr == 1e-3 and cfg.crossq_adam_beta1 == 0.5
    assert load_config([], ["sac.policy_delay=2"]).sac.actor_delay == 2
    for bad in ("sac.critic_ensemble=true", "sac.critic_layer_norm=true", "sac.policy_delay=2"):
        with pytest.raises(UserError, match=bad.split("=")[0]):
            load_config([], ["sac.crossq=true", bad])


# ------------------------------------------------------------------ the learner


def test_learner_has_no_targets_and_the_papers_adam():
    learner = SACLearner(crossq_cfg(), obs_dim=6, act_dim=2)
    assert learner.critic_target is None and "critic_target" not in learner.state_dict()
    assert not learner.actor.training and not learner.critic.training  # eval outside the passes
    for opt in (learner.actor_opt, learner.critic_opt):
        assert opt.param_groups[0]["lr"] == 1e-3 and opt.param_groups[0]["betas"] == (0.5, 0.999)
    assert learner.alpha_opt.param_groups[0]["lr"] == 1e-3
    assert learner.alpha_opt.param_groups[0]["betas"] == (0.9, 0.999)


def test_joint_pass_sees_both_halves_and_the_target_half_is_detached(monkeypatch):
    """The critics' BatchRenorm layers see 2B rows in one train-mode pass; the target built from
    the (s', a') half has no graph, so the critic loss's gradient is that of a constant target."""
    learner = SACLearner(crossq_cfg(), obs_dim=6, act_dim=2, seed=0)
    seen: list[tuple[int, bool]] = []
    first = learner.critic.q1.trunk[0]
    first.register_forward_hook(lambda m, inp, out: seen.append((len(inp[0]), m.training)))
    targets = []
    real = losses.critic_target

    def spy(*args, **kw):
        for value in args[:5]:
            assert isinstance(value, torch.Tensor) and not value.requires_grad
        targets.append(real(*args, **kw))
        return targets[-1]

    monkeypatch.setattr(losses, "critic_target", spy)
    batch = random_batch(8, 6)
    t = learner._to_tensors(batch)
    loss, q1 = learner._critic_loss(t, learner.log_alpha.detach().exp())
    assert seen == [(16, True)] and not learner.critic.training
    assert targets[0].grad_fn is None and q1.shape == (8,)
    assert int(first.steps) == 1  # the running statistics moved once, in the joint pass

    assert loss.requires_grad and all(p.grad is None for p in learner.critic.parameters())


def test_target_half_gets_no_gradient(monkeypatch):
    """Back-propagating the critic loss reaches the critics only through the (s, a) half."""
    learner = SACLearner(crossq_cfg(), obs_dim=6, act_dim=2, seed=0)
    batch = random_batch(8, 6)
    t = learner._to_tensors(batch)
    t["next_obs"].requires_grad_(True)
    t["obs"].requires_grad_(True)
    loss, _ = learner._critic_loss(t, learner.log_alpha.detach().exp())
    g_obs, g_next = torch.autograd.grad(loss, [t["obs"], t["next_obs"]], allow_unused=True)
    # the next observations reach the loss only through the batch statistics of the joint pass
    # (the (s, a) half is normalised with statistics of both halves): through the target, nothing.
    assert g_obs is not None and float(g_obs.abs().sum()) > 0
    # the (s', a') outputs themselves are cut: without the statistics path (the critics left in
    # eval mode, running statistics) nothing of s' reaches the loss
    monkeypatch.setattr(learner, "_train_mode", lambda module: contextlib.nullcontext())
    loss_eval, _ = learner._critic_loss(t, learner.log_alpha.detach().exp())
    (g_next_eval,) = torch.autograd.grad(loss_eval, [t["next_obs"]], allow_unused=True)
    assert g_next_eval is None or not g_next_eval.any()
    # with the joint train-mode pass s' shapes the batch statistics
    assert g_next is not None and g_next.any()


def test_update_steps_actor_every_third_and_statistics_travel_with_the_weights():
    learner = SACLearner(crossq_cfg(goal_features=True), obs_dim=6, act_dim=2, seed=0)
    actor_before = [p.detach().clone() for p in learner.actor.parameters()]
    for k in range(3):
        learner.update(random_batch(32, 6, seed=k))
        moved = any(
            not torch.equal(a, p) for a, p in zip(actor_before, learner.actor.parameters(), strict=True)
        )
        assert moved is (k == 2)  # policy delay 3: the actor's first step is the third update
    assert int(learner.critic.q1.trunk[0].steps) == 3 and int(learner.actor.trunk[0].steps) == 1
    weights = learner.get_weights()
    assert has_batch_renorm(weights.actor_state)
    assert not np.allclose(weights.actor_state["trunk.0.running_mean"], 0.0)
    policy = InferencePolicy(6, 2, (32, 32))
    policy.set_weights(weights)
    assert policy.actor.batch_renorm and not policy.actor.training
    obs = np.random.default_rng(0).standard_normal((5, 6)).astype(np.float32)
    with torch.no_grad():
        expected = torch.tanh(learner.actor.distribution_params(torch.from_numpy(obs))[0]).numpy()
    np.testing.assert_allclose(policy.act(obs, deterministic=True), expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(policy.act(obs, deterministic=True), policy.act(obs, deterministic=True))


def test_behaviour_cloning_pretrain_step_runs_the_crossq_passes():
    learner = SACLearner(crossq_cfg(), obs_dim=6, act_dim=2, seed=0)
    metrics = learner.pretrain_step(random_batch(16, 6))
    assert np.isfinite(metrics["losses/bc"]) and np.isfinite(metrics["losses/critic"])
    assert int(learner.actor.trunk[0].steps) == 1 and int(learner.critic.q2.trunk[0].steps) == 1
    assert not learner.actor.training and not learner.critic.training


def test_state_dict_round_trip_gives_identical_updates(tmp_path):
    a = SACLearner(crossq_cfg(), obs_dim=6, act_dim=2, seed=0)
    for k in range(4):
        a.update(random_batch(16, 6, seed=k))
    torch.save(a.state_dict(), tmp_path / "learner.pt")
    b = SACLearner(crossq_cfg(), obs_dim=6, act_dim=2, seed=5)
    b.load_state_dict(torch.load(tmp_path / "learner.pt", weights_only=True))
    for k in range(4, 7):
        ma, mb = a.update(random_batch(16, 6, seed=k)), b.update(random_batch(16, 6, seed=k))
        # the repeated actor statistics of critic-only updates are not in the state (policy_delay)
        assert {k: v for k, v in ma.items() if k in mb} == mb
    for x, y in zip(a.critic.state_dict().values(), b.critic.state_dict().values(), strict=True):
        assert torch.equal(x, y)


def test_crossq_off_is_bit_identical_to_today():
    """sac.crossq false (with the crossq_* settings changed, which it must ignore) gives exactly the
    default learner's updates: same metrics, same weights, same target critics."""
    base = SACConfig(preset="custom", hidden_sizes=(32, 32))
    other = dataclasses.replace(base, crossq_lr=0.1, crossq_adam_beta1=0.1, crossq_policy_delay=5)
    a, b = SACLearner(base, obs_dim=6, act_dim=2, seed=0), SACLearner(other, obs_dim=6, act_dim=2, seed=0)
    for k in range(3):
        assert a.update(random_batch(16, 6, seed=k)) == b.update(random_batch(16, 6, seed=k))
    for key in ("actor", "critic", "critic_target"):
        for x, y in zip(a.state_dict()[key].values(), b.state_dict()[key].values(), strict=True):
            assert torch.equal(x, y)
    assert not any(has_batch_renorm(a.state_dict()[key]) for key in ("actor", "critic"))


def test_learns_point_mass_reach():
    """The reach task of tests/test_learner.py (obs = goal offset, action = velocity, gamma 0.9)
    with CrossQ at the paper's settings (lr 1e-3, Adam beta1 0.5, policy delay 3): >= 95 % success
    within 600 critic updates (200 actor steps). alpha starts at 0.1 as in the SAC case. Seeds 0-2
    all reach 100 % (mean return 2.7-3.0, the oracle's 3.70) at 600 updates, 13-61 % at 300."""
    cfg = dataclasses.replace(REACH_CFG, crossq=True, lr=5e-4, alpha_lr=5e-4)  # lr: crossq_lr is used
    success, _, _, version = _train_reach(updates=600, cfg=cfg)
    assert success >= 0.95, f"success {success:.2f}"
    assert version == 600
