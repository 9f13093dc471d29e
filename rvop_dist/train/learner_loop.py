"""LearnerLoop: SACLearner plus the shards it samples from; ``train(n)`` runs n updates.

With ``SACConfig.demo_path`` a demonstration buffer (``rvop_dist/demos.py``) is loaded here: the actor
is behaviour-cloned on it for ``bc_pretrain_updates`` steps before the first RL update, and every
batch is ``demo_fraction`` demonstrations, the rest replay (RLPD's symmetric sampling).

The sampler is injected by the backend (``Backend.learner``): locally ``shard_sampler`` calls the
shards directly; on Ray ``distributed/actors.py`` passes one that keeps a sample request in flight
per shard (prefetch), so sampling overlaps the gradient step.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from rvop_dist.config import SACConfig
from rvop_dist.sac.learner import SACLearner
from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.train.shard import ReplayShard
from rvop_dist.types import Batch, PolicyWeights

Sampler = Callable[[int], "Batch | None"]  # rows -> batch (None: rate-limited, retry later)


class LearnerLoop:
    def __init__(
        self,
        cfg: SACConfig,
        *,
        obs_dim: int,
        act_dim: int,
        device: str = "cpu",
        seed: int = 0,
        total_updates: int | None = None,
        torch_threads: int = 1,
    ) -> None:
        torch.set_num_threads(torch_threads)
        self.learner = SACLearner(
            cfg, obs_dim=obs_dim, act_dim=act_dim, device=device, seed=seed, total_updates=total_updates
        )
        self.batch_size = cfg.batch_size
        self.sampler: Sampler | None = None
        self.demos: ReplayBuffer | None = None
        self.demo_rows = 0  # rows of every batch drawn from the demonstrations
        self.pretrain_metrics: dict[str, float] = {}
        if cfg.demo_path:
            self.demos = ReplayBuffer.from_snapshot(cfg.demo_path, seed=seed + 7)
            self.demo_rows = round(cfg.batch_size * cfg.demo_fraction)
            for _ in range(cfg.bc_pretrain_updates):
                self.pretrain_metrics = self.learner.pretrain_step(self.demos.sample(cfg.batch_size))

    def set_sampler(self, sampler: Sampler) -> None:
        self.sampler = sampler

    def train(self, num_updates: int, *, wait_s: float = 30.0) -> dict[str, float]:
        """Run up to ``num_updates`` SAC updates; returns averaged metrics and ``updates`` done."""
        assert self.sampler is not None, "set_sampler() first"
        start = time.perf_counter()
        sums: dict[str, float] = {}
        lags: list[np.ndarray] = []
        done = 0
        waited = 0.0  # in sampler calls that gave nothing, and the sleeps after them
        deadline = start + wait_s
        while done < num_updates:
            asked = time.perf_counter()
            batch = self.sampler(self.batch_size - self.demo_rows)
            if batch is not None and self.demos is not None and self.demo_rows:
                batch = Batch.concat([batch, self.demos.sample(self.demo_rows)])
            if batch is None:  # rate-limited or empty: give the actors time
                if time.perf_counter() > deadline:
                    waited += time.perf_counter() - asked
                    break
                time.sleep(0.005)
                waited += time.perf_counter() - asked
                continue
            metrics = self.learner.update(batch)
            for key, value in metrics.items():
                sums[key] = sums.get(key, 0.0) + float(value)
            stamped = batch.policy_version[batch.policy_version >= 0]
            if len(stamped):
                lags.append(self.learner.version - stamped)
            done += 1
        seconds = time.perf_counter() - start
        out = {key: value / max(done, 1) for key, value in sums.items()}
        out["updates"] = float(done)
        out["time/updates_per_s"] = done / seconds if seconds > 0 else 0.0
        out["time/sample_wait_s"] = waited
        out["version"] = float(self.learner.version)
        if lags:
            lag = np.concatenate(lags)
            out.update(
                {
                    "lag/policy_min": float(lag.min()),
                    "lag/policy_mean": float(lag.mean()),
                    "lag/policy_max": float(lag.max()),
                }
            )
        return out

    def get_weights(self) -> PolicyWeights:
        return self.learner.get_weights()

    def state_dict(self) -> dict[str, Any]:
        return self.learner.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state)


def shard_sampler(shards: Sequence[ReplayShard]) -> Sampler:
    """Draw ``rows // len(shards)`` from every shard and concatenate (None if any is not ready)."""

    def sample(rows: int) -> Batch | None:
        share = max(1, rows // len(shards))
        parts = [s.sample(share) for s in shards]
        batches = [p for p in parts if p is not None]
        if len(batches) < len(parts):
            return None
        return batches[0] if len(batches) == 1 else Batch.concat(batches)

    return sample
