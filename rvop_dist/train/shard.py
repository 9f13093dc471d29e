"""ReplayShard: a ReplayBuffer with a samples-per-insert rate limiter on the sampling side (Reverb).

Plain Python; ``rvop_dist/distributed/actors.py`` wraps it as a Ray actor. The limiter keeps the
learner from running ahead of the data: ``sample`` returns None (the learner waits) while
``sampled_rows`` would exceed ``samples_per_insert * inserted_rows`` by more than the tolerance.
The other direction, actors ahead of the learner, is the driver's to pace: it holds a worker's
next chunk while train calls are owed (``driver.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.types import Batch


@dataclass(frozen=True)
class RateLimiter:
    samples_per_insert: float
    min_size: int  # rows needed before sampling at all
    # Relative slack: sampling runs up to 50 % ahead of the rate before the learner waits (room for
    # the train calls queued while chunks are in flight; never tuned, so not a setting).
    tolerance: float = 0.5

    def can_sample(self, *, inserted: int, sampled: int, num_rows: int) -> bool:
        if inserted < self.min_size:
            return False
        return sampled + num_rows <= self.samples_per_insert * inserted * (1.0 + self.tolerance)


class ReplayShard:
    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        *,
        seed: int,
        limiter: RateLimiter | None = None,
    ) -> None:
        self.buffer = ReplayBuffer(capacity, obs_dim, act_dim, seed=seed)
        self.limiter = limiter
        self.sampled_rows = 0

    def add(self, batch: Batch) -> None:
        self.buffer.add(batch)

    def sample(self, num_rows: int) -> Batch | None:
        if len(self.buffer) == 0:
            return None
        if self.limiter is not None and not self.limiter.can_sample(
            inserted=self.buffer.inserted_total, sampled=self.sampled_rows, num_rows=num_rows
        ):
            return None
        self.sampled_rows += num_rows
        return self.buffer.sample(num_rows)

    def size(self) -> int:
        return len(self.buffer)

    def stats(self) -> dict[str, float]:
        return {
            "size": len(self.buffer),
            "inserted": self.buffer.inserted_total,
            "sampled": self.sampled_rows,
        }

    def save_snapshot(self, path: str) -> int:
        """Write the snapshot; returns the rows ever inserted that it accounts for (the driver
        checks them against its count: a shard restarted since the last snapshot lost rows)."""
        rate = self.limiter.samples_per_insert if self.limiter is not None else None
        self.buffer.save_snapshot(path, extra={"sampled_rows": self.sampled_rows, "samples_per_insert": rate})
        return self.buffer.inserted_total

    def load_snapshot(self, path: str, new_stream: list[int] | None = None) -> None:
        """Restore a snapshot with the limiter where it stood. When the rate changed (a resume with
        a new ``train.updates_per_transition``), the limiter starts balanced at the new rate: as if
        sampled at it all along. ``new_stream``: sample from a stream seeded with it, not the
        snapshot's (a fork asking for new streams, ``run_dir.fork_run``)."""
        extra = self.buffer.load_snapshot(path)
        if new_stream is not None:
            self.buffer.set_rng_state(dict(np.random.default_rng(new_stream).bit_generator.state))
        rate = self.limiter.samples_per_insert if self.limiter is not None else None
        if "sampled_rows" in extra and extra["samples_per_insert"] == rate:  # a shard's own snapshot
            self.sampled_rows = int(extra["sampled_rows"])
        else:
            self.sampled_rows = int((rate or 0.0) * self.buffer.inserted_total)
