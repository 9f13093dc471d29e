"""rollout.envs_per_worker = K (issue 29): a worker steps K scenes in rounds with one batched
policy forward; the run's env step s is lane s mod K's, each lane has its own random stream, so
the rows do not depend on how the steps are cut into chunks. K = 1 is the single-env worker
(tests/test_resume_exact.py; its saved states of before still load)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from rvop_dist.config import load_config
from rvop_dist.sac.networks import TanhGaussianActor
from rvop_dist.train.rollout import RolloutWorker
from rvop_dist.types import Batch, PolicyWeights

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"  # circle:N=2,r=1.5
HIDDEN = (16, 16)


def worker(envs: int, *extra: str, seed: int = 4, weights: bool = True) -> RolloutWorker:
    cfg = load_config([DEBUG], ["train.warmup_env_steps=0", *extra])
    w = RolloutWorker(cfg.env, cfg.train, HIDDEN, seed=seed, gamma=0.99, worker_id=2, envs=envs)
    if weights:
        torch.manual_seed(0)
        actor = TanhGaussianActor(cfg.env.obs.obs_dim, 2, HIDDEN)
        state = {k: v.detach().numpy() for k, v in actor.state_dict().items()}
        w.set_weights(PolicyWeights(version=7, actor_state=state))
    return w


def assert_same_rows(a: Batch, b: Batch) -> None:
    for name in Batch.FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_lanes_step_in_rounds_and_count_env_steps_over_all_lanes():
    w = worker(3, "train.warmup_env_steps=5")
    batch, stats = w.collect(10)
    assert stats.env_steps == 10
    # rounds of 3: lane 0 steps 4 times, lanes 1 and 2 three times
    assert [lane.episode["steps"] for lane in w.lanes] == [4, 3, 3]
    # two robots a step (the circle keeps both active); env steps 0-4 are the warm-up's
    lane_of_step = [s % 3 for s in range(10)]
    assert len(batch) == 20
    np.testing.assert_array_equal(batch.policy_version, np.repeat([-1] * 5 + [7] * 5, 2))
    # each lane is its own layout: the first rows of lanes 0, 1, 2 (steps 0, 1, 2) differ
    assert lane_of_step[:3] == [0, 1, 2]
    firsts = [batch.obs[2 * s] for s in range(3)]
    assert not np.array_equal(firsts[0], firsts[1]) and not np.array_equal(firsts[1], firsts[2])


def test_one_batched_forward_equals_one_forward_per_lane():
    """The round's policy forward over every lane's robots gives each lane the actions a forward
    on its own rows would, with the noise from the lane's own stream (up to float rounding: the
    matrix kernels sum in another order for another batch size)."""
    w = worker(3)
    w.collect(6)  # every lane mid-episode
    lanes = w.lanes
    states = [lane.rng.bit_generator.state for lane in lanes]
    batched = [a for a, _ in w._actions(lanes, range(6, 9))]
    for lane, state in zip(lanes, states, strict=True):
        lane.rng.bit_generator.state = state
    single = [w.policy.act(lane.obs, deterministic=False, rng=lane.rng) for lane in lanes]
    for a, b in zip(batched, single, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    assert not np.array_equal(batched[0], batched[1])


def test_the_same_seed_gives_the_same_rows_and_another_seed_others():
    a, _ = worker(4).collect(24)
    b, _ = worker(4).collect(24)
    c, _ = worker(4, seed=5).collect(24)
    assert_same_rows(a, b)
    assert not np.array_equal(a.obs, c.obs)


@pytest.mark.parametrize("envs", [1, 3])
@pytest.mark.parametrize("cut", [7, 9])
def test_rows_do_not_depend_on_where_a_chunk_ends_or_a_state_is_saved(envs, cut):
    """collect(cut) + [state saved, new worker] + collect(16 - cut) equals collect(16), with n-step
    windows open in every lane; with 3 lanes a cut at 7 ends the first call inside a round."""
    whole, _ = worker(envs, "train.n_step=3").collect(16)
    first = worker(envs, "train.n_step=3")
    part1, _ = first.collect(cut)
    second = worker(envs, "train.n_step=3")
    second.load_state_dict(first.state_dict())
    part2, _ = second.collect(16 - cut, env_steps_so_far=cut)
    assert_same_rows(Batch.concat([part1, part2]), whole)


def test_lane_zero_draws_the_single_env_stream():
    one, three = worker(1, weights=False), worker(3, weights=False)
    assert one.lanes[0].rng.bit_generator.state == three.lanes[0].rng.bit_generator.state
    draws = [lane.rng.integers(2**31) for lane in three.lanes]
    assert len(set(draws)) == 3


def test_a_state_with_another_number_of_envs_is_refused():
    state = worker(2).state_dict()
    with pytest.raises(ValueError, match="envs_per_worker"):
        worker(1).load_state_dict(state)


def test_envs_per_worker_below_one_is_a_config_error():
    with pytest.raises(ValueError, match="rollout.envs_per_worker"):
        load_config([DEBUG], ["rollout.envs_per_worker=0"])
