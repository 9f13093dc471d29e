"""Where the components run: the driver loop (``driver.py``) and evaluation are written once against this.

A backend starts components and hands back typed handles whose calls return ``Future[T]``:
``RolloutHandle.collect``, ``ShardHandle.add``, ``LearnerHandle.train`` and so on. What differs
between backends is spelled out as members: how many chunks a worker may have in flight, how many
train calls the learner may have queued, the largest train call, the errors that mean "a component
was lost", and how the learner reaches the shards (``learner(..., shards=...)``).

``LocalBackend`` runs every call at once in this process and returns a finished future, so local
debug mode is the same loop under pdb, with no Ray import. Its task workers (evaluation) can also
live in spawned processes. ``rvop_dist/distributed/ray_backend.py`` runs each component as a Ray actor.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

if TYPE_CHECKING:  # the components import torch and MuJoCo; evaluation with ORCA needs neither
    from rvop_dist.config import EnvConfig, RolloutConfig, SACConfig, TrainConfig
    from rvop_dist.safety import SafetyConfig
    from rvop_dist.train.idle_eval import EvalSlice
    from rvop_dist.train.learner_loop import LearnerLoop
    from rvop_dist.train.rollout import RolloutStats, RolloutWorker
    from rvop_dist.train.shard import RateLimiter, ReplayShard
    from rvop_dist.types import Batch, PolicyWeights

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)
TaskIn = TypeVar("TaskIn")
TaskOut = TypeVar("TaskOut")
In_contra = TypeVar("In_contra", contravariant=True)
Out_co = TypeVar("Out_co", covariant=True)

# The largest train call: weights are published (and Ctrl-C is answered) at least this often.
MAX_UPDATES_PER_TRAIN_CALL = 64


class Future(Generic[T_co]):
    """The value a component call will produce. ``result()`` blocks until it is there and raises
    what the call raised (one of ``Backend.failures`` when the component was lost)."""

    def result(self) -> T_co:
        raise NotImplementedError


class LearnerLost(RuntimeError):
    """The learner was lost (its process died; it does not restart): the run stops, keeping its
    last checkpoint, and ``launch --resume`` goes on from there."""


class Done(Future[T]):
    """A call that already finished (local backend)."""

    __slots__ = ("value",)

    def __init__(self, value: T) -> None:
        self.value = value

    def result(self) -> T:
        return self.value


class RolloutHandle(Protocol):
    def collect(
        self, num_steps: int, *, env_steps_so_far: int, curriculum_phase: int = 0
    ) -> tuple[Future[Batch], Future[RolloutStats]]: ...
    # answers the worker's incarnation (a new value: the worker was restarted)
    def set_weights(self, weights: Future[PolicyWeights]) -> Future[int]: ...
    def evaluate(self, num_steps: int, *, workers: int) -> Future[EvalSlice]: ...
    def state_dict(self) -> Future[dict[str, Any]]: ...
    def load_state_dict(self, state: dict[str, Any]) -> Future[None]: ...


class ShardHandle(Protocol):
    def add(self, batch: Future[Batch]) -> Future[None]: ...
    def save_snapshot(self, path: str) -> Future[int]: ...  # the rows ever inserted it holds
    # False: no saved limiter state; new_stream: sample from a new stream seeded with it (a fork)
    def load_snapshot(self, path: str, new_stream: list[int] | None = None) -> Future[None]: ...


class LearnerHandle(Protocol):
    def train(self, num_updates: int, *, progress: float) -> Future[dict[str, float]]: ...
    def get_weights(self) -> Future[PolicyWeights]: ...
    def state_dict(self) -> Future[dict[str, Any]]: ...
    def load_state_dict(self, state: dict[str, Any]) -> Future[None]: ...


class TaskRunner(Protocol[In_contra, Out_co]):
    """Anything with ``run(task) -> result`` (e.g. ``eval.episodes.EpisodeWorker``)."""

    def run(self, task: In_contra) -> Out_co: ...


class TaskHandle(Protocol[In_contra, Out_co]):
    def run(self, task: In_contra) -> Future[Out_co]: ...
    def close(self) -> None: ...


class Backend(Protocol):
    failures: tuple[type[BaseException], ...]  # "the component was lost": the driver resubmits
    train_calls_in_flight: int  # train calls queued on the learner, so it never waits for the driver
    max_updates_per_train_call: int
    # Rollout workers run beside the learner, so the time the schedule holds them back is free
    # for idle evaluation (``train.idle_eval_scenes``); not when everything shares one process.
    workers_beside_learner: bool

    def chunks_in_flight(self, rollout: RolloutConfig) -> int: ...
    def rollout_worker(
        self,
        env_cfg: EnvConfig,
        train_cfg: TrainConfig,
        hidden_sizes: tuple[int, ...],
        *,
        seed: int,
        gamma: float,
        worker_id: int,
        safety: SafetyConfig | None = None,
        envs: int = 1,
    ) -> RolloutHandle: ...
    def replay_shard(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        *,
        seed: int,
        index: int,
        limiter: RateLimiter,
        snapshot_dir: Path,
    ) -> ShardHandle: ...
    def learner(
        self,
        cfg: SACConfig,
        *,
        obs_dim: int,
        act_dim: int,
        device: str,
        seed: int,
        torch_threads: int,
        shards: Sequence[ShardHandle],
        learners: int = 1,
    ) -> LearnerHandle: ...
    def task_worker(self, make: Callable[[], TaskRunner[TaskIn, TaskOut]]) -> TaskHandle[TaskIn, TaskOut]: ...
    def task_parallelism(self) -> int: ...
    def wait(self, futures: Sequence[Future[Any]], *, timeout: float | None) -> list[Future[Any]]: ...
    def release_actors(self) -> None: ...  # end what this backend started (run() calls it at its end)
    def shutdown(self) -> None: ...


# --------------------------------------------------------------------------- local backend


class _LocalRollout:
    def __init__(self, worker: RolloutWorker) -> None:
        self.worker = worker

    def collect(
        self, num_steps: int, *, env_steps_so_far: int, curriculum_phase: int = 0
    ) -> tuple[Future[Batch], Future[RolloutStats]]:
        batch, stats = self.worker.collect(
            num_steps, env_steps_so_far=env_steps_so_far, curriculum_phase=curriculum_phase
        )
        return Done(batch), Done(stats)

    def set_weights(self, weights: Future[PolicyWeights]) -> Future[int]:
        self.worker.set_weights(weights.result())
        return Done(self.worker.incarnation)

    def evaluate(self, num_steps: int, *, workers: int) -> Future[EvalSlice]:
        return Done(self.worker.evaluate(num_steps, workers=workers))

    def state_dict(self) -> Future[dict[str, Any]]:
        return Done(self.worker.state_dict())

    def load_state_dict(self, state: dict[str, Any]) -> Future[None]:
        self.worker.load_state_dict(state)
        return Done(None)


class _LocalShard:
    def __init__(self, shard: ReplayShard) -> None:
        self.shard = shard

    def add(self, batch: Future[Batch]) -> Future[None]:
        self.shard.add(batch.result())
        return Done(None)

    def save_snapshot(self, path: str) -> Future[int]:
        return Done(self.shard.save_snapshot(path))

    def load_snapshot(self, path: str, new_stream: list[int] | None = None) -> Future[None]:
        self.shard.load_snapshot(path, new_stream)
        return Done(None)


class _LocalLearner:
    def __init__(self, loop: LearnerLoop) -> None:
        self.loop = loop

    def train(self, num_updates: int, *, progress: float) -> Future[dict[str, float]]:
        # Nothing else runs while we wait here: a shard that refuses a sample now refuses it forever.
        return Done(self.loop.train(num_updates, progress=progress, wait_s=0.0))

    def get_weights(self) -> Future[PolicyWeights]:
        return Done(self.loop.get_weights())

    def state_dict(self) -> Future[dict[str, Any]]:
        return Done(self.loop.state_dict())

    def load_state_dict(self, state: dict[str, Any]) -> Future[None]:
        self.loop.load_state_dict(state)
        return Done(None)


class _PoolFuture(Future[T]):
    def __init__(self, future: cf.Future) -> None:
        self.future = future

    def result(self) -> T:
        return self.future.result()


_process_runner: Any = None  # the task runner of one spawned process


def _build_runner(make: Callable[[], Any]) -> None:
    global _process_runner
    _process_runner = make()


def _run_in_process(task: Any) -> Any:
    return _process_runner.run(task)


class _Deferred(Future[T]):
    """Runs on the first ``result()``, so a caller can take one result before the next task runs."""

    def __init__(self, compute: Callable[[], T]) -> None:
        self.compute: Callable[[], T] | None = compute
        self.value: Any = None

    def result(self) -> T:
        if self.compute is not None:
            self.value, self.compute = self.compute(), None
        return self.value


class _InProcessTask(Generic[TaskIn, TaskOut]):
    def __init__(self, runner: TaskRunner[TaskIn, TaskOut]) -> None:
        self.runner = runner

    def run(self, task: TaskIn) -> Future[TaskOut]:
        return _Deferred(lambda: self.runner.run(task))

    def close(self) -> None:
        pass


class _SpawnedTask(Generic[TaskIn, TaskOut]):
    """One spawned process that builds its runner once (fork is unsafe with MuJoCo/torch threads)."""

    def __init__(self, make: Callable[[], TaskRunner[TaskIn, TaskOut]]) -> None:
        self.pool = cf.ProcessPoolExecutor(
            1, mp_context=mp.get_context("spawn"), initializer=_build_runner, initargs=(make,)
        )

    def run(self, task: TaskIn) -> Future[TaskOut]:
        return _PoolFuture(self.pool.submit(_run_in_process, task))

    def close(self) -> None:
        self.pool.shutdown(cancel_futures=True)


class LocalBackend:
    """Everything in this process, one call at a time. ``processes`` > 1: task workers
    (evaluation episodes) run in that many spawned processes instead."""

    failures: tuple[type[BaseException], ...] = ()  # nothing here is restarted: errors propagate
    train_calls_in_flight = 1  # a local call has finished before the next one is issued
    max_updates_per_train_call = MAX_UPDATES_PER_TRAIN_CALL
    workers_beside_learner = False  # an evaluation call here would take the learner's time

    def __init__(self, *, processes: int = 1) -> None:
        self.processes = processes

    def chunks_in_flight(self, rollout: RolloutConfig) -> int:
        return 1  # a second chunk would only be collected earlier, with older weights

    def rollout_worker(
        self,
        env_cfg: EnvConfig,
        train_cfg: TrainConfig,
        hidden_sizes: tuple[int, ...],
        *,
        seed: int,
        gamma: float,
        worker_id: int,
        safety: SafetyConfig | None = None,
        envs: int = 1,
    ) -> RolloutHandle:
        from rvop_dist.train.rollout import RolloutWorker

        worker = RolloutWorker(
            env_cfg,
            train_cfg,
            hidden_sizes,
            seed=seed,
            gamma=gamma,
            worker_id=worker_id,
            safety=safety,
            envs=envs,
        )
        return _LocalRollout(worker)

    def replay_shard(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        *,
        seed: int,
        index: int,
        limiter: RateLimiter,
        snapshot_dir: Path,
    ) -> _LocalShard:
        from rvop_dist.train.shard import ReplayShard

        return _LocalShard(ReplayShard(capacity, obs_dim, act_dim, seed=seed, limiter=limiter))

    def learner(
        self,
        cfg: SACConfig,
        *,
        obs_dim: int,
        act_dim: int,
        device: str,
        seed: int,
        torch_threads: int,
        shards: Sequence[ShardHandle],
        learners: int = 1,
    ) -> LearnerHandle:
        if learners != 1:  # the config check refuses it first (config/checks.py)
            raise ValueError(f"local mode runs one learner, not a group of {learners}")
        from rvop_dist.train.learner_loop import LearnerLoop
        from rvop_dist.train.sampler import LocalSource, ShardSampler

        loop = LearnerLoop(
            cfg,
            obs_dim=obs_dim,
            act_dim=act_dim,
            device=device,
            seed=seed,
            torch_threads=torch_threads,
        )
        local_shards = []
        for shard in shards:
            if not isinstance(shard, _LocalShard):
                raise TypeError(f"the local learner samples local shards, got {type(shard).__name__}")
            local_shards.append(shard.shard)
        loop.set_sampler(ShardSampler([LocalSource(shard) for shard in local_shards]))
        return _LocalLearner(loop)

    def task_worker(self, make: Callable[[], TaskRunner[TaskIn, TaskOut]]) -> TaskHandle[TaskIn, TaskOut]:
        return _SpawnedTask(make) if self.processes > 1 else _InProcessTask(make())

    def task_parallelism(self) -> int:
        return max(1, self.processes)

    def wait(self, futures: Sequence[Future[Any]], *, timeout: float | None) -> list[Future[Any]]:
        ready = [f for f in futures if not isinstance(f, _PoolFuture) or f.future.done()]
        pooled = [f for f in futures if isinstance(f, _PoolFuture)]
        if ready or not pooled:
            return ready
        done, _ = cf.wait([f.future for f in pooled], timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return [f for f in pooled if f.future in done]

    def release_actors(self) -> None:
        pass  # everything here is a Python object of the caller's: it goes with its last reference

    def shutdown(self) -> None:
        pass
