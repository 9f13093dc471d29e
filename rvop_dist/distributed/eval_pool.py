"""Evaluation episodes on Ray: ``EpisodeWorker`` actors fed one task at a time.

``RayEpisodeExecutor`` is an ``EpisodeExecutor`` (``rvop_dist/eval/episodes.py``). As a context
manager it joins a cluster (``address="auto"`` or ``"HOST:PORT"``) or starts a private local Ray
(dashboard off) and stops what it started on exit; one Ray session serves every ``map`` call of
a command (a sweep evaluates several configs). Episodes are deterministic functions of their
seed, so a task lost with its actor (a node gone) is simply retried on the restarted actor.
"""

from __future__ import annotations

import os
from typing import Any, Iterator, Sequence

import ray

from rvop_dist.config import EnvConfig
from rvop_dist.distributed.ray_backend import connect_ray
from rvop_dist.eval.policies import PolicySpec
from rvop_dist.eval.episodes import EpisodeWorker, Result, Task


class RayEpisodeExecutor:
    def __init__(self, *, workers: int | None = None, address: str | None = None) -> None:
        self.address = address
        self.requested_workers = workers
        self._started = False

    def __enter__(self) -> "RayEpisodeExecutor":
        self._started = connect_ray(self.address, num_cpus=self.requested_workers or os.cpu_count() or 1)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._started and ray.is_initialized():
            ray.shutdown()
        self._started = False

    @property
    def workers(self) -> int:
        """Actors per ``map``: as asked, else one per CPU of the cluster."""
        return self.requested_workers or max(1, int(ray.cluster_resources().get("CPU", 1)))

    def map(self, env_cfg: EnvConfig, spec: PolicySpec, tasks: Sequence[Task]) -> Iterator[Result]:
        if not ray.is_initialized():
            raise RuntimeError("RayEpisodeExecutor.map outside its `with` block")
        remote_worker = ray.remote(EpisodeWorker).options(num_cpus=1, max_restarts=-1, max_task_retries=-1)
        actors = [remote_worker.remote(env_cfg, spec) for _ in range(min(self.workers, len(tasks)))]
        queue = list(reversed(tasks))  # pop() takes them in scene order
        running: dict[Any, Any] = {}  # ObjectRef -> actor
        try:
            for actor in actors:  # one task in flight per actor: a free actor takes the next
                if queue:
                    running[actor.run.remote(queue.pop())] = actor
            while running:
                [ready], _ = ray.wait(list(running), num_returns=1)
                actor = running.pop(ready)
                if queue:
                    running[actor.run.remote(queue.pop())] = actor
                yield ray.get(ready)
        finally:
            for actor in actors:
                ray.kill(actor, no_restart=True)
