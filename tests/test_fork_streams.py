"""A fork's new random streams (``run_dir.fork_run(new_streams=S)``), piece by piece: the replay
shard's sampling and the learner's policy noise leave the saved streams for ones drawn from S,
the same S giving the same streams. The whole fork, resumed: tests/test_ladders.py."""

from __future__ import annotations

import numpy as np
import torch

from rvop_dist.config import load_config
from rvop_dist.train.learner_loop import LearnerLoop
from rvop_dist.train.shard import ReplayShard
from rvop_dist.types import Batch

OBS, ACT = 5, 2


def _rows(n: int) -> Batch:
    k = np.arange(n, dtype=np.float32)
    return Batch(
        obs=np.repeat(k[:, None], OBS, axis=1),
        action=np.zeros((n, ACT), np.float32),
        reward=k,
        next_obs=np.repeat(k[:, None], OBS, axis=1),
        done=np.zeros(n, np.float32),
        policy_version=np.zeros(n, np.int64),
    )


def _sampled(snapshot: str, new_stream: list[int] | None) -> list[int]:
    shard = ReplayShard(100, OBS, ACT, seed=99)
    shard.load_snapshot(snapshot, new_stream)
    batch = shard.sample(16)
    assert batch is not None
    return batch.reward.astype(int).tolist()


def test_a_shard_samples_from_the_snapshot_stream_or_from_the_new_one(tmp_path):
    shard = ReplayShard(100, OBS, ACT, seed=7)
    shard.add(_rows(80))
    snapshot = str(tmp_path / "replay-0.arrow")
    assert shard.save_snapshot(snapshot) == 80  # the rows it accounts for
    expected = shard.sample(16)  # what the saved stream draws next
    assert expected is not None
    assert _sampled(snapshot, None) == expected.reward.astype(int).tolist()
    two = _sampled(snapshot, [2, 0, 0])
    assert two == _sampled(snapshot, [2, 0, 0])
    assert two != expected.reward.astype(int).tolist() and two != _sampled(snapshot, [3, 0, 0])


def test_the_learner_noise_leaves_the_saved_stream_for_the_forks_own():
    cfg = load_config([], ["sac.preset=custom", "sac.hidden_sizes=[8,8]"]).sac

    def generator_after(new_streams: int | None) -> torch.Tensor:
        saved = LearnerLoop(cfg, obs_dim=OBS, act_dim=ACT, seed=1).state_dict()
        if new_streams is not None:
            saved["loop"]["new_streams"] = new_streams
        loop = LearnerLoop(cfg, obs_dim=OBS, act_dim=ACT, seed=5)
        loop.load_state_dict(saved)
        return loop.learner.generator.get_state()

    saved_stream = LearnerLoop(cfg, obs_dim=OBS, act_dim=ACT, seed=1).learner.generator.get_state()
    assert torch.equal(generator_after(None), saved_stream)
    assert torch.equal(generator_after(2), generator_after(2))
    assert not torch.equal(generator_after(2), saved_stream)
    assert not torch.equal(generator_after(2), generator_after(3))
