"""What a training run reports, and where: the rows of ``metrics.csv`` and TensorBoard, the
progress bar, and the state behind them (rolling episode means, the learner's last metrics,
where the driver saw time go, what the safety filter did, lost workers and chunks, idle-evaluation
rounds). The driver's ``Bookkeeping`` feeds it events and the counters; it keeps no counter of
its own that a checkpoint would miss (``state_dict``)."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from rvop_dist.config import Config, idle_eval_scenes
from rvop_dist.safety_env import SafetyCounts, add_counts
from rvop_dist.train.counters import Counters
from rvop_dist.train.idle_eval import EvalRounds, EvalSlice, round_tasks
from rvop_dist.train.rollout import EpisodeStats, RolloutStats
from rvop_dist.train.schedule import curriculum_phase
from rvop_dist.train.sinks import CsvWriter, Fanout, TensorBoardWriter, trim_csv

log = logging.getLogger(__name__)


class EpisodeWindow:
    """Rolling means of the last ``size`` episodes for logging and the progress bar."""

    def __init__(self, size: int = 20) -> None:
        self.size = size
        self.items: list[EpisodeStats] = []

    def add(self, episodes: list[EpisodeStats]) -> None:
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


class RunMetrics:
    """The metric rows of a run (one every ``run.log_every_seconds``), its idle-evaluation rounds
    and its progress bar, for ``workers`` rollout workers."""

    def __init__(self, cfg: Config, run_dir: Path, *, workers: int) -> None:
        self.cfg, self.run_dir = cfg, run_dir
        self.last_metrics: dict[str, float] = {}
        self.train_metrics: dict[str, float] = {}
        self.worker_robot_steps_per_s = 0.0  # of the last chunk
        self.window = EpisodeWindow()
        # safety.in_training: what the filter did in the chunks since the last metrics row
        self.safety_counts = SafetyCounts(0, 0, 0.0)
        self.worker_chunks = [0] * workers
        self.worker_restarts = 0  # restarts seen: a worker's chunk from a new incarnation
        self.worker_lost_calls = 0  # calls lost with a worker (one restart can lose several)
        self.incarnations: dict[int, int] = {}  # worker -> incarnation of its last chunk (this segment)
        self.shard_failures = 0
        # Where the driver saw time go while it waited (cumulative seconds; tools/bench_dist.py).
        self.pace = {
            "time/learner_idle_s": 0.0,
            "time/rollout_held_s": 0.0,
            "time/learner_sample_wait_s": 0.0,
        }
        self.pace["time/idle_eval_s"] = 0.0  # rollout-worker compute spent on idle evaluation
        self.eval_rounds = EvalRounds(round_tasks(idle_eval_scenes(cfg.train), cfg.train.idle_eval_layouts))
        # The sinks open once the counters are known (``open``, after a resume's restore).
        self.csv: CsvWriter
        self.writer: Fanout
        self.bar: Any = None
        self._purge_step: int | None = None  # a resumed run: TensorBoard hides events from here on
        self._last_log = 0.0

    # ------------------------------------------------------------------ events

    def on_chunk(self, worker: int, stats: RolloutStats) -> None:
        self.worker_chunks[worker] += 1
        self.on_incarnation(worker, stats.incarnation)
        self.window.add(stats.episodes)
        if stats.safety is not None:
            self.safety_counts = add_counts(self.safety_counts, stats.safety)
        self.worker_robot_steps_per_s = stats.robot_transitions / max(stats.seconds, 1e-9)
        if self.bar is not None:
            self.bar.update(stats.env_steps)

    def on_incarnation(self, worker: int, incarnation: int) -> None:
        """A worker answered as ``incarnation``: a new one since its last answer is a restart."""
        if self.incarnations.setdefault(worker, incarnation) != incarnation:
            self.worker_restarts += 1
            self.incarnations[worker] = incarnation

    def on_wait(self, seconds: float, *, learner_idle: bool, rollout_held: bool) -> None:
        """The driver waited ``seconds`` with no train call queued / with a worker held back."""
        if learner_idle:
            self.pace["time/learner_idle_s"] += seconds
        if rollout_held:
            self.pace["time/rollout_held_s"] += seconds

    def on_train(self, metrics: dict[str, float]) -> None:
        """A train call's metrics, its update counts already taken out by the caller."""
        metrics = dict(metrics)
        self.pace["time/learner_sample_wait_s"] += metrics.pop("time/sample_wait_s", 0.0)
        metrics.pop("version", None)
        self.train_metrics = metrics

    def on_eval(self, evaluated: EvalSlice, counters: Counters, elapsed: Callable[[], float]) -> None:
        """A slice of idle evaluation; a completed round is written at once (``eval/*``), with the
        training clock (``elapsed``: seconds of training so far), so a milestone reads off one row."""
        self.pace["time/idle_eval_s"] += evaluated.seconds
        for summary in self.eval_rounds.add(evaluated.episodes):
            seconds = elapsed()
            summary |= {"eval/wall_seconds": seconds, "eval/updates": counters.updates}
            self.writer.write(counters.env_steps, summary)
            success = summary["eval/robot_success"]
            log.info(
                "idle evaluation round %d: held-out robot success %.3f at %d env steps, %d updates",
                summary["eval/rounds"],
                success,
                counters.env_steps,
                counters.updates,
            )
            for target in self.eval_rounds.new_milestones(success):
                log.info("milestone: held-out robot success >= %g after %.0f s of training", target, seconds)

    # ------------------------------------------------------------------ rows

    def due(self, *, force: bool = False) -> bool:
        """Time for the next row (``run.log_every_seconds`` since the last); True starts its clock."""
        now = time.monotonic()
        if not force and now - self._last_log < self.cfg.run.log_every_seconds:
            return False
        self._last_log = now
        return True

    def write_row(self, counters: Counters, elapsed: float) -> None:
        """One row of every metric at ``counters.env_steps``; ``elapsed``: seconds of training,
        summed over resumed segments."""
        c = counters
        metrics = {**self.window.metrics(), **self.train_metrics}
        metrics.update(
            {
                "time/env_steps": c.env_steps,
                "time/robot_transitions": c.robot_transitions,
                "time/updates": c.updates,
                "time/updates_skipped": c.skipped_updates,
                "time/episodes": c.episodes,
                "time/wall_seconds": elapsed,  # the training loop's, summed over resumed segments
                "curriculum/phase": curriculum_phase(self.cfg.train, c.env_steps, c.curriculum_phase),
                "time/robot_steps_per_s": c.robot_transitions / max(elapsed, 1e-9),
                "time/worker_robot_steps_per_s": self.worker_robot_steps_per_s,
                "workers/restarts": self.worker_restarts,
                "workers/lost_calls": self.worker_lost_calls,
                "workers/shard_failures": self.shard_failures,
                **self.pace,
            }
        )
        if self.cfg.safety.in_training:
            metrics.update(self._safety_metrics())
        self.writer.write(c.env_steps, metrics)
        self.last_metrics = metrics
        if self.bar is not None:
            self.bar.set_postfix(
                success=f"{metrics.get('charts/success_rate', math.nan):.2f}",
                ret=f"{metrics.get('charts/episode_return', math.nan):.1f}",
                upd=c.updates,
                rsps=f"{metrics['time/robot_steps_per_s']:.0f}",
                refresh=False,
            )

    def _safety_metrics(self) -> dict[str, float]:
        """As evaluation's ``safety_acted_rate`` / ``safety_mean_change``, over the chunks since
        the last row: the fraction of active robot-steps whose command the filter changed, and
        the mean |v_filtered - v_command| (m/s) of those."""
        steps, acted, change = self.safety_counts
        self.safety_counts = SafetyCounts(0, 0, 0.0)
        return {
            "safety/acted_rate": acted / steps if steps else 0.0,
            "safety/mean_change": change / acted if acted else 0.0,
        }

    # ------------------------------------------------------------------ sinks

    def open(self, counters: Counters) -> None:
        """metrics.csv, TensorBoard and the progress bar, from where the counters stand."""
        self.csv = CsvWriter(self.run_dir / "metrics.csv")
        self.writer = Fanout(self.csv, TensorBoardWriter(self.run_dir / "tb", purge_step=self._purge_step))
        self.bar = self._open_bar(counters.env_steps) if self.cfg.run.progress else None

    def _open_bar(self, env_steps: int) -> Any:
        from tqdm import tqdm

        return tqdm(
            total=self.cfg.train.total_env_steps,
            initial=env_steps,
            unit="step",
            dynamic_ncols=True,
            mininterval=1.0,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.writer.close()

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """What the rows need to go on as if the run never stopped (JSON); ``metrics_bytes``: how
        much of metrics.csv the checkpoint covers."""
        return {
            "worker_chunks": list(self.worker_chunks),
            "worker_restarts": self.worker_restarts,
            "worker_lost_calls": self.worker_lost_calls,
            "shard_failures": self.shard_failures,
            "pace": dict(self.pace),
            "eval_rounds": self.eval_rounds.state_dict(),
            "window": [asdict(e) for e in self.window.items],
            "train_metrics": dict(self.train_metrics),
            "metrics_bytes": self.csv.tell(),
        }

    def load_state_dict(self, state: dict[str, Any], *, env_steps: int) -> None:
        """Go on from a checkpoint taken at ``env_steps``: its state, and metrics.csv cut back to
        what it covered (the stopped or crashed process may have written rows after it)."""
        chunks = [int(n) for n in state["worker_chunks"]]
        self.worker_chunks = (chunks + [0] * len(self.worker_chunks))[: len(self.worker_chunks)]
        self.worker_restarts = int(state["worker_restarts"])
        self.worker_lost_calls = int(state.get("worker_lost_calls", 0))  # checkpoints before the counter
        self.shard_failures = int(state["shard_failures"])
        self.pace.update({k: float(v) for k, v in state["pace"].items()})
        self.eval_rounds.load_state_dict(state["eval_rounds"])
        self.window.items = [EpisodeStats(**e) for e in state["window"]]
        self.train_metrics = {k: float(v) for k, v in state["train_metrics"].items()}
        csv = self.run_dir / "metrics.csv"
        if not csv.is_file():  # deleted by hand: the run goes on, its metrics start again here
            log.warning(
                "%s is missing: it starts again at this checkpoint (%d env steps); the rows before are gone",
                csv,
                env_steps,
            )
        elif removed := trim_csv(csv, int(state["metrics_bytes"])):
            log.info("metrics.csv: removed %d rows written after the checkpoint", removed)
        self._purge_step = env_steps + 1
