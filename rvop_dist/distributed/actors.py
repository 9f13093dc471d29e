"""Ray actor wrappers around the plain core classes. Thin: wire format, prefetch, restart hooks.

* ``RolloutActor``: ``RolloutWorker`` with torch on 1 thread; ``collect`` returns the chunk as
  wire bytes (``wire.py``) plus the small ``RolloutStats``.
* ``ReplayShardActor``: ``ReplayShard`` that takes and returns wire bytes; after a restart by Ray
  it reloads its last Arrow snapshot from the run's latest checkpoint.
* ``LearnerActor``: ``LearnerLoop`` whose sampler draws ``batch / S`` rows from every shard
  actor, keeping one request in flight per shard so sampling overlaps the gradient step.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

from rvop_dist.train.checkpoint import latest_checkpoint
from rvop_dist.distributed.wire import DEFAULT_FORMAT, decode_batch, encode_batch
from rvop_dist.train.learner_loop import LearnerLoop
from rvop_dist.train.shard import ReplayShard
from rvop_dist.train.rollout import RolloutStats, RolloutWorker
from rvop_dist.types import Batch, PolicyWeights

log = logging.getLogger(__name__)

# Errors that mean "the actor (or the object it held) is gone, Ray may bring it back".
ACTOR_FAILURES: tuple[type[BaseException], ...] = (
    ray.exceptions.RayActorError,
    ray.exceptions.ActorUnavailableError,
    ray.exceptions.ObjectLostError,
)


class RolloutActor(RolloutWorker):
    def __init__(self, *args: Any, wire_format: str = DEFAULT_FORMAT, **kwargs: Any) -> None:
        torch.set_num_threads(1)  # many actors share the cores: never oversubscribe
        super().__init__(*args, **kwargs)
        self.wire_format = wire_format

    def collect(self, num_steps: int, *, env_steps_so_far: int = 0) -> tuple[bytes, RolloutStats]:  # type: ignore[override]
        batch, stats = super().collect(num_steps, env_steps_so_far=env_steps_so_far)
        return encode_batch(batch, self.wire_format), stats

    def set_weights(self, weights: PolicyWeights) -> None:
        # Ray hands numpy arguments over as read-only views of the object store; torch wants
        # writable arrays, and the actor weights are small, so copy.
        arrays = {name: np.array(value) for name, value in weights.actor_state.items()}
        super().set_weights(PolicyWeights(weights.version, arrays))

    def ping(self) -> int:
        return self.worker_id

    def version(self) -> int:
        """Version of the loaded weights (-1: none yet, e.g. right after a restart)."""
        return self.policy.version

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()


class ReplayShardActor(ReplayShard):
    def __init__(self, *args: Any, restore_dir: str | None = None, index: int = 0,
                 wire_format: str = DEFAULT_FORMAT, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.index, self.wire_format = index, wire_format
        self.restored_from: str | None = None
        if restore_dir and _was_restarted():
            folder = latest_checkpoint(Path(restore_dir))
            snapshot = folder / f"replay-{index}.arrow" if folder else None
            if snapshot is not None and snapshot.is_file():
                self.load_snapshot(str(snapshot))
                self.restored_from = str(snapshot)
            log.warning("replay shard %d restarted; restored from %s", index, self.restored_from)

    def add(self, chunk: bytes | Batch) -> bool:  # type: ignore[override]
        return super().add(decode_batch(chunk) if isinstance(chunk, (bytes, bytearray, memoryview)) else chunk)

    def sample(self, num_rows: int) -> bytes | None:  # type: ignore[override]
        batch = super().sample(num_rows)
        return None if batch is None else encode_batch(batch, self.wire_format)

    def stats(self) -> dict[str, Any]:
        return {**super().stats(), "restored_from": self.restored_from}


def _was_restarted() -> bool:
    with warnings.catch_warnings():  # Ray's own property trips one of its deprecation warnings
        warnings.simplefilter("ignore")
        return bool(ray.get_runtime_context().was_current_actor_reconstructed)


class PrefetchSampler:
    """Learner-side sampler over shard actor handles: one ``sample`` request in flight per shard.

    ``__call__(rows)`` returns a Batch of ``S * (rows // S)`` rows once every shard has answered
    with data, then immediately asks every shard for the next one (so the shards draw while the
    learner runs its gradient step). Returns None while a shard is rate-limited, slow or restarting.
    """

    def __init__(self, shards: list, *, wait_s: float = 0.05) -> None:
        self.shards = shards
        self.wait_s = wait_s
        self.pending: list[Any] = [None] * len(shards)  # ObjectRef per shard
        self.held: list[Batch | None] = [None] * len(shards)  # answered, not yet consumed
        self.failures = 0

    def _request(self, j: int, share: int) -> None:
        self.pending[j] = self.shards[j].sample.remote(share)

    def __call__(self, rows: int) -> Batch | None:
        share = max(1, rows // len(self.shards))
        for j in range(len(self.shards)):
            if self.held[j] is None and self.pending[j] is None:
                self._request(j, share)
        waiting = [ref for ref in self.pending if ref is not None]
        if waiting:
            ready, _ = ray.wait(waiting, num_returns=len(waiting), timeout=self.wait_s)
            ready_set = set(ready)
            for j, ref in enumerate(self.pending):
                if ref is None or ref not in ready_set:
                    continue
                self.pending[j] = None
                try:
                    answer = ray.get(ref)
                except ACTOR_FAILURES:  # the shard died; Ray restarts it, ask again next time
                    self.failures += 1
                    continue
                if answer is None:  # rate-limited or empty
                    continue
                self.held[j] = decode_batch(answer, copy=True)
        if any(part is None for part in self.held):
            return None
        parts, self.held = self.held, [None] * len(self.shards)
        for j in range(len(self.shards)):  # prefetch the next batch while this one trains
            self._request(j, share)
        return parts[0] if len(parts) == 1 else Batch.concat(parts)  # type: ignore[arg-type]


class LearnerActor(LearnerLoop):
    def connect_shards(self, handles: list) -> int:
        """Sample from these shard actors (RayHandle or raw ActorHandle) with prefetch."""
        actors = [getattr(h, "actor", h) for h in handles]
        self.prefetch = PrefetchSampler(actors)
        self.set_sampler(self.prefetch)
        return len(actors)

    def get_weights(self):  # type: ignore[override]
        # The return value is stored once in the object store; the driver hands that one
        # reference to every worker (one put per version).
        return super().get_weights()

    def sampler_failures(self) -> int:
        return getattr(self, "prefetch", None).failures if hasattr(self, "prefetch") else 0


ACTOR_CLASSES = {"rollout": RolloutActor, "replay": ReplayShardActor, "learner": LearnerActor}
