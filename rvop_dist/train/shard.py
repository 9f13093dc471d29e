"""ReplayShard: a ReplayBuffer with a samples-per-insert rate limiter (as in Reverb).

Plain Python; in distributed mode ``actors.py`` makes it a Ray actor. The limiter keeps
``sampled_rows / inserted_rows`` near ``samples_per_insert``: while the learner is too far ahead,
``sample`` returns None (it waits for data); while the actors are too far ahead, ``add`` reports
``throttle=True`` so the driver holds back that worker's next chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.types import Batch


@dataclass(frozen=True)
class RateLimiter:
    samples_per_insert: float
    tolerance: float  # relative slack either way
    min_size: int  # rows needed before sampling at all

    def can_sample(self, *, inserted: int, sampled: int, num_rows: int) -> bool:
        if inserted < self.min_size:
            return False
        return sampled + num_rows <= self.samples_per_insert * inserted * (1.0 + self.tolerance)

    def should_throttle_inserts(self, *, inserted: int, sampled: int) -> bool:
        if inserted < self.min_size:
            return False
        return sampled < self.samples_per_insert * inserted * (1.0 - self.tolerance) - self.samples_per_insert * self.min_size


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

    def add(self, batch: Batch) -> bool:
        """Insert rows; return True when the producer should slow down."""
        self.buffer.add(batch)
        if self.limiter is None:
            return False
        return self.limiter.should_throttle_inserts(inserted=self.buffer.inserted_total, sampled=self.sampled_rows)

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
        return {"size": len(self.buffer), "inserted": self.buffer.inserted_total, "sampled": self.sampled_rows}

    def save_snapshot(self, path: str) -> str:
        self.buffer.save_snapshot(path)
        return path

    def load_snapshot(self, path: str) -> None:
        self.buffer.load_snapshot(path)
        # A restored shard starts with the limiter balanced: as if sampled at the target rate.
        if self.limiter is not None:
            self.sampled_rows = int(self.limiter.samples_per_insert * self.buffer.inserted_total)
