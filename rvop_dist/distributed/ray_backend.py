"""RayBackend: the ``Backend`` of ``rvop_dist/train/backend.py`` with every component a Ray actor.

Embedded mode (``address=None``) starts a private local Ray (dashboard off) and stops it in
``shutdown``; ``address="auto"`` or ``"HOST:PORT"`` joins a running cluster and only disconnects.
Where each actor goes: ``actor_options(role, index)`` (restart policy, CPUs) merged with the
placement group of the run (``placement.py``) when the run's shape is known.

The handles here are the wire layer: a chunk leaves a rollout actor as bytes, travels by
reference to its shard, and is decoded only where a ``Batch`` is needed.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from rvop_dist.config import EnvConfig, ResourcesConfig, RolloutConfig, SACConfig, TrainConfig, UserError
from rvop_dist.distributed.actors import (
    ACTOR_FAILURES,
    LearnerActor,
    ReplayShardActor,
    RolloutActor,
    TaskActor,
)
from rvop_dist.distributed.placement import Placement
from rvop_dist.distributed.wire import decode_batch, encode_batch
from rvop_dist.safety import SafetyConfig
from rvop_dist.train.backend import (
    MAX_UPDATES_PER_TRAIN_CALL,
    Future,
    LearnerLost,
    ShardHandle,
    TaskRunner,
)
from rvop_dist.train.idle_eval import EvalSlice
from rvop_dist.train.rollout import RolloutStats
from rvop_dist.train.shard import RateLimiter
from rvop_dist.types import Batch, PolicyWeights

log = logging.getLogger(__name__)

T = TypeVar("T")
TaskIn = TypeVar("TaskIn")
TaskOut = TypeVar("TaskOut")

# Shards restart without limit: each restart reloads the last snapshot and is logged, and the
# rows it lost are counted (counters.replay_rows_lost); a bounded count would end a long run.
REPLAY_SHARD_RESTARTS = -1


REACH_TIMEOUT_S = 10.0  # how long a cluster address may take to accept a TCP connection


def check_reachable(address: str, timeout: float = REACH_TIMEOUT_S) -> None:
    """A ``HOST:PORT`` or ``ray://HOST:PORT`` address must accept a TCP connection within
    ``timeout``: ray.init would otherwise retry for ever (HOST:PORT) or fail after half a minute
    with a traceback (ray://). "auto" (found by Ray itself) is not checked here."""
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise UserError(f"--address {address}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as err:
        raise UserError(
            f"--address {address}: no Ray cluster answers there ({err.strerror or err}); "
            f"is its head node running (ray start --head) and the port open?"
        ) from None


def connect_ray(address: str | None, *, num_cpus: int) -> bool:
    """Join ``address`` ("auto" or "HOST:PORT"), or with None start a private local Ray of
    ``num_cpus`` CPUs with the dashboard off (``address="local"``: private even if another
    cluster is recorded in /tmp/ray). An already initialised Ray (a test fixture, a caller) is
    used as it is. True if this call started or joined Ray, i.e. the caller shuts it down."""
    if ray.is_initialized():
        log.info("using the already initialised Ray")
        return False
    before = signal.getsignal(signal.SIGTERM)
    if address is None:
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=True,
            configure_logging=False,
            namespace="rvop-dist",
        )
    else:
        check_reachable(address)
        ray.init(address=address, namespace="rvop-dist", configure_logging=False)
    # ray.init replaces the SIGTERM handler with sys.exit; a caller's own handler (the CLI's: stop
    # like Ctrl-C, with a final checkpoint) comes back. Without one, Ray's stays (it runs atexit).
    if callable(before) and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, before)
    return True


class RayFuture(Future[T]):
    """An ObjectRef and how to turn what it holds into ``T`` (wire bytes -> Batch)."""

    def __init__(self, ref: Any, decode: Callable[[Any], T] | None = None) -> None:
        self.ref, self.decode = ref, decode

    def result(self) -> T:
        value = ray.get(self.ref)
        return self.decode(value) if self.decode is not None else value


def _argument(future: Future[Any]) -> Any:
    """What to pass to an actor method: the raw reference (never fetched by the driver), or a value."""
    return future.ref if isinstance(future, RayFuture) else future.result()


class RayRollout:
    def __init__(self, actor: Any, index: int) -> None:
        self.actor, self.index = actor, index

    def collect(
        self, num_steps: int, *, env_steps_so_far: int, curriculum_phase: int = 0
    ) -> tuple[Future[Batch], Future[RolloutStats]]:
        encoded, stats = self.actor.collect_encoded.options(num_returns=2).remote(
            num_steps, env_steps_so_far=env_steps_so_far, curriculum_phase=curriculum_phase
        )
        return RayFuture(encoded, decode_batch), RayFuture(stats)

    def set_weights(self, weights: Future[PolicyWeights]) -> Future[int]:
        return RayFuture(self.actor.set_weights.remote(_argument(weights)))

    def evaluate(self, num_steps: int, *, workers: int) -> Future[EvalSlice]:
        return RayFuture(self.actor.evaluate.remote(num_steps, workers=workers))

    def state_dict(self) -> Future[dict[str, Any]]:
        return RayFuture(self.actor.state_dict.remote())

    def load_state_dict(self, state: dict[str, Any]) -> Future[None]:
        return RayFuture(self.actor.load_state_dict.remote(state))

    def __repr__(self) -> str:
        return f"RayRollout({self.index})"


def _chunk_argument(batch: Future[Batch]) -> Any:
    """A chunk from a rollout actor is still the bytes it was sent as: pass the reference on."""
    return batch.ref if isinstance(batch, RayFuture) else encode_batch(batch.result())


class RayShard:
    def __init__(self, actor: Any, index: int) -> None:
        self.actor, self.index = actor, index

    def add(self, batch: Future[Batch]) -> Future[None]:
        return RayFuture(self.actor.add_encoded.remote(_chunk_argument(batch)))

    def save_snapshot(self, path: str) -> Future[int]:
        return RayFuture(self.actor.save_snapshot.remote(path))

    def load_snapshot(self, path: str, new_stream: list[int] | None = None) -> Future[None]:
        return RayFuture(self.actor.load_snapshot.remote(path, new_stream))

    def __repr__(self) -> str:
        return f"RayShard({self.index})"


class HostedShard:
    """A shard living inside the learner actor (``resources.replay_in_learner``): the same calls as
    ``RayShard``, sent to the learner's ``replay`` thread. Bound to the learner once it exists."""

    def __init__(self, spec: dict[str, Any], index: int) -> None:
        self.spec, self.index = spec, index  # ReplayShard(**spec), built in the learner's process
        self.learner: Any = None

    def _host(self) -> Any:
        if self.learner is None:
            raise RuntimeError("a replay_in_learner shard is usable once backend.learner() has started")
        return self.learner

    def add(self, batch: Future[Batch]) -> Future[None]:
        return RayFuture(self._host().shard_add_encoded.remote(self.index, _chunk_argument(batch)))

    def save_snapshot(self, path: str) -> Future[int]:
        return RayFuture(self._host().shard_save_snapshot.remote(self.index, path))

    def load_snapshot(self, path: str, new_stream: list[int] | None = None) -> Future[None]:
        return RayFuture(self._host().shard_load_snapshot.remote(self.index, path, new_stream))

    def __repr__(self) -> str:
        return f"HostedShard({self.index})"


class _LearnerCall(RayFuture[T]):
    """A call on the learner actor: losing the actor is ``LearnerLost`` (it does not restart)."""

    def result(self) -> T:
        try:
            return super().result()
        except ACTOR_FAILURES as err:
            raise LearnerLost(f"the learner actor was lost ({_first_line(err)})") from None


def _first_line(err: BaseException) -> str:
    return f"{type(err).__name__}: {str(err).strip().splitlines()[0][:200] if str(err).strip() else ''}"


class LearnerGroupLost(LearnerLost):
    """A member of the learner group was lost; the others cannot step without it."""


class _GroupCall(RayFuture[T]):
    """One call on every learner of a group: waited on through rank 0's reference (the members run
    in lockstep, so rank 0 finishes last or fails with the others); ``result()`` is rank 0's
    answer, after every member's has come back without an error."""

    def __init__(self, refs: list[Any]) -> None:
        super().__init__(refs[0])
        self.refs = refs

    def result(self) -> T:
        answers, lost = [], []
        for rank, ref in enumerate(self.refs):
            try:
                answers.append(ray.get(ref))
            except Exception as err:  # a dead actor, or a survivor whose collective lost its peer
                lost.append(f"learner {rank}: {_first_line(err)}")
        if lost:
            raise LearnerGroupLost(f"the learner group lost a member ({'; '.join(lost)})")
        return answers[0]


class RayLearner:
    """The learner actor, or a group of them (``resources.learners``): every member trains and
    loads state; rank 0 publishes the weights and gives the state for checkpoints (the members'
    are identical)."""

    def __init__(self, actors: list[Any]) -> None:
        self.actors = actors
        self.actor = actors[0]

    def _all(self, calls: list[Any]) -> Future[Any]:
        return _LearnerCall(calls[0]) if len(calls) == 1 else _GroupCall(calls)

    def train(self, num_updates: int, *, progress: float) -> Future[dict[str, float]]:
        return self._all([a.train.remote(num_updates, progress=progress) for a in self.actors])

    def get_weights(self) -> Future[PolicyWeights]:
        return _LearnerCall(self.actor.get_weights.remote())

    def state_dict(self) -> Future[dict[str, Any]]:
        return _LearnerCall(self.actor.state_dict.remote())

    def load_state_dict(self, state: dict[str, Any]) -> Future[None]:
        return self._all([a.load_state_dict.remote(state) for a in self.actors])


class RayTask(Generic[TaskIn, TaskOut]):
    def __init__(self, actor: Any) -> None:
        self.actor = actor

    def run(self, task: TaskIn) -> Future[TaskOut]:
        return RayFuture(self.actor.run.remote(task))

    def close(self) -> None:
        ray.kill(self.actor, no_restart=True)


def actor_options(
    role: str, index: int, resources: ResourcesConfig, *, home_node: str | None = None
) -> dict[str, Any]:
    """Ray ``.options(...)`` for one actor of ``role`` ("rollout", "replay", "learner").

    Rollout actors restart forever and never retry a task (a lost chunk is resubmitted by the
    driver). Shards restart a few times (reloading their snapshot). The learner does not
    restart: a learner crash resumes from the checkpoint (``--resume``). Shards and the learner
    prefer the driver's node (``home_node``; soft), as Ape-X co-locates replay with the learner.
    """
    near_home = (
        {"scheduling_strategy": NodeAffinitySchedulingStrategy(node_id=home_node, soft=True)}
        if home_node
        else {}
    )
    if role == "rollout":
        # SPREAD: on a cluster, env stepping goes to different nodes (and a lost node takes fewer).
        return {"num_cpus": 1, "max_restarts": -1, "max_task_retries": 0, "scheduling_strategy": "SPREAD"}
    if role == "replay":
        return {
            "num_cpus": resources.replay_cpus,
            "max_restarts": REPLAY_SHARD_RESTARTS,
            "max_task_retries": 0,
            **near_home,
        }
    if role == "learner":
        options: dict[str, Any] = {"num_cpus": 1, "max_restarts": 0, **near_home}
        if resources.learner_device.startswith("cuda"):
            options["num_gpus"] = 1
        if resources.learner_resources:
            options["resources"] = dict(resources.learner_resources)
        return options
    raise ValueError(f"unknown actor role {role!r}")


# A learner group's collectives wait this long for a lost member before they fail (and joining
# waits this long for every member to start).
GROUP_TIMEOUT_S = 120.0


class RayBackend:
    failures = ACTOR_FAILURES
    train_calls_in_flight = 2  # the next call waits on the actor, so the learner never waits on the driver
    max_updates_per_train_call = MAX_UPDATES_PER_TRAIN_CALL
    workers_beside_learner = True

    def __init__(
        self,
        resources_cfg: ResourcesConfig,
        *,
        address: str | None = None,
        num_cpus: int | None = None,
        num_workers: int = 0,
        num_shards: int = 1,
    ) -> None:
        self.resources = resources_cfg
        self.placement: Placement | None = None
        # Every actor started here, so that release_actors() can end them: an actor lives while
        # any handle to it does, and on a shared cluster that can outlast the run by a GC cycle.
        self.actors: list[Any] = []
        # The driver mostly waits, so locally: the machine's cores plus one CPU for the learner.
        self._started = connect_ray(address, num_cpus=num_cpus or (os.cpu_count() or 1) + 1)
        self.home_node = ray.get_runtime_context().get_node_id()
        # With the run's shape known, reserve it up front: learner + shards packed on one node (the
        # `learner` node when there is one), rollouts spread; too little capacity fails fast.
        if num_workers > 0:
            try:
                self.placement = Placement.create(
                    resources_cfg, num_workers=num_workers, num_shards=num_shards
                )
            except BaseException:
                self.shutdown()
                raise

    def chunks_in_flight(self, rollout: RolloutConfig) -> int:
        return rollout.max_chunks_in_flight

    def actor_options(self, role: str, index: int) -> dict[str, Any]:
        options = actor_options(role, index, self.resources, home_node=self.home_node)
        if self.placement is not None:  # placement decides where; restart policy stays ours
            options.update(self.placement.actor_options(role, index))
        return options

    def start_actor(self, role: str, index: int, cls: type, /, *args: Any, **kwargs: Any) -> Any:
        """Actor ``index`` of ``role``: ``cls(*args, **kwargs)`` with that role's options (ActorHandle)."""
        # Concurrency groups are a class property in Ray (not an .options() key): an actor class
        # that has threads of its own names them in ``concurrency_groups``.
        groups = getattr(cls, "concurrency_groups", None)
        remote = ray.remote(concurrency_groups=groups) if groups else ray.remote  # type: ignore[call-overload]
        actor: Any = remote(cls).options(**self.actor_options(role, index)).remote(*args, **kwargs)
        self.actors.append(actor)
        return actor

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
    ) -> RayRollout:
        actor = self.start_actor(
            "rollout",
            worker_id,
            RolloutActor,
            env_cfg,
            train_cfg,
            hidden_sizes,
            seed=seed,
            gamma=gamma,
            worker_id=worker_id,
            safety=safety,
            envs=envs,
        )
        return RayRollout(actor, worker_id)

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
    ) -> RayShard | HostedShard:
        if self.resources.replay_in_learner:  # built in the learner's process by learner()
            spec = dict(capacity=capacity, obs_dim=obs_dim, act_dim=act_dim, seed=seed, limiter=limiter)
            return HostedShard(spec, index)
        # A shard Ray restarts on its own finds its last snapshot in the run's checkpoints.
        actor = self.start_actor(
            "replay",
            index,
            ReplayShardActor,
            capacity,
            obs_dim,
            act_dim,
            seed=seed,
            limiter=limiter,
            index=index,
            restore_dir=str(snapshot_dir),
        )
        return RayShard(actor, index)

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
    ) -> RayLearner:
        hosted = [shard for shard in shards if isinstance(shard, HostedShard)]
        actors = [shard.actor for shard in shards if isinstance(shard, RayShard)]
        if len(hosted) + len(actors) != len(shards) or (hosted and actors):
            kinds = sorted({type(shard).__name__ for shard in shards})
            raise TypeError(f"the Ray learner takes shard actors or hosted shards, not {kinds}")
        if learners > 1 and (hosted or len(actors) % learners):
            raise ValueError(f"{learners} learners split shard actors evenly, got {len(shards)} shards")
        # Every member is built with the same seed: the same initial weights and noise stream.
        members = [
            self.start_actor(
                "learner",
                rank,
                LearnerActor,
                cfg,
                obs_dim=obs_dim,
                act_dim=act_dim,
                device=device,
                seed=seed,
                torch_threads=torch_threads,
            )
            for rank in range(learners)
        ]
        try:
            self._wire_learners(members, hosted, actors)
        except ACTOR_FAILURES as err:
            raise LearnerLost(f"the learner actor was lost while starting ({_first_line(err)})") from None
        return RayLearner(members)

    def _wire_learners(self, members: list[Any], hosted: list[HostedShard], actors: list[Any]) -> None:
        """Group the members (more than one) and give them their shards."""
        learners = len(members)
        if learners > 1:  # they meet at rank 0's node; join_group returns once all have joined
            address = ray.get(members[0].free_address.remote())
            timeout = GROUP_TIMEOUT_S
            joins = [m.join_group.remote(address, r, learners, timeout) for r, m in enumerate(members)]
            ray.get(joins, timeout=GROUP_TIMEOUT_S)
        if hosted:  # the shards live in the learner's process and die with it (it does not restart)
            ray.get(members[0].host_shards.remote([shard.spec for shard in hosted]))
            for shard in hosted:
                shard.learner = members[0]
        else:  # each member samples its own slice of the shards itself, with prefetch
            per = len(actors) // learners
            ray.get([m.connect_shards.remote(actors[r * per : (r + 1) * per]) for r, m in enumerate(members)])

    def task_worker(self, make: Callable[[], TaskRunner[TaskIn, TaskOut]]) -> RayTask[TaskIn, TaskOut]:
        # Tasks are deterministic functions of their input: one lost with its actor is retried.
        options = {"num_cpus": 1, "max_restarts": -1, "max_task_retries": -1}
        actor = ray.remote(TaskActor).options(**options).remote(make)
        self.actors.append(actor)
        return RayTask(actor)

    def task_parallelism(self) -> int:
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def wait(self, futures: Sequence[Future[Any]], *, timeout: float | None) -> list[Future[Any]]:
        by_ref = {}
        for future in futures:
            if not isinstance(future, RayFuture):
                raise TypeError(f"RayBackend.wait got a {type(future).__name__}")
            by_ref[future.ref] = future
        if not by_ref:
            return []
        refs = list(by_ref)
        ready, _ = ray.wait(refs, num_returns=1, timeout=timeout)
        if ready:  # and whatever else has finished by now
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        return [by_ref[ref] for ref in ready]

    def kill(self, actor: Any, *, restart: bool = True) -> None:
        """Kill an actor (a handle's ``.actor``) as a crash would (tests, tools): Ray restarts it
        if its options allow."""
        ray.kill(actor, no_restart=not restart)

    def release_actors(self) -> None:
        """End every actor this backend started (a killed one is skipped): their CPUs are free on
        return to the next run on the same cluster, whoever still holds a handle."""
        actors, self.actors = self.actors, []
        if not ray.is_initialized():
            return
        for actor in actors:
            try:
                ray.kill(actor, no_restart=True)
            except ValueError:  # not an actor handle any more (Ray raises ValueError for those)
                pass

    def shutdown(self) -> None:
        self.release_actors()
        if self.placement is not None and ray.is_initialized():
            self.placement.remove()
            self.placement = None
        if self._started and ray.is_initialized():
            ray.shutdown()
        self._started = False
