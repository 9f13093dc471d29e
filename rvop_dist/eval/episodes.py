"""Evaluation runner: episodes -> ``EpisodeRecord`` -> per-scene metric rows.

* Episode ``k`` of a scene runs on ``protocol.episode_seed(seed, scene, k)``, so results do not
  depend on which worker ran which episode or on the scene order.
* ``run_episode``: one episode to its end (``rvop_dist.eval_episode.EpisodeSteps``: until every
  robot has reached its goal or the time limit), recorded.
* ``run_episodes``: many (scene, k) tasks on the task workers of a ``Backend`` (the one training
  uses): ``LocalBackend`` (in this process, or spawned processes) or ``RayBackend`` (actors; the
  CLI chooses it). Every worker builds its env and policy once; results do not depend on the
  backend (seeds are per task).
* ``evaluate``: scenes x episodes -> one row per scene (``metrics.aggregate`` plus labels).
"""

from __future__ import annotations

import functools
import itertools
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rvop_dist.config import EnvConfig, UserError
from rvop_dist.env import MultiRobotEnv, StepInfo
from rvop_dist.eval.metrics import EpisodeRecord, aggregate, episode_metrics
from rvop_dist.eval.policies import PolicySpec
from rvop_dist.eval_episode import EpisodeSteps, Policy, needs_observation
from rvop_dist.protocol import episode_seed
from rvop_dist.safety_env import SafetyCounts
from rvop_dist.train.backend import Backend, Future, LocalBackend, TaskHandle


@dataclass
class Trajectory:
    """An episode with what rendering needs beyond ``EpisodeRecord``: headings (T+1, N) rad."""

    record: EpisodeRecord
    headings: npt.NDArray[np.float64]
    layout: Any  # SceneLayout


class _Trace:
    """The states of an episode from its start: positions, velocities, headings, contacts, arrivals."""

    def __init__(self, env: MultiRobotEnv) -> None:
        self.env = env
        sim, n, limit = env.sim, env.num_robots, env.cfg.max_steps
        self.positions = np.empty((limit + 1, n, 2))
        self.velocities = np.empty((limit + 1, n, 2))
        self.headings = np.empty((limit + 1, n))
        self.collided = np.zeros((limit, n), dtype=bool)
        self.reached_step = np.full(n, -1, dtype=np.int64)
        self.positions[0], self.velocities[0], self.headings[0] = sim.positions, sim.velocities, sim.headings

    def add(self, info: StepInfo) -> None:
        sim, t = self.env.sim, self.env.steps
        self.positions[t], self.velocities[t], self.headings[t] = sim.positions, sim.velocities, sim.headings
        self.collided[t - 1] = info.collided
        self.reached_step[info.just_reached] = t

    def trajectory(self, safety: SafetyCounts | None) -> Trajectory:
        env = self.env
        assert env.layout is not None  # set by reset()
        t = env.steps
        record = EpisodeRecord(
            positions=self.positions[: t + 1],
            velocities=self.velocities[: t + 1],
            collided=self.collided[:t],
            reached_step=self.reached_step.copy(),
            goals=env.goals.copy(),
            dt=1.0 / env.cfg.control.hz,
            max_speed=env.cfg.robot.max_speed,
            time_limit_steps=env.cfg.max_steps,
            obstacles=env.layout.obstacles,
            safety=safety,
        )
        return Trajectory(record=record, headings=self.headings[: t + 1], layout=env.layout)


def run_episode(env: MultiRobotEnv, policy: Policy, *, scene: str, seed: int) -> Trajectory:
    """One episode of ``scene`` (layout from ``seed``) to its end (``EpisodeSteps``), recorded.
    World frame, metres, seconds."""
    episode = EpisodeSteps.start(env, policy, scene=scene, seed=seed)
    trace = _Trace(env)
    episode.run(on_step=trace.add)
    return trace.trajectory(safety=getattr(policy, "counts", None))  # a SafetyFilteredPolicy's


# --------------------------------------------------------------------------- parallel episodes

Task = tuple[str, int, int]  # (scene, k, seed)
Result = tuple[str, int, EpisodeRecord, float]  # (scene, k, record, compute seconds)


class EpisodeWorker:
    """Builds its env and policy once, then runs tasks: in this process, in a spawned process or
    as a Ray actor (a ``Backend`` task worker)."""

    def __init__(self, env_cfg: EnvConfig, spec: PolicySpec) -> None:
        self.policy = spec.build(env_cfg)
        self.env = MultiRobotEnv(env_cfg, observe=needs_observation(self.policy))

    def run(self, task: Task) -> Result:
        scene, k, seed = task
        start = time.perf_counter()
        record = run_episode(self.env, self.policy, scene=scene, seed=seed).record
        return scene, k, record, time.perf_counter() - start


def run_episodes(
    env_cfg: EnvConfig,
    spec: PolicySpec,
    tasks: Iterable[Task],
    *,
    workers: int | None = None,
    backend: Backend | None = None,
) -> Iterator[Result]:
    """Yield (scene, k, record, compute seconds) for every task, in completion order, on ``workers``
    task workers of ``backend`` (default: ``LocalBackend``, in this process or ``workers`` spawned
    processes; workers default: the backend's parallelism). One task in flight per worker. Tasks
    are drawn from ``tasks`` as workers free up, so a generator is never listed in full."""
    backend = backend or LocalBackend(processes=workers or 1)
    queue = iter(tasks)
    first = list(itertools.islice(queue, workers or backend.task_parallelism()))
    if not first:
        return
    make = functools.partial(EpisodeWorker, env_cfg, spec)
    handles = [backend.task_worker(make) for _ in first]  # no more workers than tasks
    running: dict[Future[Result], TaskHandle[Task, Result]] = {}
    try:
        for handle, task in zip(handles, first, strict=True):
            running[handle.run(task)] = handle
        while running:
            for future in backend.wait(list(running), timeout=None):
                handle = running.pop(future)
                result = future.result()
                following = next(queue, None)
                if following is not None:  # a free worker takes the next task
                    running[handle.run(following)] = handle
                yield result
    finally:
        for handle in handles:
            handle.close()


EPISODE_BYTES = 2_000  # at the least, what one episode keeps until its scene is done: its row and metrics


def check_episode_memory(episodes: int, scenes: int) -> None:
    """UserError, with the figure, when the episodes' results alone cannot fit in this machine's
    memory: a scene's rows are kept until its last episode is in (99999999999999999999 once grew
    until the process was killed)."""
    need = episodes * EPISODE_BYTES
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > have:
        raise UserError(
            f"--episodes {episodes}: a scene's {episodes} episode results need at least {need / 1e9:.3g} GB "
            f"({EPISODE_BYTES} bytes each) until the scene is done, more than this machine's "
            f"{have / 1e9:.3g} GB of memory ({scenes} scene(s) to run); use fewer episodes"
        )


def _progress(items: Iterable, total: int, desc: str, enabled: bool) -> Iterable:
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, total=total, desc=desc, file=sys.stderr, smoothing=0.1)


def _scene_rows(
    scene: str,
    records: Sequence[EpisodeRecord],
    *,
    base: dict[str, Any],
    seed: int,
    radius: float,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The aggregate row of one scene and its per-episode rows (records in episode order k)."""
    row = {**base, **aggregate(records, robot_radius=radius, seed=seed)}
    episode_rows = []
    for k, rec in enumerate(records):
        m = episode_metrics(rec, radius)
        episode_rows.append(
            {
                "scene": scene,
                **{key: v for key, v in base.items() if key.startswith("sweep_")},
                "k": k,
                "seed": episode_seed(seed, scene, k),
                "num_robots": rec.num_robots,
                "steps": rec.num_steps,
                "robot_success": float(np.mean(m["success"])),
                "arrived": float(np.mean(m["arrived"])),
                "collided": float(np.mean(m["collided"])),
                "episode_success": bool(m["episode_success"]),
                "episode_collision": bool(m["episode_collision"]),
                "episode_time": float(m["episode_time"]),
                "min_separation": float(np.min(m["min_separation"])),
            }
        )
    return row, episode_rows


def evaluate(
    env_cfg: EnvConfig,
    spec: PolicySpec,
    scenes: Sequence[str],
    *,
    episodes: int,
    seed: int,
    workers: int | None = None,
    progress: bool = True,
    labels: dict[str, Any] | None = None,
    on_scene: Callable[[dict[str, Any], list[dict[str, Any]]], None] | None = None,
    backend: Backend | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Evaluate ``episodes`` episodes of each scene.

    Returns (scene_rows, episode_rows): one dict per scene (``aggregate`` metrics, plus scene,
    ``labels``, policy, control_hz, added_mass, episodes, seed and compute_seconds, the episode
    compute time summed over workers), and one per episode (scene, k, seed and episode-level
    scalars), both in the order of ``scenes`` / k. ``on_scene(row)`` is called as soon as a scene's
    last episode is in (tasks run in scene order), with the scene's episode rows, so a long run
    reports (and the CLI saves) partial results.
    """
    check_episode_memory(episodes, len(scenes))
    tasks = ((s, k, episode_seed(seed, s, k)) for s in scenes for k in range(episodes))  # streamed
    pending: dict[str, dict[int, EpisodeRecord]] = {s: {} for s in scenes}
    compute = {s: 0.0 for s in scenes}
    done: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    stream = run_episodes(env_cfg, spec, tasks, workers=workers, backend=backend)
    for scene, k, record, seconds in _progress(stream, len(scenes) * episodes, "eval episodes", progress):
        pending[scene][k] = record
        compute[scene] += seconds
        if len(pending[scene]) < episodes:
            continue
        finished = pending.pop(scene)  # frees the trajectories once aggregated
        records = [finished[j] for j in range(episodes)]
        base = {
            "scene": scene,
            **(labels or {}),
            "policy": spec.label,
            "control_hz": env_cfg.control.hz,
            "added_mass": env_cfg.robot.added_mass,
            "episodes": episodes,
            "seed": seed,
        }
        row, episode_rows = _scene_rows(scene, records, base=base, seed=seed, radius=env_cfg.robot.radius)
        row["compute_seconds"] = compute[scene]
        done[scene] = (row, episode_rows)
        if on_scene is not None:
            on_scene(row, episode_rows)
    return [done[s][0] for s in scenes], [e for s in scenes for e in done[s][1]]
