"""RayBackend: the ``Backend`` of ``runner.py`` with every component a Ray actor.

Embedded mode (``address=None``) starts a private local Ray (dashboard off) and stops it in
``shutdown``; ``address="auto"`` or ``"HOST:PORT"`` joins a running cluster and only disconnects.
Per-role actor options come from ``actor_options(role, index)`` so that placement groups
(``placement.py``) can be plugged in there later.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Sequence

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from rvop_dist.config import ResourcesConfig
from rvop_dist.distributed.placement import Placement
from rvop_dist.distributed.actors import ACTOR_CLASSES, ACTOR_FAILURES

log = logging.getLogger(__name__)

REPLAY_SHARD_CPUS = 0  # shards mostly copy memory and wait (Ape-X: num_cpus=0); they never block a rollout
REPLAY_SHARD_RESTARTS = 3


def connect_ray(address: str | None, *, num_cpus: int) -> bool:
    """Join ``address`` ("auto" or "HOST:PORT"), or with None start a private local Ray of
    ``num_cpus`` CPUs with the dashboard off (``address="local"``: private even if another
    cluster is recorded in /tmp/ray). An already initialised Ray (a test fixture, a caller) is
    used as it is. True if this call started or joined Ray, i.e. the caller shuts it down."""
    if ray.is_initialized():
        log.info("using the already initialised Ray")
        return False
    if address is None:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, log_to_driver=True,
                 configure_logging=False, namespace="rvop-dist")
    else:
        ray.init(address=address, namespace="rvop-dist", configure_logging=False)
    return True


class RayHandle:
    """``Handle`` over a Ray actor: ``call`` returns ObjectRef(s). Picklable (for connect_shards)."""

    def __init__(self, actor: Any, role: str, index: int) -> None:
        self.actor, self.role, self.index = actor, role, index

    def call(self, method: str, *args: Any, num_returns: int = 1, **kwargs: Any) -> Any:
        fn = getattr(self.actor, method)
        if num_returns != 1:
            fn = fn.options(num_returns=num_returns)
        return fn.remote(*args, **kwargs)

    def __repr__(self) -> str:
        return f"RayHandle({self.role}[{self.index}])"


def actor_options(role: str, index: int, resources: ResourcesConfig, *, home_node: str | None = None) -> dict[str, Any]:
    """Ray ``.options(...)`` for one actor of ``role`` ("rollout", "replay", "learner").

    Rollout actors restart forever and never retry a task (a lost chunk is resubmitted by the
    driver). Shards restart a few times (reloading their snapshot). The learner does not
    restart: a learner crash resumes from the checkpoint (``--resume``). Shards and the learner
    prefer the driver's node (``home_node``; soft), as Ape-X co-locates replay with the learner.
    """
    near_home = (
        {"scheduling_strategy": NodeAffinitySchedulingStrategy(node_id=home_node, soft=True)} if home_node else {}
    )
    if role == "rollout":
        # SPREAD: on a cluster, env stepping goes to different nodes (and a lost node takes fewer).
        return {"num_cpus": 1, "max_restarts": -1, "max_task_retries": 0, "scheduling_strategy": "SPREAD"}
    if role == "replay":
        return {"num_cpus": REPLAY_SHARD_CPUS, "max_restarts": REPLAY_SHARD_RESTARTS, "max_task_retries": 0, **near_home}
    if role == "learner":
        options: dict[str, Any] = {"num_cpus": 1, "max_restarts": 0, **near_home}
        if resources.learner_device.startswith("cuda"):
            options["num_gpus"] = 1
        if resources.learner_resources:
            options["resources"] = dict(resources.learner_resources)
        return options
    raise ValueError(f"unknown actor role {role!r}")


class RayBackend:
    name = "ray"
    failure_types = ACTOR_FAILURES  # the runner treats these as "actor lost, Ray restarts it"

    def __init__(self, resources_cfg: ResourcesConfig, *, address: str | None = None,
                 num_cpus: int | None = None, num_workers: int = 0, num_shards: int = 1) -> None:
        self.resources = resources_cfg
        self.run_dir: Path | None = None
        self._started = False
        # The driver mostly waits, so locally: the machine's cores plus one CPU for the learner.
        self._started = connect_ray(address, num_cpus=num_cpus or (os.cpu_count() or 1) + 1)
        self.home_node = ray.get_runtime_context().get_node_id()
        # With the run's shape known, reserve it up front: learner + shards packed on one node (the
        # `learner` node when there is one), rollouts spread; too little capacity fails fast.
        self.placement: Placement | None = None
        if num_workers > 0:
            try:
                self.placement = Placement.create(resources_cfg, num_workers=num_workers, num_shards=num_shards)
            except BaseException:
                self.shutdown()
                raise

    def bind_run_dir(self, run_dir: Path) -> None:
        """Where restarted replay shards look for their last snapshot (the run's checkpoints)."""
        self.run_dir = Path(run_dir)

    def actor_options(self, role: str, index: int) -> dict[str, Any]:
        options = actor_options(role, index, self.resources, home_node=self.home_node)
        if self.placement is not None:  # placement decides where; restart policy stays ours
            options.update(self.placement.actor_options(role, index))
        return options

    def spawn(self, cls: type, *args: Any, role: str, index: int = 0, **kwargs: Any) -> RayHandle:
        actor_cls = ACTOR_CLASSES[role]
        if not issubclass(actor_cls, cls):
            raise TypeError(f"role {role!r} runs {actor_cls.__name__}, which does not extend {cls.__name__}")
        if role == "replay":
            kwargs = {**kwargs, "index": index, "restore_dir": str(self.run_dir) if self.run_dir else None}
        remote_cls = ray.remote(actor_cls).options(**self.actor_options(role, index))
        return RayHandle(remote_cls.remote(*args, **kwargs), role, index)

    def wait(self, futures: Sequence[Any], *, num_returns: int = 1, timeout: float | None = None) -> tuple[list, list]:
        if not futures:
            return [], []
        return ray.wait(list(futures), num_returns=min(num_returns, len(futures)), timeout=timeout)

    def get(self, future: Any) -> Any:
        return ray.get(future)

    def put(self, value: Any) -> Any:
        return ray.put(value)

    def kill(self, handle: RayHandle, *, restart: bool = True) -> None:
        """Kill an actor as a crash would (tests, tools): Ray restarts it if its options allow."""
        ray.kill(handle.actor, no_restart=not restart)

    def shutdown(self) -> None:
        if getattr(self, "placement", None) is not None and ray.is_initialized():
            self.placement.remove()
            self.placement = None
        if self._started and ray.is_initialized():
            ray.shutdown()
        self._started = False
