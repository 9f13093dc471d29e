"""The single driver loop, written once against a Backend (local or Ray).

collect (rollout workers) -> add (replay shards, routed worker -> shard without passing through
the driver in Ray mode) -> train (learner, samples the shards) -> publish weights (one put per
version) -> workers pull. Counters, logging, checkpoints and the progress bar live here.
"""

from __future__ import annotations

import logging
import math
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvop_dist.train.backend import Backend
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from rvop_dist.config import Config
from rvop_dist.train.learner_loop import LearnerLoop
from rvop_dist.train.sinks import CsvWriter, Fanout, TensorBoardWriter
from rvop_dist.train.shard import RateLimiter, ReplayShard
from rvop_dist.train.rollout import RolloutStats, RolloutWorker
from rvop_dist.train.run_dir import start_run_dir
from rvop_dist.train.schedule import updates_due

log = logging.getLogger(__name__)

# Distributed mode: at most this many updates per learner call, so weights are published (and
# Ctrl-C is answered) at least this often. The local mode runs the exact schedule in one call.
MAX_UPDATES_PER_TRAIN_CALL = 64
ROBOTS_PER_STEP_ESTIMATE = 20  # curriculum scenes hold 4-30 robots


@dataclass
class Counters:
    env_steps: int = 0  # control steps, summed over workers
    robot_transitions: int = 0  # rows inserted into replay
    updates: int = 0
    episodes: int = 0
    wall_seconds: float = 0.0  # summed over resumed segments

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class RunSummary:
    run_dir: Path
    counters: Counters
    interrupted: bool = False
    last_metrics: dict[str, float] = field(default_factory=dict)
    worker_chunks: list[int] = field(default_factory=list)  # chunks counted per rollout worker
    worker_restarts: int = 0  # lost collect calls (actor crashed or its node went away)


class _EpisodeWindow:
    """Rolling means of the last ``size`` episodes for logging and the progress bar."""

    def __init__(self, size: int = 20) -> None:
        self.size = size
        self.items: list = []

    def add(self, episodes: list) -> None:
        self.items = (self.items + episodes)[-self.size :]

    def metrics(self) -> dict[str, float]:
        if not self.items:
            return {}
        out = {
            "charts/episode_return": float(np.mean([e.episode_return for e in self.items])),
            "charts/success_rate": float(np.mean([e.success_rate for e in self.items])),
            "charts/arrival_rate": float(np.mean([e.arrival_rate for e in self.items])),
            "charts/collision_rate": float(np.mean([e.collision_rate for e in self.items])),
            "charts/episode_steps": float(np.mean([e.steps for e in self.items])),
        }
        for term in self.items[-1].reward_terms:
            out[f"reward/{term}"] = float(np.mean([e.reward_terms[term] for e in self.items]))
        return out


def run(cfg: Config, backend: Backend, *, resume: bool = False, stop: threading.Event | None = None) -> RunSummary:
    """Train until ``cfg.train.total_env_steps``; Ctrl-C stops cleanly with a final checkpoint.

    ``stop``: setting this event from another thread stops the run the same way as Ctrl-C.
    """
    run_dir = start_run_dir(cfg, resume=resume).run_dir  # refuses a used folder; checks a resume first
    trainer = _Trainer(cfg, backend, run_dir, stop=stop)
    if resume:
        trainer.restore()
    try:
        trainer.loop()
    except KeyboardInterrupt:
        log.warning("interrupted: writing a final checkpoint")
        trainer.interrupted = True
    finally:
        trainer.close()
    return RunSummary(run_dir, trainer.counters, trainer.interrupted, trainer.last_metrics,
                      list(trainer.worker_chunks), trainer.worker_restarts)


class _Trainer:
    def __init__(self, cfg: Config, backend: Backend, run_dir: Path, *, stop: threading.Event | None = None) -> None:
        self.cfg, self.backend, self.run_dir, self.stop = cfg, backend, run_dir, stop
        self.counters = Counters()
        self.interrupted = False
        self.last_metrics: dict[str, float] = {}
        self.window = _EpisodeWindow()
        seeds = np.random.SeedSequence(cfg.run.seed)
        learner_seed, shard_seeds = seeds.spawn(2)
        obs_dim, act_dim = cfg.env.obs.obs_dim, 2
        num_workers = max(1, cfg.rollout.num_workers)
        num_shards = cfg.replay.num_shards
        # A backend whose shards can restart on their own learns where the snapshots are.
        if hasattr(backend, "bind_run_dir"):
            backend.bind_run_dir(run_dir)
        self._failures: tuple[type[BaseException], ...] = tuple(getattr(backend, "failure_types", ()))
        self.worker_chunks = [0] * num_workers
        self.worker_restarts = 0
        self.shard_failures = 0
        self._weights_ref: Any = None
        self.workers = [
            backend.spawn(
                RolloutWorker, cfg.env, cfg.train, cfg.sac.network_sizes,
                seed=cfg.run.seed, worker_id=i, role="rollout", index=i,
            )
            for i in range(num_workers)
        ]
        limiter = RateLimiter(
            samples_per_insert=cfg.replay.samples_per_insert or cfg.sac.batch_size * cfg.train.updates_per_transition,
            tolerance=cfg.replay.rate_tolerance,
            min_size=max(cfg.sac.batch_size, 1),
        ) if backend.name != "local" else None  # locally the schedule is exact; no limiter needed
        self.shards = [
            backend.spawn(
                ReplayShard, cfg.replay.capacity // num_shards, obs_dim, act_dim,
                seed=int(shard_seeds.generate_state(1)[0]) + j, limiter=limiter, role="replay", index=j,
            )
            for j in range(num_shards)
        ]
        # The linear LR schedule needs a horizon in updates before robot counts are known.
        total_updates = int(cfg.train.total_env_steps * ROBOTS_PER_STEP_ESTIMATE * cfg.train.updates_per_transition)
        self.learner = backend.spawn(
            LearnerLoop, cfg.sac, obs_dim=obs_dim, act_dim=act_dim, device=cfg.resources.learner_device,
            seed=int(learner_seed.generate_state(1)[0]), total_updates=total_updates,
            torch_threads=cfg.resources.torch_threads, role="learner",
        )
        if backend.name == "local":
            self.learner.call("set_sampler", _local_sampler(self.shards))
        else:  # the learner actor samples the shard actors itself, with prefetch (actors.py)
            backend.get(self.learner.call("connect_shards", self.shards))
        self.writer = Fanout(CsvWriter(run_dir / "metrics.csv"), TensorBoardWriter(run_dir / "tb"))
        self._bar = None
        self._segment_start = time.monotonic()
        self._last_checkpoint = time.monotonic()
        self._last_log = 0.0
        log.info("run %s: %d rollout worker(s), %d replay shard(s), backend %s, git %s",
                 run_dir, num_workers, num_shards, backend.name, _git_sha())

    # ------------------------------------------------------------------ resume / checkpoint

    def restore(self) -> None:
        if latest_checkpoint(self.run_dir) is None:
            log.warning("--resume: no checkpoint in %s yet, starting fresh", self.run_dir)
            return
        state, counters = load_checkpoint(self.run_dir)
        self.backend.get(self.learner.call("load_state_dict", state))
        self.counters = Counters(**counters["counters"])
        folder = latest_checkpoint(self.run_dir)
        for j, shard in enumerate(self.shards):
            snapshot = folder / f"replay-{j}.arrow"
            if snapshot.is_file():
                self.backend.get(shard.call("load_snapshot", str(snapshot)))
        log.info("resumed from %s at %s", folder, self.counters)

    def checkpoint(self) -> Path:
        self.counters.wall_seconds += time.monotonic() - self._segment_start
        self._segment_start = time.monotonic()
        state = self.backend.get(self.learner.call("state_dict"))

        def write_replay(folder: Path) -> None:
            if self.cfg.replay.snapshot:
                refs = [s.call("save_snapshot", str(folder / f"replay-{j}.arrow")) for j, s in enumerate(self.shards)]
                for ref in refs:
                    self.backend.get(ref)

        path = save_checkpoint(self.run_dir, learner_state=state,
                               counters={"counters": self.counters.as_dict(), **self.counters.as_dict()},
                               write_replay=write_replay)
        self._last_checkpoint = time.monotonic()
        log.info("checkpoint %s", path)
        return path

    # ------------------------------------------------------------------ main loop

    def loop(self) -> None:
        cfg, backend = self.cfg, self.backend
        total = cfg.train.total_env_steps
        in_flight_per_worker = 1 if backend.name == "local" else cfg.rollout.max_chunks_in_flight
        self._open_bar()
        self._publish_weights()
        inflight: dict[Any, tuple[int, Any]] = {}  # stats ref -> (worker, shard-add ref)
        submitted = self.counters.env_steps
        ready_workers = [i for i in range(len(self.workers)) for _ in range(in_flight_per_worker)]
        throttled: list[int] = []
        train_ref = None
        while True:
            if self.stop is not None and self.stop.is_set():
                raise KeyboardInterrupt
            while ready_workers and submitted < total:
                i = ready_workers.pop(0)
                batch_ref, stats_ref = self.workers[i].call(
                    "collect", cfg.rollout.steps_per_chunk, env_steps_so_far=submitted, num_returns=2
                )
                submitted += cfg.rollout.steps_per_chunk
                # The batch goes worker -> shard directly; the driver only sees the small stats.
                inflight[stats_ref] = (i, self.shards[i % len(self.shards)].call("add", batch_ref))
            if not inflight and train_ref is None:
                break
            if inflight:
                done, _ = backend.wait(list(inflight), num_returns=1, timeout=1.0)
                for ref in done:
                    i, add_ref = inflight.pop(ref)
                    try:
                        stats = backend.get(ref)
                    except self._failures as err:  # worker lost: Ray restarts it, resubmit there
                        submitted -= cfg.rollout.steps_per_chunk
                        self._on_worker_lost(i, err)
                        ready_workers.append(i)
                        continue
                    self.worker_chunks[i] += 1
                    self._on_chunk(stats)
                    (throttled if self._add_result(add_ref) else ready_workers).append(i)
            if train_ref is not None:
                done, _ = backend.wait([train_ref], num_returns=1, timeout=0.0 if inflight else 5.0)
                if done:
                    self._on_train(backend.get(train_ref))
                    train_ref = None
            if train_ref is None:
                due = updates_due(cfg.train, env_steps=self.counters.env_steps,
                                  transitions=self.counters.robot_transitions, updates_done=self.counters.updates)
                if backend.name != "local":
                    due = min(due, MAX_UPDATES_PER_TRAIN_CALL)
                if due > 0:
                    train_ref = self.learner.call("train", due)
                # Throttled workers wait only while the learner is catching up.
                ready_workers += throttled if train_ref is None else []
                throttled = throttled if train_ref is not None else []
            if time.monotonic() - self._last_checkpoint > cfg.run.checkpoint_minutes * 60:
                self.checkpoint()

    def _on_worker_lost(self, i: int, err: BaseException) -> None:
        self.worker_restarts += 1
        log.warning("rollout worker %d lost its chunk (%s); resubmitting with the latest weights",
                    i, type(err).__name__)
        if self._weights_ref is not None:  # queued before the next collect on the restarted actor
            self.workers[i].call("set_weights", self._weights_ref)

    def _add_result(self, add_ref: Any) -> bool:
        """The shard's throttle flag; a dead shard loses that chunk (it restarts from its snapshot)."""
        try:
            return bool(self.backend.get(add_ref))
        except self._failures as err:
            self.shard_failures += 1
            log.warning("replay shard lost a chunk (%s); it restarts from its last snapshot", type(err).__name__)
            return False

    def _on_chunk(self, stats: RolloutStats) -> None:
        c = self.counters
        c.env_steps += stats.env_steps
        c.robot_transitions += stats.robot_transitions
        c.episodes += len(stats.episodes)
        self.window.add(stats.episodes)
        self._chunk_rate = stats.robot_transitions / max(stats.seconds, 1e-9)
        if self._bar is not None:
            self._bar.update(stats.env_steps)
        self._maybe_log()

    def _on_train(self, metrics: dict[str, float]) -> None:
        self.counters.updates += int(metrics.pop("updates", 0))
        metrics.pop("version", None)
        self._train_metrics = metrics
        self._publish_weights()
        self._maybe_log()

    def _publish_weights(self) -> None:
        # One put per version: the same reference goes to every worker.
        weights_ref = self.learner.call("get_weights")
        self._weights_ref = weights_ref  # kept to re-send to a restarted worker
        for worker in self.workers:
            worker.call("set_weights", weights_ref)

    def _maybe_log(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_log < self.cfg.run.log_every_seconds:
            return
        self._last_log = now
        c = self.counters
        elapsed = c.wall_seconds + (now - self._segment_start)
        metrics = {**self.window.metrics(), **getattr(self, "_train_metrics", {})}
        metrics.update({
            "time/env_steps": c.env_steps,
            "time/robot_transitions": c.robot_transitions,
            "time/updates": c.updates,
            "time/episodes": c.episodes,
            "time/robot_steps_per_s": c.robot_transitions / max(elapsed, 1e-9),
            "time/worker_robot_steps_per_s": getattr(self, "_chunk_rate", 0.0),
            "workers/restarts": self.worker_restarts,
            "workers/shard_failures": self.shard_failures,
        })
        self.writer.write(c.env_steps, metrics)
        self.last_metrics = metrics
        if self._bar is not None:
            self._bar.set_postfix(
                success=f"{metrics.get('charts/success_rate', math.nan):.2f}",
                ret=f"{metrics.get('charts/episode_return', math.nan):.1f}",
                upd=c.updates,
                rsps=f"{metrics['time/robot_steps_per_s']:.0f}",
                refresh=False,
            )

    def _open_bar(self) -> None:
        if not self.cfg.run.progress:
            return
        from tqdm import tqdm

        self._bar = tqdm(total=self.cfg.train.total_env_steps, initial=self.counters.env_steps,
                         unit="step", dynamic_ncols=True, mininterval=1.0)

    def close(self) -> None:
        try:
            self._maybe_log(force=True)
            try:
                self.checkpoint()
            except self._failures as err:  # e.g. the learner died: keep the previous checkpoint
                log.error("final checkpoint failed (%s); --resume continues from the previous one", err)
        finally:
            if self._bar is not None:
                self._bar.close()
            self.writer.close()


def _local_sampler(shards: list):
    from rvop_dist.train.learner_loop import shard_sampler

    return shard_sampler([s.obj for s in shards])


def _git_sha() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              timeout=5, cwd=Path(__file__).parent).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
