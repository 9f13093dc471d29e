"""Checkpoint and resume for the driver: what goes into a checkpoint of a running training run
(the learner, every rollout worker, the replay snapshots, the counters and the driver's state)
and how a resumed run puts each part back. The file format is ``checkpoint.py``'s."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from rvop_dist.config import Config
from rvop_dist.train.backend import Future
from rvop_dist.train.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    load_workers,
    save_checkpoint,
)
from rvop_dist.train.counters import Counters
from rvop_dist.train.rollout import fresh_stream_state
from rvop_dist.train.run_dir import fork_new_streams

if TYPE_CHECKING:
    from rvop_dist.train.driver import Components

log = logging.getLogger(__name__)

T = TypeVar("T")
# How long a checkpoint waits for a rollout worker or shard that Ray is restarting.
RESTART_WAIT_S = 120.0


@dataclass
class Restored:
    """A checkpoint put back into the learner, replay and workers: its folder, counters and the
    driver's saved state (for the driver's own parts)."""

    folder: Path
    counters: Counters
    driver: dict[str, Any]


class Checkpointer:
    """Writes a run's checkpoints every ``run.checkpoint_minutes`` and restores a run from its
    latest. ``on_written(folder)``: called once each checkpoint is complete (a check or an audit)."""

    def __init__(
        self,
        cfg: Config,
        run_dir: Path,
        parts: Components,
        *,
        on_written: Callable[[Path], None] | None = None,
        failures: tuple[type[BaseException], ...] = (),
    ) -> None:
        self.cfg, self.run_dir, self.parts, self.on_written = cfg, run_dir, parts, on_written
        self.failures = failures  # the backend's "actor lost" errors
        self._last = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self._last > self.cfg.run.checkpoint_minutes * 60

    def write(self, counters: Counters, driver: Callable[[], dict[str, Any]]) -> Path:
        """A checkpoint of the run as it stands (the caller has drained the loop: nothing in
        flight). ``driver()``: the driver's state, asked once the learner and workers answered.

        A rollout worker or shard that dies meanwhile is asked again once Ray has restarted it
        (a restarted worker gives its new state; a restarted shard its snapshot's rows, and the
        rows it lost are counted in ``counters.replay_rows_lost``)."""
        parts = self.parts
        state = parts.learner.state_dict().result()  # the learner does not restart: no retry
        workers = [
            self._ask(f"rollout worker {i}", worker.state_dict) for i, worker in enumerate(parts.workers)
        ]

        def write_replay(folder: Path) -> None:
            if not self.cfg.replay.snapshot:
                return
            held = 0
            for j, shard in enumerate(parts.shards):
                path = str(folder / f"replay-{j}.arrow")
                held += self._ask(f"replay shard {j}", partial(shard.save_snapshot, path))
            lost = counters.robot_transitions - counters.replay_rows_lost - held
            if lost > 0:  # a shard restarted from its last snapshot since then (or lost a chunk)
                counters.replay_rows_lost += lost
                log.warning(
                    "the replay shards hold %d rows fewer than counted: lost with a shard that "
                    "restarted from its last snapshot (%d lost in this run)",
                    lost,
                    counters.replay_rows_lost,
                )

        def saved() -> dict[str, Any]:
            saved_counters = counters.as_dict()
            return {"counters": saved_counters, **saved_counters, "driver": driver()}

        path = save_checkpoint(
            self.run_dir,
            learner_state=state,
            counters=saved,
            workers=workers,
            write_replay=write_replay,
            keep_weights=self.cfg.run.keep_weights,
        )
        self._last = time.monotonic()
        log.info("checkpoint %s", path)
        if self.on_written is not None:
            self.on_written(path)
        return path

    def _ask(self, what: str, call: Callable[[], Future[T]]) -> T:
        """``call().result()``, asked again while Ray restarts the actor (``failures``): while
        a checkpoint is written or restored."""
        deadline = time.monotonic() + RESTART_WAIT_S
        said = False
        while True:
            try:
                return call().result()
            except self.failures as err:
                if time.monotonic() > deadline:
                    raise
                if not said:
                    name = type(err).__name__
                    log.warning("%s was lost (%s); asking it again once restarted", what, name)
                    said = True
                time.sleep(1.0)

    def restore(self) -> Restored | None:
        """Put the latest checkpoint back into the learner, the replay shards and the rollout
        workers (None: no checkpoint yet). The checkpoint holds every part
        (``run_dir.start_run_dir`` refuses one that does not)."""
        folder = latest_checkpoint(self.run_dir)
        if folder is None:
            log.warning("--resume: no checkpoint in %s yet, starting fresh", self.run_dir)
            return None
        state, saved = load_checkpoint(folder)
        counters = Counters(**saved["counters"])
        # a fork asking for streams of its own (run_dir.fork_run): every stream restored below is
        # replaced by one drawn from this integer, once, at the checkpoint it was forked from
        new_streams = fork_new_streams(self.run_dir, folder)
        if new_streams is not None:
            state["loop"]["new_streams"] = new_streams
        self.parts.learner.load_state_dict(state).result()
        ratio, before = self.cfg.train.updates_per_transition, counters.updates_per_transition
        if counters.adopt_ratio(ratio):
            log.info(
                "train.updates_per_transition %g -> %g: the new ratio counts from %d transitions, %d updates",
                before,
                ratio,
                *counters.schedule_origin,
            )
        for j, shard in enumerate(self.parts.shards):
            snapshot = folder / f"replay-{j}.arrow"
            stream = None if new_streams is None else [new_streams, counters.env_steps, j]
            if snapshot.is_file():  # none: replay.snapshot off, or a fork without replay
                self._ask(f"replay shard {j}", partial(shard.load_snapshot, str(snapshot), stream))
        self._restore_workers(folder, counters.env_steps, new_streams)
        if new_streams is not None:
            log.info(
                "forked with new_streams=%d: the workers, the learner's policy noise and the replay "
                "sampling continue on streams of their own (the workers' episodes in progress end)",
                new_streams,
            )
        return Restored(folder, counters, saved["driver"])

    def _restore_workers(self, folder: Path, env_steps: int, new_streams: int | None) -> None:
        workers = self.parts.workers
        if new_streams is not None:  # a fork of its own: new streams, whatever was saved
            for i, worker in enumerate(workers):
                state = fresh_stream_state(self.cfg.run.seed, i, env_steps, new_streams)
                self._ask(f"rollout worker {i}", partial(worker.load_state_dict, state))
            return
        states = load_workers(folder)
        if states is None:
            raise CheckpointError(f"{folder / 'workers.pt'} is missing: the rollout workers cannot continue")
        for i, worker in enumerate(workers):
            if i < len(states):
                self._ask(f"rollout worker {i}", partial(worker.load_state_dict, states[i]))
            else:  # more workers than the stopped run: a worker id it never used, a stream of its own
                log.info("rollout worker %d is new in this segment: it starts its own stream", i)
        if len(states) > len(workers):
            log.warning(
                "%d rollout worker(s) of the stopped run are not in this one: their episodes in progress end",
                len(states) - len(workers),
            )

    def say_what_was_kept(self) -> None:
        """A run stopped without its final checkpoint: which one a resume continues from."""
        log.warning("stopped without a final checkpoint; %s", resume_hint(self.run_dir))


def resume_hint(run_dir: Path) -> str:
    """Where ``--resume`` goes on from, in words."""
    try:
        folder = latest_checkpoint(run_dir)
    except CheckpointError:
        folder = None
    if folder is None:
        return f"{run_dir} holds no checkpoint yet (`--resume {run_dir}` starts afresh)"
    return f"`rvop-dist launch --resume {run_dir}` continues from its last checkpoint, {folder.name}"
