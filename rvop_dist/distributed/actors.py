"""Ray actors around the plain core objects. Thin: wire format, prefetch, restart hooks.

Each actor holds its core object and keeps its types: chunks cross process boundaries only as
wire bytes (``wire.py``), so the methods that send or take a chunk say so in their names
(``collect_encoded``, ``add_encoded``, ``sample_encoded``); ``ray_backend.py`` decodes at the edge.

* ``RolloutActor``: a ``RolloutWorker`` with torch on 1 thread.
* ``ReplayShardActor``: a ``ReplayShard``; after a restart by Ray it reloads its last Arrow
  snapshot from the run's latest checkpoint.
* ``LearnerActor``: a ``LearnerLoop`` whose ``ShardSampler`` draws ``batch / S`` rows from every
  shard actor, keeping one request in flight per shard so sampling overlaps the gradient step.
  In a learner group (``resources.learners``) each actor is one member (``join_group``) and
  samples only its own shards. With
  ``resources.replay_in_learner`` it hosts the shards itself instead (``host_shards``): chunks
  arrive on a second thread (the ``replay`` concurrency group) while ``train`` runs, and sampling
  is a local call, so no shard process, no sample round trips and no batch encoding.
* ``TaskActor``: any ``TaskRunner`` (evaluation episodes), built once in the actor.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

from rvop_dist.distributed.wire import decode_batch, encode_batch
from rvop_dist.sac.group import LearnerGroup
from rvop_dist.train.backend import TaskRunner
from rvop_dist.train.checkpoint import CheckpointError, latest_checkpoint
from rvop_dist.train.idle_eval import EvalSlice
from rvop_dist.train.learner_loop import LearnerLoop
from rvop_dist.train.rollout import RolloutStats, RolloutWorker
from rvop_dist.train.sampler import LocalSource, ShardSampler
from rvop_dist.train.shard import ReplayShard
from rvop_dist.types import Batch, PolicyWeights

log = logging.getLogger(__name__)

# Errors that mean "the actor (or the object it held) is gone, Ray may bring it back".
ACTOR_FAILURES: tuple[type[BaseException], ...] = (
    ray.exceptions.RayActorError,
    ray.exceptions.ActorUnavailableError,
    ray.exceptions.ObjectLostError,
)


class RolloutActor:
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        torch.set_num_threads(1)  # many actors share the cores: never oversubscribe
        self.worker = RolloutWorker(*args, **kwargs)
        if _was_restarted():  # Ray re-ran the constructor: never replay the stream from its start
            self.worker.new_stream(int.from_bytes(os.urandom(8), "little"))
            log.info(  # the driver says when it is back
                "rollout worker %d restarted: it continues on a new random stream", self.worker.worker_id
            )

    def collect_encoded(
        self, num_steps: int, *, env_steps_so_far: int, curriculum_phase: int = 0
    ) -> tuple[bytes, RolloutStats]:
        batch, stats = self.worker.collect(
            num_steps, env_steps_so_far=env_steps_so_far, curriculum_phase=curriculum_phase
        )
        return encode_batch(batch), stats

    def set_weights(self, weights: PolicyWeights) -> int:
        """Load the weights; answers the worker's incarnation (new after a restart)."""
        # Ray hands numpy arguments over as read-only views of the object store; torch wants
        # writable arrays, and the actor weights are small, so copy.
        arrays = {name: np.array(value) for name, value in weights.actor_state.items()}
        self.worker.set_weights(PolicyWeights(weights.version, arrays))
        return self.worker.incarnation

    def evaluate(self, num_steps: int, *, workers: int) -> EvalSlice:
        return self.worker.evaluate(num_steps, workers=workers)

    def state_dict(self) -> dict[str, Any]:
        return self.worker.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.worker.load_state_dict(state)

    def version(self) -> int:
        """Version of the loaded weights (-1: none yet, e.g. right after a restart)."""
        return self.worker.policy_version

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()


class ReplayShardActor:
    def __init__(
        self,
        *args: Any,
        restore_dir: str | None = None,
        index: int = 0,
        **kwargs: Any,
    ) -> None:
        self.shard = ReplayShard(*args, **kwargs)
        self.index = index
        self.restored_from: str | None = None
        if restore_dir and _was_restarted():
            try:
                folder = latest_checkpoint(Path(restore_dir))
            except CheckpointError as err:  # every kept checkpoint damaged: keep training, say so
                log.warning("replay shard %d restarted EMPTY: %s", index, err)
                folder = None
            snapshot = folder / f"replay-{index}.arrow" if folder else None
            if snapshot is not None and snapshot.is_file():
                self.shard.load_snapshot(str(snapshot))
                self.restored_from = str(snapshot)
            log.warning("replay shard %d restarted; restored from %s", index, self.restored_from)

    def add_encoded(self, chunk: bytes) -> None:
        self.shard.add(decode_batch(chunk))

    def sample_encoded(self, num_rows: int) -> bytes | None:
        batch = self.shard.sample(num_rows)
        return None if batch is None else encode_batch(batch)

    def size(self) -> int:
        return self.shard.size()

    def stats(self) -> dict[str, Any]:
        return {**self.shard.stats(), "restored_from": self.restored_from}

    def save_snapshot(self, path: str) -> int:
        return self.shard.save_snapshot(path)

    def load_snapshot(self, path: str, new_stream: list[int] | None = None) -> None:
        self.shard.load_snapshot(path, new_stream)


def _was_restarted() -> bool:
    with warnings.catch_warnings():  # Ray's own property trips one of its deprecation warnings
        warnings.simplefilter("ignore")
        return bool(ray.get_runtime_context().was_current_actor_reconstructed)


class _Sample:
    """A shard actor's answer to one sample request (wire bytes, or None: refused for now)."""

    def __init__(self, ref: Any) -> None:
        self.ref = ref

    def result(self) -> Batch | None:
        answer = ray.get(self.ref)
        return None if answer is None else decode_batch(answer, copy=True)


class ShardActorSource:
    """A ``ReplayShardActor`` as one of the ``ShardSampler``'s sources."""

    def __init__(self, actor: Any) -> None:
        self.actor = actor

    def sample(self, rows: int) -> _Sample:
        return _Sample(self.actor.sample_encoded.remote(rows))


def wait_for_samples(futures: list[Any], timeout: float) -> list[Any]:
    """Those of the sample requests that have finished within ``timeout`` (all, if they do)."""
    refs = [f.ref for f in futures]
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout)
    finished = set(ready)
    return [f for f in futures if f.ref in finished]


def shard_actor_sampler(shards: list[Any], *, wait_s: float = 0.05) -> ShardSampler:
    """Sampling shard actors: one request in flight per shard, the next asked as soon as a batch
    is handed over (prefetch), so the shards draw while the learner runs its gradient step."""
    return ShardSampler(
        [ShardActorSource(actor) for actor in shards],
        prefetch=True,
        wait=wait_for_samples,
        wait_s=wait_s,
        failures=ACTOR_FAILURES,
    )


class LearnerActor:
    # A second thread: chunk inserts and snapshots of the shards it hosts run there, next to
    # ``train`` in the default group (one thread each, so train calls still run one at a time).
    concurrency_groups = {"replay": 1}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.loop = LearnerLoop(*args, **kwargs)
        self.hosted: list[ReplayShard] = []  # shards living in this process (replay_in_learner)
        self.hosted_lock = threading.Lock()  # inserts (replay thread) vs samples (train thread)

    def free_address(self) -> str:
        """HOST:PORT on this actor's node where a learner group can meet (rank 0 listens there;
        the port is free now, and torch.distributed binds it moments later)."""
        host = ray.util.get_node_ip_address()
        with socket.socket() as probe:
            probe.bind((host, 0))
            return f"{host}:{probe.getsockname()[1]}"

    def join_group(self, address: str, rank: int, size: int, timeout_s: float) -> int:
        """Become learner ``rank`` of ``size``; returns once every member has joined."""
        device = str(self.loop.learner.device)
        self.loop.join_group(LearnerGroup(rank, size, address=address, device=device, timeout_s=timeout_s))
        return rank

    def connect_shards(self, shards: list[Any]) -> int:
        """Sample from these ReplayShardActor handles, with prefetch."""
        self.loop.set_sampler(shard_actor_sampler(shards))
        return len(shards)

    def host_shards(self, specs: list[dict[str, Any]]) -> int:
        """Build ``ReplayShard(**spec)`` for every spec in this process and sample them directly."""
        self.hosted = [ReplayShard(**spec) for spec in specs]
        self.loop.set_sampler(ShardSampler([LocalSource(shard, self.hosted_lock) for shard in self.hosted]))
        return len(self.hosted)

    @ray.method(concurrency_group="replay")
    def shard_add_encoded(self, index: int, chunk: bytes) -> None:
        batch = decode_batch(chunk)  # outside the lock: decoding is the slow part
        with self.hosted_lock:
            self.hosted[index].add(batch)

    @ray.method(concurrency_group="replay")
    def shard_save_snapshot(self, index: int, path: str) -> int:
        with self.hosted_lock:
            return self.hosted[index].save_snapshot(path)

    @ray.method(concurrency_group="replay")
    def shard_load_snapshot(self, index: int, path: str, new_stream: list[int] | None = None) -> None:
        with self.hosted_lock:
            self.hosted[index].load_snapshot(path, new_stream)

    def train(self, num_updates: int, *, progress: float) -> dict[str, float]:
        return self.loop.train(num_updates, progress=progress)

    def get_weights(self) -> PolicyWeights:
        # Stored once in the object store; the driver hands that one reference to every worker.
        return self.loop.get_weights()

    def state_dict(self) -> dict[str, Any]:
        return self.loop.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loop.load_state_dict(state)


class TaskActor:
    def __init__(self, make: Callable[[], TaskRunner[Any, Any]]) -> None:
        self.runner = make()

    def run(self, task: Any) -> Any:
        return self.runner.run(task)
