"""The driver's bookkeeping: the counters and the training clock, fed by the loop's events, with
three parts that each do one job: ``RunMetrics`` (metric rows, idle-evaluation rounds, the
progress bar), ``CurriculumGate`` (the success gate) and ``Checkpointer`` (checkpoint and resume).
It is where they meet: a checkpoint holds the counters and every part's state, a resume puts
them back, and the end of a run writes the last checkpoint, then the last row."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rvop_dist.config import Config
from rvop_dist.train.counters import Counters, RunSummary
from rvop_dist.train.curriculum_gate import CurriculumGate
from rvop_dist.train.idle_eval import EvalSlice
from rvop_dist.train.resume import Checkpointer
from rvop_dist.train.rollout import RolloutStats
from rvop_dist.train.run_metrics import RunMetrics

if TYPE_CHECKING:
    from rvop_dist.train.driver import Components

log = logging.getLogger(__name__)


class Bookkeeping:
    """Counters, the training clock, and the run's metrics, curriculum gate and checkpoints.

    ``failures``: the backend's errors for a lost actor (a final checkpoint that meets one keeps
    the previous checkpoint). ``on_checkpoint(folder)``: called after each checkpoint is written.
    """

    def __init__(
        self,
        cfg: Config,
        run_dir: Path,
        parts: Components,
        *,
        failures: tuple[type[BaseException], ...],
        on_checkpoint: Callable[[Path], None] | None = None,
    ) -> None:
        self.cfg, self.run_dir, self.failures = cfg, run_dir, failures
        self.counters = Counters(updates_per_transition=cfg.train.updates_per_transition)
        self.writing = False  # a checkpoint is being written (signals wait for it)
        self.metrics = RunMetrics(cfg, run_dir, workers=len(parts.workers))
        self.gate = CurriculumGate(cfg.train)
        self.checkpoints = Checkpointer(cfg, run_dir, parts, on_written=on_checkpoint, failures=failures)
        self._segment_start = time.monotonic()
        self._out_of_time_logged = False

    def summary(self, *, interrupted: bool) -> RunSummary:
        m = self.metrics
        return RunSummary(
            self.run_dir, self.counters, interrupted, m.last_metrics, list(m.worker_chunks), m.worker_restarts
        )

    # ------------------------------------------------------------------ events from the loop

    def on_chunk(self, worker: int, stats: RolloutStats) -> None:
        c = self.counters
        c.env_steps += stats.env_steps
        c.robot_transitions += stats.robot_transitions
        c.episodes += len(stats.episodes)
        self.metrics.on_chunk(worker, stats)
        self.gate.observe(c, stats.episodes)
        self.maybe_log()

    def on_wait(self, seconds: float, *, learner_idle: bool, rollout_held: bool) -> None:
        """The driver waited ``seconds`` with no train call queued / with a worker held back."""
        self.metrics.on_wait(seconds, learner_idle=learner_idle, rollout_held=rollout_held)

    def on_eval(self, evaluated: EvalSlice) -> None:
        """A slice of idle evaluation; a completed round is written at once (``eval/*``)."""
        self.metrics.on_eval(evaluated, self.counters, self.elapsed)

    def on_train(self, metrics: dict[str, float]) -> None:
        metrics = dict(metrics)
        self.counters.updates += int(metrics.pop("updates", 0))
        self.counters.skipped_updates += int(metrics.pop("updates_skipped", 0))
        self.metrics.on_train(metrics)
        self.maybe_log()

    def on_incarnation(self, worker: int, incarnation: int) -> None:
        """Worker ``worker`` answered as ``incarnation`` (a new one: it was restarted)."""
        self.metrics.on_incarnation(worker, incarnation)

    def on_worker_lost(self) -> None:
        """A rollout worker lost a call (its actor crashed or its node went away)."""
        self.metrics.worker_lost_calls += 1

    def on_shard_failure(self) -> None:
        """A replay shard lost a chunk."""
        self.metrics.shard_failures += 1

    def maybe_log(self, force: bool = False) -> None:
        if self.metrics.due(force=force):
            self.metrics.write_row(self.counters, self.elapsed())

    # ------------------------------------------------------------------ the training clock

    def elapsed(self) -> float:
        """Seconds of training, summed over the segments of a resumed run."""
        return self.counters.wall_seconds + (time.monotonic() - self._segment_start)

    def out_of_time(self) -> bool:
        """``train.max_training_hours`` has passed (the loop then ends like a stop, but finished)."""
        hours = self.cfg.train.max_training_hours
        if hours is None or self.elapsed() < hours * 3600:
            return False
        if not self._out_of_time_logged:
            self._out_of_time_logged = True
            log.info("train.max_training_hours=%g reached: final checkpoint, then stop", hours)
        return True

    # ------------------------------------------------------------------ resume / checkpoint

    def restore(self) -> dict[str, Any] | None:
        """Continue from the latest checkpoint: learner, replay, workers, counters and this
        bookkeeping; returns the training loop's saved state (None: no checkpoint yet)."""
        restored = self.checkpoints.restore()
        if restored is None:
            return None
        self.counters, driver = restored.counters, restored.driver
        self.gate.load_state_dict(driver["gate"])
        self.metrics.load_state_dict(driver, env_steps=self.counters.env_steps)
        log.info("resumed from %s at %s", restored.folder, self.counters)
        return driver["loop"]

    def open_sinks(self) -> None:
        """metrics.csv, TensorBoard and the progress bar, from where the counters stand."""
        self.metrics.open(self.counters)

    def checkpoint_due(self) -> bool:
        return self.checkpoints.due()

    def checkpoint(self, loop: dict[str, Any]) -> Path:
        """Write a checkpoint; the caller has drained the loop (nothing in flight)."""
        self.writing = True
        try:
            return self._write_checkpoint(loop)
        finally:
            self.writing = False

    def _write_checkpoint(self, loop: dict[str, Any]) -> Path:
        self.counters.wall_seconds += time.monotonic() - self._segment_start
        self._segment_start = time.monotonic()
        return self.checkpoints.write(self.counters, lambda: self._driver_state(loop))

    def _driver_state(self, loop: dict[str, Any]) -> dict[str, Any]:
        """What the driver needs to go on as if never stopped (JSON): every part's and the loop's."""
        return {**self.metrics.state_dict(), "gate": self.gate.state_dict(), "loop": loop}

    def close(self, loop: dict[str, Any] | None, *, say_kept: bool = True) -> None:
        """The final checkpoint (``loop``: the loop's state, drained), then the last metrics row
        (after the checkpoint, so a resume trims it). ``loop`` None: the run was stopped at once
        or failed; the last checkpoint written stays the one to resume from (logged, unless
        ``say_kept`` is False: the caller's error says it)."""
        try:
            if loop is not None:
                try:
                    self.checkpoint(loop)
                except self.failures as err:  # e.g. the learner died: keep the previous checkpoint
                    log.error("final checkpoint failed (%s); --resume continues from the previous one", err)
            elif say_kept:
                self.checkpoints.say_what_was_kept()
            self.maybe_log(force=True)
        finally:
            self.metrics.close()
