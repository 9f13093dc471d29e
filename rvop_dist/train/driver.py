"""The single driver loop, written once against a ``Backend`` (local or Ray).

collect (rollout workers) -> add (replay shards; on Ray the chunk goes worker -> shard without
passing through the driver) -> train (learner, samples the shards) -> publish weights (one
object per version) -> workers use them for their next chunk.

Three parts: ``Components`` starts and wires them, ``TrainingLoop`` paces them, ``Bookkeeping``
keeps the counters, metrics, progress bar and checkpoints (restore and save live only there).
"""

from __future__ import annotations

import logging
import math
import signal
import subprocess
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvop_dist.config import Config, idle_eval_scenes
from rvop_dist.sac.learner import NonFiniteLossError
from rvop_dist.safety import SafetyConfig
from rvop_dist.safety_env import SafetyCounts, add_counts
from rvop_dist.train.backend import Backend, Future, LearnerHandle, RolloutHandle, ShardHandle
from rvop_dist.train.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    load_workers,
    save_checkpoint,
)
from rvop_dist.train.idle_eval import SLICE_STEPS, EvalRounds, EvalSlice, round_tasks
from rvop_dist.train.rollout import EpisodeStats, RolloutStats, fresh_stream_state
from rvop_dist.train.run_dir import fork_new_streams, start_run_dir
from rvop_dist.train.schedule import curriculum_phase, gate_passed, updates_due
from rvop_dist.train.shard import RateLimiter
from rvop_dist.train.sinks import CsvWriter, Fanout, TensorBoardWriter, trim_csv
from rvop_dist.types import ACTION_DIM, PolicyWeights

log = logging.getLogger(__name__)


@dataclass
class Counters:
    env_steps: int = 0  # control steps, summed over workers
    robot_transitions: int = 0  # rows inserted into replay
    updates: int = 0
    episodes: int = 0
    wall_seconds: float = 0.0  # summed over resumed segments
    curriculum_phase: int = 0  # the phase the success gate has reached (train.curriculum_gate)
    # The update schedule: the ratio it runs at, and the (transitions, updates) where that ratio
    # took over (a resume with a new train.updates_per_transition; 0, 0 otherwise).
    updates_per_transition: float = 0.0
    schedule_origin: tuple[int, int] = (0, 0)
    skipped_updates: int = 0  # updates skipped for a non-finite loss (not in ``updates``)

    def __post_init__(self) -> None:
        self.schedule_origin = (int(self.schedule_origin[0]), int(self.schedule_origin[1]))  # JSON: a list

    def as_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        for name, quiet in (("curriculum_phase", 0), ("schedule_origin", (0, 0)), ("skipped_updates", 0)):
            if out[name] == quiet:  # runs that do not use them keep the counters they always wrote
                del out[name]
        return out

    def adopt_ratio(self, ratio: float) -> bool:
        """Run the schedule at ``ratio`` from here on; True if that changed it (a resume with a new
        ``train.updates_per_transition``). Without this the new ratio would apply to every
        transition of the run so far: a lower one would leave the learner idle for hours."""
        changed = self.updates_per_transition != ratio
        if changed:
            self.schedule_origin = (self.robot_transitions, self.updates)
        self.updates_per_transition = ratio
        return changed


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


def run(
    cfg: Config,
    backend: Backend,
    *,
    resume: bool = False,
    stop: threading.Event | None = None,
    accept_changed_scenes: bool = False,
) -> RunSummary:
    """Train until ``cfg.train.total_env_steps``; Ctrl-C or SIGTERM stops cleanly with a final checkpoint.

    ``stop``: setting this event from another thread stops the run the same way. A stop waits for
    the work in flight (a chunk, a train call) so that the final checkpoint is a state the run
    passes through; a second signal stops at once, keeping the last checkpoint written.
    """
    stop = stop or threading.Event()
    # Refuses a used or locked folder; checks a resume completely before writing.
    plan = start_run_dir(cfg, resume=resume, accept_changed_scenes=accept_changed_scenes)
    try:
        parts = Components.start(cfg, backend, plan.run_dir)
        book = Bookkeeping(cfg, plan.run_dir, parts, failures=backend.failures)
        loop = TrainingLoop(cfg, backend, parts, book, stop=stop)
        if resume:
            loop.restore(book.restore())
        book.open_sinks()
        finished = False
        with _StopOnSignals(stop, book):
            try:
                loop.run()
                finished = True
            finally:
                book.close(loop.state() if finished else None)
    finally:
        # The run started its actors, so it ends them: on a shared cluster they would otherwise
        # hold their CPUs until the last handle is collected (the next run's placement waits).
        backend.release_actors()
        plan.release()
    if loop.nonfinite:
        c = book.counters
        raise NonFiniteLossError(
            f"{cfg.sac.max_nonfinite_in_a_row} SAC updates in a row had a non-finite loss or gradient "
            f"({c.skipped_updates} skipped in total, after {c.updates} updates); the last finite state is "
            "the final checkpoint. Check the batch for NaN/inf observations or rewards, or lower sac.lr / "
            "set sac.grad_clip."
        )
    book.interrupted = stop.is_set()
    return book.summary()


class _StopOnSignals:
    """SIGINT and SIGTERM set ``stop`` (the loop ends after the work in flight, then the final
    checkpoint); a second one stops at once, unless a checkpoint is being written, which always
    finishes. Only in the main thread, where Python delivers signals."""

    def __init__(self, stop: threading.Event, book: Bookkeeping) -> None:
        self.stop, self.book = stop, book
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> _StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self.previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum: int, frame: object) -> None:
        name = signal.Signals(signum).name
        if self.book.writing:
            log.warning("%s: a checkpoint is being written; it finishes first", name)
        elif not self.stop.is_set():
            self.stop.set()
            log.warning(
                "%s: stopping after the work in flight, then a final checkpoint "
                "(send it again to stop at once, keeping the last checkpoint)",
                name,
            )
        else:
            raise KeyboardInterrupt(name)


# --------------------------------------------------------------------------- wiring


@dataclass(frozen=True)
class Components:
    workers: list[RolloutHandle]
    shards: list[ShardHandle]
    learner: LearnerHandle

    @classmethod
    def start(cls, cfg: Config, backend: Backend, run_dir: Path) -> Components:
        seeds = np.random.SeedSequence(cfg.run.seed)
        learner_seed, shard_seeds = seeds.spawn(2)
        obs_dim = cfg.env.obs.obs_dim
        num_workers = max(1, cfg.rollout.num_workers)
        num_shards = cfg.replay.num_shards
        safety = SafetyConfig.of(cfg.safety) if cfg.safety.in_training else None
        workers = [
            backend.rollout_worker(
                cfg.env,
                cfg.train,
                cfg.sac.network_sizes,
                seed=cfg.run.seed,
                gamma=cfg.sac.gamma,
                worker_id=i,
                safety=safety,
                envs=cfg.rollout.envs_per_worker,
            )
            for i in range(num_workers)
        ]
        # Keeps the learner from sampling ahead of the data (the other direction is TrainingLoop's).
        limiter = RateLimiter(
            samples_per_insert=(
                cfg.replay.samples_per_insert or cfg.sac.batch_size * cfg.train.updates_per_transition
            ),
            min_size=max(cfg.sac.batch_size, 1),
        )
        shards = [
            backend.replay_shard(
                cfg.replay.capacity // num_shards,
                obs_dim,
                ACTION_DIM,
                seed=int(shard_seeds.generate_state(1)[0]) + j,
                index=j,
                limiter=limiter,
                snapshot_dir=run_dir,
            )
            for j in range(num_shards)
        ]
        learner = backend.learner(
            cfg.sac,
            obs_dim=obs_dim,
            act_dim=ACTION_DIM,
            device=cfg.resources.learner_device,
            seed=int(learner_seed.generate_state(1)[0]),
            torch_threads=cfg.resources.torch_threads,
            shards=shards,
        )
        log.info(
            "run %s: %d rollout worker(s), %d replay shard(s), backend %s, git %s",
            run_dir,
            num_workers,
            num_shards,
            type(backend).__name__,
            _git_sha(),
        )
        return cls(workers, shards, learner)


# --------------------------------------------------------------------------- the loop


@dataclass
class _TrainCall:
    result: Future[dict[str, float]]
    weights: Future[PolicyWeights]  # asked right after the call, so it holds that call's version
    updates: int


class TrainingLoop:
    """Keeps every worker collecting and the learner training, at ``updates_per_transition``.

    Pacing: up to ``backend.chunks_in_flight`` chunks per worker and
    ``backend.train_calls_in_flight`` train calls of at most ``backend.max_updates_per_train_call``
    updates are outstanding; the driver reacts to whichever finishes first. When more updates are
    owed than the queued train calls cover, the learner is the brake: workers get no new chunk
    until the queue covers the debt (unless the learner is starved by the shards' rate limiter).
    With ``train.idle_eval_scenes`` a worker held back that way runs held-out evaluation in
    slices of ``SLICE_STEPS`` instead of waiting (``idle_eval.py``; in local mode only with
    ``train.idle_eval_local``).

    Checkpoints are taken at the top of an iteration with nothing in flight (``_drain``), so a
    checkpoint is a state the run passes through: the learner's version equals the counted
    updates, the replay holds exactly the counted rows, and a resumed run re-enters the loop
    there. In local mode everything has finished by the top of an iteration, so resuming is exact.
    """

    def __init__(
        self,
        cfg: Config,
        backend: Backend,
        parts: Components,
        book: Bookkeeping,
        *,
        stop: threading.Event,
    ) -> None:
        self.cfg, self.backend, self.parts, self.book, self.stop = cfg, backend, parts, book, stop
        self.weights: Future[PolicyWeights] | None = None  # the latest published version
        self.trains: list[_TrainCall] = []  # in the order the learner runs them
        # stats -> (worker, env steps, shard add)
        self.chunks: dict[Future[RolloutStats], tuple[int, int, Future[None]]] = {}
        self.chunk_count = 0  # chunks submitted (not lost): they go round the shards in turn
        self.evaluating: dict[Future[EvalSlice], int] = {}  # idle-evaluation slice -> worker
        depth = backend.chunks_in_flight(cfg.rollout)
        self.ready = [i for i in range(len(parts.workers)) for _ in range(depth)]  # free chunk slots
        self.submitted = 0  # env steps asked of the workers (counted ones plus those in flight)
        self.learner_starved = False  # the last train call did fewer updates than asked
        self.nonfinite = False  # the learner stopped on a streak of non-finite losses
        self.eval_paused: set[int] = set()  # workers with nothing to evaluate until new weights
        self.idle_eval = bool(idle_eval_scenes(cfg.train)) and (
            backend.workers_beside_learner or cfg.train.idle_eval_local
        )
        if idle_eval_scenes(cfg.train) and not self.idle_eval:
            log.warning(
                "train.idle_eval_scenes is set, but local mode runs no idle evaluation (one process "
                "has no idle core); set train.idle_eval_local=true to run it anyway"
            )

    # ------------------------------------------------------------------ state kept by checkpoints

    def state(self) -> dict[str, Any]:
        """The loop's own state at a quiet point (``_drain``): which workers take the next chunks."""
        return {
            "chunk_count": self.chunk_count,
            "ready": list(self.ready),
            "eval_paused": sorted(self.eval_paused),
            "learner_starved": self.learner_starved,
        }

    def restore(self, state: dict[str, Any] | None) -> None:
        if state is None:  # a resume before the run's first checkpoint: nothing to restore
            return
        workers = len(self.parts.workers)
        ready = [int(i) for i in state["ready"] if int(i) < workers]
        if len(ready) == len(self.ready):  # same workers and depth as the stopped run
            self.ready = ready
        self.eval_paused = {int(i) for i in state["eval_paused"] if int(i) < workers}
        self.learner_starved = bool(state["learner_starved"])
        self.chunk_count = int(state["chunk_count"])

    # ------------------------------------------------------------------ the loop

    def run(self) -> None:
        cfg, parts, counters = self.cfg, self.parts, self.book.counters
        total = cfg.train.total_env_steps
        steps = cfg.rollout.steps_per_chunk * cfg.rollout.envs_per_worker  # env steps per chunk
        paused = set(self.eval_paused)  # publishing clears it; a resumed run keeps the saved one
        self._publish(parts.learner.get_weights())
        self.eval_paused = paused
        self.submitted = counters.env_steps
        while True:
            if self.book.checkpoint_due():
                self._drain()
                self.book.checkpoint(self.state())
            if self.stop.is_set() or self.book.out_of_time():
                break
            self._queue_train_calls(data_coming=bool(self.chunks) or self.submitted < total)
            learner_is_the_brake = self._owed() > 0 and not self.learner_starved
            while self.ready and self.submitted < total and not learner_is_the_brake:
                i = self.ready.pop(0)
                size = min(steps, total - self.submitted)  # the last chunk ends at the budget
                batch, chunk_stats = parts.workers[i].collect(
                    size, env_steps_so_far=self.submitted, curriculum_phase=counters.curriculum_phase
                )
                # Chunks go round the shards in turn (not by worker), so every shard fills even
                # with fewer workers than shards (the learner samples from all of them).
                shard = parts.shards[self.chunk_count % len(parts.shards)]
                self.chunk_count += 1
                self.submitted += size
                self.chunks[chunk_stats] = (i, size, shard.add(batch))
            if self.idle_eval and learner_is_the_brake and self.submitted < total:
                for i in [i for i in self.ready if i not in self.eval_paused]:
                    self.ready.remove(i)
                    self.evaluating[parts.workers[i].evaluate(SLICE_STEPS, workers=len(parts.workers))] = i
            if not self._in_flight():
                break
            self._wait_and_account(
                rollout_held=learner_is_the_brake and bool(self.ready) and self.submitted < total
            )
        self._drain()

    def _in_flight(self) -> list[Future[Any]]:
        return [*self.chunks, *self.evaluating, *(call.result for call in self.trains)]

    def _drain(self) -> None:
        """Wait for every chunk, evaluation slice and train call in flight and account for it."""
        while self._in_flight():
            self._wait_and_account(rollout_held=False)

    def _wait_and_account(self, *, rollout_held: bool) -> None:
        backend, parts = self.backend, self.parts
        waiting_since = time.monotonic()
        done = set(backend.wait(self._in_flight(), timeout=1.0))
        self.book.on_wait(
            time.monotonic() - waiting_since, learner_idle=not self.trains, rollout_held=rollout_held
        )
        for stats_future in [f for f in self.chunks if f in done]:
            i, size, added = self.chunks.pop(stats_future)
            try:
                stats = stats_future.result()
            except backend.failures as err:  # worker lost: the backend restarts it, resubmit there
                self.submitted -= size
                self.chunk_count -= 1
                self._worker_lost(i, err, "its chunk (resubmitted)")
                self.ready.append(i)
                continue
            self.book.on_chunk(i, stats)
            self._check_added(added)
            if stats.policy_version < 0 and self.weights is not None:
                # Back from a restart, but the re-sent weights were lost with the restart
                # (Ray refuses tasks while an actor restarts): send them again.
                parts.workers[i].set_weights(self.weights)
            self.ready.append(i)
        for slice_future in [f for f in self.evaluating if f in done]:
            i = self.evaluating.pop(slice_future)
            self.ready.append(i)
            try:
                evaluated = slice_future.result()
            except backend.failures as err:
                self._worker_lost(i, err, "an idle-evaluation slice")
                continue
            if evaluated.steps == 0:  # nothing to evaluate before the next weights
                self.eval_paused.add(i)
            self.book.on_eval(evaluated)
        while self.trains and self.trains[0].result in done:
            call = self.trains.pop(0)
            metrics = call.result.result()
            if metrics.pop("stopped_nonfinite", 0.0):
                self.nonfinite = True
                self.stop.set()
            self.learner_starved = metrics.get("updates", 0) < call.updates
            self.book.on_train(metrics)
            self._publish(call.weights)

    def _owed(self) -> int:
        """Updates due by the schedule and not yet asked of the learner."""
        c = self.book.counters
        due = updates_due(
            self.cfg.train,
            env_steps=c.env_steps,
            transitions=c.robot_transitions,
            updates_done=c.updates,
            origin=c.schedule_origin,
        )
        return due - sum(call.updates for call in self.trains)

    def _queue_train_calls(self, *, data_coming: bool) -> None:
        learner = self.parts.learner
        if self.learner_starved and not data_coming:  # the shards will not give it more: stop asking
            if self._owed() > 0:
                log.warning(
                    "the learner got no samples; ending %d updates short of the schedule", self._owed()
                )
            return
        # Where the LR schedule stands: the share of the run's env steps counted so far, so a
        # linear schedule ends exactly at train.total_env_steps.
        progress = self.book.counters.env_steps / self.cfg.train.total_env_steps
        while len(self.trains) < self.backend.train_calls_in_flight:
            n = min(self._owed(), self.backend.max_updates_per_train_call)
            if n <= 0:
                return
            result = learner.train(n, progress=progress)
            self.trains.append(_TrainCall(result, learner.get_weights(), n))

    def _publish(self, weights: Future[PolicyWeights]) -> None:
        self.weights = weights  # kept to re-send to a restarted worker
        self.eval_paused.clear()
        for worker in self.parts.workers:  # the same object goes to every worker
            worker.set_weights(weights)

    def _worker_lost(self, i: int, err: BaseException, what: str) -> None:
        self.book.worker_restarts += 1
        log.warning("rollout worker %d lost %s (%s); it gets the latest weights", i, what, type(err).__name__)
        if self.weights is not None:  # queued before the next collect on the restarted worker
            self.parts.workers[i].set_weights(self.weights)

    def _check_added(self, added: Future[None]) -> None:
        """A dead shard loses that chunk; the backend restarts it from its last snapshot."""
        try:
            added.result()
        except self.backend.failures as err:
            self.book.shard_failures += 1
            log.warning(
                "replay shard lost a chunk (%s); it restarts from its last snapshot", type(err).__name__
            )


# --------------------------------------------------------------------------- bookkeeping


class Bookkeeping:
    """Counters, rolling episode metrics, the metric sinks, the progress bar and checkpoints."""

    def __init__(
        self, cfg: Config, run_dir: Path, parts: Components, *, failures: tuple[type[BaseException], ...]
    ) -> None:
        self.cfg, self.run_dir, self.parts, self.failures = cfg, run_dir, parts, failures
        self.counters = Counters(updates_per_transition=cfg.train.updates_per_transition)
        self.interrupted = False
        self.writing = False  # a checkpoint is being written (signals wait for it)
        self.last_metrics: dict[str, float] = {}
        self.train_metrics: dict[str, float] = {}
        self.worker_robot_steps_per_s = 0.0  # of the last chunk
        self.window = _EpisodeWindow()
        # safety.in_training: what the filter did in the chunks since the last metrics row
        self.safety_counts = SafetyCounts(0, 0, 0.0)
        # The success gate's episodes of the phase it watches.
        self._gate_phase, self._phase_successes = -1, list[float]()
        self.worker_chunks = [0] * len(parts.workers)
        self.worker_restarts = 0
        self.shard_failures = 0
        # Where the driver saw time go while it waited (cumulative seconds; tools/bench_dist.py).
        self.pace = {
            "time/learner_idle_s": 0.0,
            "time/rollout_held_s": 0.0,
            "time/learner_sample_wait_s": 0.0,
        }
        self.pace["time/idle_eval_s"] = 0.0  # rollout-worker compute spent on idle evaluation
        self.eval_rounds = EvalRounds(round_tasks(idle_eval_scenes(cfg.train), cfg.train.idle_eval_layouts))
        # The sinks open once the counters are known (``open_sinks``, after a resume's restore).
        self.csv: CsvWriter
        self.writer: Fanout
        self.bar: Any = None
        self._purge_step: int | None = None  # a resumed run: TensorBoard hides events from here on
        self._segment_start = time.monotonic()
        self._last_checkpoint = time.monotonic()
        self._last_log = 0.0
        self._out_of_time_logged = False

    def summary(self) -> RunSummary:
        return RunSummary(
            self.run_dir,
            self.counters,
            self.interrupted,
            self.last_metrics,
            list(self.worker_chunks),
            self.worker_restarts,
        )

    # ------------------------------------------------------------------ events from the loop

    def on_chunk(self, worker: int, stats: RolloutStats) -> None:
        c = self.counters
        self.worker_chunks[worker] += 1
        c.env_steps += stats.env_steps
        c.robot_transitions += stats.robot_transitions
        c.episodes += len(stats.episodes)
        self.window.add(stats.episodes)
        if stats.safety is not None:
            self.safety_counts = add_counts(self.safety_counts, stats.safety)
        self._gate_curriculum(stats.episodes)
        self.worker_robot_steps_per_s = stats.robot_transitions / max(stats.seconds, 1e-9)
        if self.bar is not None:
            self.bar.update(stats.env_steps)
        self.maybe_log()

    def _gate_curriculum(self, episodes: list[EpisodeStats]) -> None:
        """Count the current phase's episodes; past the gate, move the phase floor one on."""
        train, c = self.cfg.train, self.counters
        if train.curriculum_gate <= 0 or not train.curriculum:
            return
        phase = curriculum_phase(train, c.env_steps, c.curriculum_phase)
        if phase != self._gate_phase:  # a new phase (by steps or gate): its own episodes only
            self._gate_phase, self._phase_successes = phase, []
        scenes = train.curriculum[phase].scenes
        self._phase_successes += [e.success_rate for e in episodes if e.scene in scenes]
        if phase < len(train.curriculum) - 1 and gate_passed(train, self._phase_successes):
            log.info("curriculum: phase %d passed the success gate at %d env steps", phase, c.env_steps)
            c.curriculum_phase = phase + 1

    def on_wait(self, seconds: float, *, learner_idle: bool, rollout_held: bool) -> None:
        """The driver waited ``seconds`` with no train call queued / with a worker held back."""
        if learner_idle:
            self.pace["time/learner_idle_s"] += seconds
        if rollout_held:
            self.pace["time/rollout_held_s"] += seconds

    def on_eval(self, evaluated: EvalSlice) -> None:
        """A slice of idle evaluation; a completed round is written at once (``eval/*``)."""
        self.pace["time/idle_eval_s"] += evaluated.seconds
        for summary in self.eval_rounds.add(evaluated.episodes):
            c = self.counters
            elapsed = self.elapsed()
            # The training clock with the result, so a milestone reads off one row.
            summary |= {"eval/wall_seconds": elapsed, "eval/updates": c.updates}
            self.writer.write(c.env_steps, summary)
            success = summary["eval/robot_success"]
            log.info(
                "idle evaluation round %d: held-out robot success %.3f at %d env steps, %d updates",
                summary["eval/rounds"],
                success,
                c.env_steps,
                c.updates,
            )
            for target in self.eval_rounds.new_milestones(success):
                log.info("milestone: held-out robot success >= %g after %.0f s of training", target, elapsed)

    def on_train(self, metrics: dict[str, float]) -> None:
        metrics = dict(metrics)
        self.counters.updates += int(metrics.pop("updates", 0))
        self.counters.skipped_updates += int(metrics.pop("updates_skipped", 0))
        self.pace["time/learner_sample_wait_s"] += metrics.pop("time/sample_wait_s", 0.0)
        metrics.pop("version", None)
        self.train_metrics = metrics
        self.maybe_log()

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
        bookkeeping; returns the training loop's saved state (None: no checkpoint yet). The
        checkpoint holds every part (``run_dir.start_run_dir`` refuses one that does not)."""
        folder = latest_checkpoint(self.run_dir)
        if folder is None:
            log.warning("--resume: no checkpoint in %s yet, starting fresh", self.run_dir)
            return None
        state, counters = load_checkpoint(folder)
        self.counters = Counters(**counters["counters"])
        # a fork asking for streams of its own (run_dir.fork_run): every stream restored below is
        # replaced by one drawn from this integer, once, at the checkpoint it was forked from
        new_streams = fork_new_streams(self.run_dir, folder)
        if new_streams is not None:
            state["loop"]["new_streams"] = new_streams
        self.parts.learner.load_state_dict(state).result()
        ratio, before = self.cfg.train.updates_per_transition, self.counters.updates_per_transition
        if self.counters.adopt_ratio(ratio):
            log.info(
                "train.updates_per_transition %g -> %g: the new ratio counts from %d transitions, %d updates",
                before,
                ratio,
                *self.counters.schedule_origin,
            )
        for j, shard in enumerate(self.parts.shards):
            snapshot = folder / f"replay-{j}.arrow"
            stream = None if new_streams is None else [new_streams, self.counters.env_steps, j]
            if snapshot.is_file():  # none: replay.snapshot off, or a fork without replay
                shard.load_snapshot(str(snapshot), stream).result()
        self._restore_workers(folder, new_streams)
        if new_streams is not None:
            log.info(
                "forked with new_streams=%d: the workers, the learner's policy noise and the replay "
                "sampling continue on streams of their own (the workers' episodes in progress end)",
                new_streams,
            )
        driver = counters["driver"]
        self._restore_driver(driver)
        self._trim_metrics(driver)
        log.info("resumed from %s at %s", folder, self.counters)
        return driver["loop"]

    def _restore_workers(self, folder: Path, new_streams: int | None = None) -> None:
        workers = self.parts.workers
        if new_streams is not None:  # a fork of its own: new streams, whatever was saved
            for i, worker in enumerate(workers):
                state = fresh_stream_state(self.cfg.run.seed, i, self.counters.env_steps, new_streams)
                worker.load_state_dict(state).result()
            return
        states = load_workers(folder)
        if states is None:
            raise CheckpointError(f"{folder / 'workers.pt'} is missing: the rollout workers cannot continue")
        for i, worker in enumerate(workers):
            if i < len(states):
                worker.load_state_dict(states[i]).result()
            else:  # more workers than the stopped run: a worker id it never used, a stream of its own
                log.info("rollout worker %d is new in this segment: it starts its own stream", i)
        if len(states) > len(workers):
            log.warning(
                "%d rollout worker(s) of the stopped run are not in this one: their episodes in progress end",
                len(states) - len(workers),
            )

    def _restore_driver(self, driver: dict[str, Any]) -> None:
        chunks = [int(n) for n in driver["worker_chunks"]]
        self.worker_chunks = (chunks + [0] * len(self.worker_chunks))[: len(self.worker_chunks)]
        self.worker_restarts = int(driver["worker_restarts"])
        self.shard_failures = int(driver["shard_failures"])
        self.pace.update({k: float(v) for k, v in driver["pace"].items()})
        self._gate_phase = int(driver["gate"]["phase"])
        self._phase_successes = [float(v) for v in driver["gate"]["successes"]]
        self.eval_rounds.load_state_dict(driver["eval_rounds"])
        self.window.items = [EpisodeStats(**e) for e in driver["window"]]
        self.train_metrics = {k: float(v) for k, v in driver["train_metrics"].items()}

    def _trim_metrics(self, driver: dict[str, Any]) -> None:
        """Drop the metrics the stopped (or crashed) process wrote after its checkpoint."""
        removed = trim_csv(self.run_dir / "metrics.csv", int(driver["metrics_bytes"]))
        if removed:
            log.info("metrics.csv: removed %d rows written after the checkpoint", removed)
        self._purge_step = self.counters.env_steps + 1

    def open_sinks(self) -> None:
        """metrics.csv, TensorBoard and the progress bar, from where the counters stand."""
        self.csv = CsvWriter(self.run_dir / "metrics.csv")
        self.writer = Fanout(self.csv, TensorBoardWriter(self.run_dir / "tb", purge_step=self._purge_step))
        self.bar = self._open_bar() if self.cfg.run.progress else None

    def _driver_state(self, loop: dict[str, Any]) -> dict[str, Any]:
        """What this bookkeeping needs to go on as if never stopped (JSON)."""
        return {
            "worker_chunks": list(self.worker_chunks),
            "worker_restarts": self.worker_restarts,
            "shard_failures": self.shard_failures,
            "pace": dict(self.pace),
            "gate": {"phase": self._gate_phase, "successes": list(self._phase_successes)},
            "eval_rounds": self.eval_rounds.state_dict(),
            "window": [asdict(e) for e in self.window.items],
            "train_metrics": dict(self.train_metrics),
            "metrics_bytes": self.csv.tell(),
            "loop": loop,
        }

    def checkpoint_due(self) -> bool:
        return time.monotonic() - self._last_checkpoint > self.cfg.run.checkpoint_minutes * 60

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
        state = self.parts.learner.state_dict().result()
        workers = [future.result() for future in [w.state_dict() for w in self.parts.workers]]

        def write_replay(folder: Path) -> None:
            if self.cfg.replay.snapshot:
                shards = self.parts.shards
                saved = [s.save_snapshot(str(folder / f"replay-{j}.arrow")) for j, s in enumerate(shards)]
                for future in saved:
                    future.result()

        counters = self.counters.as_dict()
        path = save_checkpoint(
            self.run_dir,
            learner_state=state,
            counters={"counters": counters, **counters, "driver": self._driver_state(loop)},
            workers=workers,
            write_replay=write_replay,
            keep_weights=self.cfg.run.keep_weights,
        )
        self._last_checkpoint = time.monotonic()
        log.info("checkpoint %s", path)
        return path

    # ------------------------------------------------------------------ metrics and progress

    def maybe_log(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_log < self.cfg.run.log_every_seconds:
            return
        self._last_log = now
        c = self.counters
        elapsed = self.elapsed()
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

    def _open_bar(self) -> Any:
        from tqdm import tqdm

        return tqdm(
            total=self.cfg.train.total_env_steps,
            initial=self.counters.env_steps,
            unit="step",
            dynamic_ncols=True,
            mininterval=1.0,
        )

    def close(self, loop: dict[str, Any] | None) -> None:
        """The final checkpoint (``loop``: the loop's state, drained), then the last metrics row
        (after the checkpoint, so a resume trims it). ``loop`` None: the run was stopped at once
        or failed; the last checkpoint written stays the one to resume from."""
        try:
            if loop is not None:
                try:
                    self.checkpoint(loop)
                except self.failures as err:  # e.g. the learner died: keep the previous checkpoint
                    log.error("final checkpoint failed (%s); --resume continues from the previous one", err)
            else:
                self._say_what_was_kept()
            self.maybe_log(force=True)
        finally:
            if self.bar is not None:
                self.bar.close()
            self.writer.close()

    def _say_what_was_kept(self) -> None:
        try:
            folder = latest_checkpoint(self.run_dir)
        except CheckpointError:
            folder = None
        if folder is None:
            log.warning("stopped without a final checkpoint; %s holds none yet", self.run_dir)
        else:
            log.warning(
                "stopped without a final checkpoint; --resume %s continues from %s", self.run_dir, folder
            )


def _git_sha() -> str:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                capture_output=True,
                text=True,
                timeout=5,
                cwd=Path(__file__).parent,
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
