"""SACLearner: metrics, versions, weights, state round trip, non-finite handling, LR schedule,
and a "learns a trivial task" check with no simulator."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import torch

from rvop_dist.config import SACConfig
from rvop_dist.sac import losses
from rvop_dist.sac.learner import NonFiniteLossError, SACLearner, lr_factor
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.types import ACTION_DIM, Batch

from conftest import random_batch

OBS, ACT = 6, ACTION_DIM
TINY = SACConfig(preset="custom", hidden_sizes=(32, 32), batch_size=64)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tiny networks gain nothing from threads, and a 2-thread pool stalls on a busy 2-core machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def params(learner: SACLearner) -> list[torch.Tensor]:
    modules = (learner.actor, learner.critic, learner.critic_target)
    tensors = [p for m in modules for p in m.parameters()] + [learner.log_alpha]
    return [p.detach().clone() for p in tensors]


def test_update_metrics_version_and_targets_move_slowly():
    learner = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=0)
    target_before = [p.clone() for p in learner.critic_target.parameters()]
    # two shards, concatenated
    metrics = learner.update(random_batch(32, OBS, seed=1), random_batch(32, OBS, seed=2))
    expected = {"losses/critic", "losses/actor", "losses/alpha", "alpha", "entropy", "q/mean"}
    expected.add("skipped_nonfinite")
    assert expected <= set(metrics)
    assert all(isinstance(v, float) and np.isfinite(v) for v in metrics.values())
    assert learner.version == 1 and metrics["skipped_nonfinite"] == 0.0
    assert metrics["alpha"] == pytest.approx(learner.alpha)
    # Polyak with tau = 0.005: targets moved, but only by tau of the online change
    online_params = learner.critic.parameters()
    target_params = list(learner.critic_target.parameters())
    for tgt, old, online in zip(target_params, target_before, online_params, strict=True):
        torch.testing.assert_close(tgt, 0.995 * old + 0.005 * online)
    assert any(not torch.equal(t, o) for t, o in zip(target_params, target_before, strict=True))


def test_each_optimiser_moves_its_own_parameters():
    learner = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=0)
    actor0 = [p.clone() for p in learner.actor.parameters()]
    critic0 = [p.clone() for p in learner.critic.parameters()]
    alpha0 = learner.alpha
    learner.update(random_batch(64, OBS))
    assert all(not torch.equal(a, b) for a, b in zip(learner.actor.parameters(), actor0, strict=True))
    assert all(not torch.equal(a, b) for a, b in zip(learner.critic.parameters(), critic0, strict=True))
    assert learner.alpha != alpha0
    # Adam's first step has size ~lr; entropy starts above the target, so log alpha goes down
    assert learner.alpha == pytest.approx(np.exp(-TINY.alpha_lr), rel=1e-3)


def test_actor_loss_does_not_leak_into_critic_or_alpha_updates(monkeypatch):
    reference = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=0)
    reference.update(random_batch(64, OBS))
    original = losses.actor_loss
    monkeypatch.setattr(losses, "actor_loss", lambda *args: 1e3 * original(*args))
    scaled = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=0)
    scaled.update(random_batch(64, OBS))
    scaled_critic, reference_critic = scaled.critic.parameters(), reference.critic.parameters()
    assert all(torch.equal(a, b) for a, b in zip(scaled_critic, reference_critic, strict=True))
    assert scaled.alpha == reference.alpha
    # the actor did see the scaled loss (Adam is scale-invariant only up to its epsilon)
    scaled_actor, reference_actor = scaled.actor.parameters(), reference.actor.parameters()
    assert any(not torch.equal(a, b) for a, b in zip(scaled_actor, reference_actor, strict=True))


def test_get_weights_is_numpy_and_loads_into_inference_policy():
    learner = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=0)
    learner.update(random_batch(64, OBS))
    weights = learner.get_weights()
    assert weights.version == 1
    assert all(isinstance(v, np.ndarray) for v in weights.actor_state.values())
    policy = InferencePolicy(OBS, ACT, TINY.network_sizes)
    for value in weights.actor_state.values():
        value.flags.writeable = False  # as Ray hands weights over: loads without a torch warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy.set_weights(weights)
    obs = random_batch(64, OBS).obs
    expected = learner.actor(torch.from_numpy(obs), deterministic=True)[0].detach().numpy()
    np.testing.assert_allclose(policy.act(obs, deterministic=True), expected, rtol=1e-6, atol=1e-6)
    frozen = obs.copy()
    frozen.flags.writeable = False  # as Ray hands arrays over: same actions, no torch warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(
            policy.act(frozen, deterministic=True), policy.act(obs, deterministic=True)
        )
    first = next(iter(weights.actor_state.values()))
    first.flags.writeable = True
    first[:] = 0  # a copy: learner unaffected
    assert learner.get_weights().version == 1 and any(
        np.abs(v).sum() > 0 for v in learner.get_weights().actor_state.values()
    )


def test_same_seed_same_updates_and_global_rng_untouched():
    state = torch.random.get_rng_state()
    a = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=3)
    b = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=3)
    assert torch.equal(torch.random.get_rng_state(), state)
    for i in range(3):
        assert a.update(random_batch(64, OBS, seed=i)) == b.update(random_batch(64, OBS, seed=i))
    c = SACLearner(TINY, obs_dim=OBS, act_dim=ACT, seed=4)
    assert c.update(random_batch(64, OBS, seed=0)) != SACLearner(
        TINY, obs_dim=OBS, act_dim=ACT, seed=3
    ).update(random_batch(64, OBS, seed=0))


def test_state_dict_round_trip_gives_identical_updates(tmp_path):
    cfg = dataclasses.replace(TINY, lr_schedule="linear", grad_clip=1.0)
    learner = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=0, total_updates=50)
    for i in range(4):
        learner.update(random_batch(64, OBS, seed=i))
    path = tmp_path / "learner.pt"
    torch.save(learner.state_dict(), path)
    restored = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=123, total_updates=50)
    restored.load_state_dict(torch.load(path, weights_only=True))
    assert restored.version == learner.version == 4
    for i in range(4, 8):
        assert restored.update(random_batch(64, OBS, seed=i)) == learner.update(random_batch(64, OBS, seed=i))
    assert all(torch.equal(x, y) for x, y in zip(params(restored), params(learner), strict=True))


def test_load_state_dict_rejects_other_network_sizes():
    state = SACLearner(TINY, obs_dim=OBS, act_dim=ACT).state_dict()
    other = SACLearner(dataclasses.replace(TINY, hidden_sizes=(16,)), obs_dim=OBS, act_dim=ACT)
    with pytest.raises(ValueError, match="hidden"):
        other.load_state_dict(state)


def test_nonfinite_loss_skips_update_counts_and_finally_raises():
    cfg = dataclasses.replace(TINY, max_nonfinite_in_a_row=3)
    learner = SACLearner(cfg, obs_dim=OBS, act_dim=ACT, seed=0)
    learner.update(random_batch(64, OBS))
    before = params(learner)
    bad = random_batch(64, OBS)
    bad.reward[5] = np.nan
    for expected_in_a_row in (1, 2):
        metrics = learner.update(bad)
        assert metrics["skipped_nonfinite"] == expected_in_a_row
        assert "losses/critic" not in metrics and all(np.isfinite(v) for v in metrics.values())
        assert learner.nonfinite_in_a_row == expected_in_a_row
    assert learner.version == 1
    assert all(torch.equal(x, y) for x, y in zip(params(learner), before, strict=True))  # no parameter change
    learner.update(random_batch(64, OBS, seed=9))  # a good update resets the streak, not the total
    assert learner.nonfinite_in_a_row == 0 and learner.nonfinite_skipped == 2
    inf_obs = random_batch(64, OBS)
    inf_obs.obs[0, 0] = np.inf
    learner.update(inf_obs)
    learner.update(inf_obs)
    with pytest.raises(NonFiniteLossError, match="3 SAC updates in a row"):
        learner.update(inf_obs)
    assert learner.nonfinite_skipped == 5


def test_linear_lr_schedule():
    assert lr_factor("constant", 0.1, 0.01) == 1.0
    assert lr_factor("linear", 0.0, 0.01) == 1.0
    assert lr_factor("linear", 0.5, 0.01) == pytest.approx(0.505)
    assert lr_factor("linear", 5.0, 0.01) == pytest.approx(0.01)
    linear = dataclasses.replace(TINY, lr_schedule="linear")
    with pytest.raises(ValueError, match="total_updates"):
        SACLearner(linear, obs_dim=OBS, act_dim=ACT).update(random_batch(64, OBS))
    by_progress = SACLearner(linear, obs_dim=OBS, act_dim=ACT)
    by_progress.progress = 0.25  # the training loop's way: the share of the run's env steps done
    assert by_progress.update(random_batch(64, OBS))["lr_factor"] == pytest.approx(1 - 0.99 * 0.25)
    learner = SACLearner(linear, obs_dim=OBS, act_dim=ACT, total_updates=4)
    for _ in range(3):
        metrics = learner.update(random_batch(64, OBS))
    assert metrics["lr_factor"] == pytest.approx(1 - 0.99 * 2 / 4)
    assert learner.actor_opt.param_groups[0]["lr"] == pytest.approx(TINY.lr * metrics["lr_factor"])
    assert learner.alpha_opt.param_groups[0]["lr"] == pytest.approx(TINY.alpha_lr * metrics["lr_factor"])


def test_grad_clip_bounds_the_step():
    batch = random_batch(64, OBS)
    batch.reward *= 1e4  # huge critic gradient
    clipped = SACLearner(dataclasses.replace(TINY, grad_clip=0.5), obs_dim=OBS, act_dim=ACT, seed=0)
    metrics = clipped.update(batch)
    assert metrics["grad_norm/critic"] > 0.5  # reported before clipping
    grads = [p.grad for p in clipped.critic.parameters()]
    total = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    assert total.item() == pytest.approx(0.5, rel=1e-4)


# ----------------------------------------------------------------------------- learns a toy task

STEP, HORIZON, REACH, BONUS = 0.25, 12, 0.1, 5.0


def reach_reset(rng: np.random.Generator, n: int) -> np.ndarray:
    """Goal offsets (goal - position), (n, 2), 0.3-1.5 m away in a random direction."""
    angle, dist = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.3, 1.5, n)
    return np.stack([dist * np.cos(angle), dist * np.sin(angle)], axis=1).astype(np.float32)


def reach_step(offset: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point mass moves STEP * action; reward = -distance after the step, +BONUS on reaching."""
    nxt = offset - STEP * action
    dist = np.linalg.norm(nxt, axis=1)
    done = dist < REACH
    return nxt.astype(np.float32), (-dist + BONUS * done).astype(np.float32), done


def reach_evaluate(act, n: int = 256) -> tuple[float, float]:
    """Success rate and mean return of ``act(offset) -> action`` over n episodes (fixed seed)."""
    offset = reach_reset(np.random.default_rng(123), n)
    alive, ret = np.ones(n, bool), np.zeros(n)
    for _ in range(HORIZON):
        nxt, reward, done = reach_step(offset, act(offset))
        ret += reward * alive
        alive &= ~done
        offset = np.where(done[:, None], offset, nxt)
    return float(1 - alive.mean()), float(ret.mean())


def test_learns_point_mass_reach():
    """ReplayBuffer + SACLearner + InferencePolicy solve a 2-D reach task within 400 updates.

    obs = goal offset, action = velocity, gamma 0.9, episodes of 12 steps. Random actions reach
    the goal about 1% of the time (return about -11); the greedy oracle always does (return 3.70).
    Threshold: >= 95% success and a mean return within 0.5 of the oracle's after 400 updates
    (seeds 0-4 all reach 100% and 3.55-3.58 already after 300; about 5 s on one core). The budget
    is counted in updates, not seconds, so a loaded machine cannot fail it.
    """
    success, mean_return, oracle_return, version = _train_reach(updates=400)  # one thread (fixture)
    assert success >= 0.95, f"success {success:.2f}"
    assert mean_return >= oracle_return - 0.5, f"return {mean_return:.2f} vs oracle {oracle_return:.2f}"
    assert version == 400  # evaluated with the weights of exactly the 400th update


REACH_CFG = SACConfig(
    preset="custom",
    hidden_sizes=(64, 64),
    lr=3e-3,
    alpha_lr=3e-3,
    gamma=0.9,
    batch_size=256,
    initial_alpha=0.1,
)


def _train_reach(updates: int, seed: int = 0, cfg: SACConfig = REACH_CFG) -> tuple[float, float, float, int]:
    """(success, mean return, oracle return, version of the evaluated policy)."""
    learner = SACLearner(cfg, obs_dim=2, act_dim=2, seed=seed)
    policy = InferencePolicy(2, 2, cfg.network_sizes)
    policy.set_weights(learner.get_weights())
    replay = ReplayBuffer(20_000, 2, 2, seed=seed)
    rng = np.random.default_rng(seed)
    n_envs, warmup = 16, 50
    offset, age = reach_reset(rng, n_envs), np.zeros(n_envs, int)
    for step in range(warmup + updates):
        if step < warmup:
            action = rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32)
        else:
            action = policy.act(offset, rng=rng)
        nxt, reward, done = reach_step(offset, action)
        version = np.full(n_envs, policy.version)
        replay.add(Batch(offset, action, reward, nxt, done.astype(np.float32), version))
        age += 1
        reset = done | (age >= HORIZON)  # time-outs are not terminal: done stays 0
        offset = np.where(reset[:, None], reach_reset(rng, n_envs), nxt)
        age[reset] = 0
        if step >= warmup:
            learner.update(replay.sample(cfg.batch_size))
            if step % 10 == 0:
                policy.set_weights(learner.get_weights())
    policy.set_weights(learner.get_weights())

    random_success, _ = reach_evaluate(lambda o: np.random.default_rng(0).uniform(-1, 1, o.shape))
    oracle_success, oracle_return = reach_evaluate(lambda o: np.clip(o / STEP, -1, 1))
    success, mean_return = reach_evaluate(lambda o: policy.act(o, deterministic=True))
    assert random_success < 0.1 and oracle_success == 1.0  # the task is neither trivial nor impossible
    return success, mean_return, oracle_return, policy.version
