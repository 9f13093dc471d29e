"""The single driver loop, written once against a ``Backend`` (local or Ray).

collect (rollout workers) -> add (replay shards; on Ray the chunk goes worker -> shard without
passing through the driver) -> train (learner, samples the shards) -> publish weights (one
object per version) -> workers use them for their next chunk.

Three parts: ``Components`` starts and wires them, ``TrainingLoop`` paces them, ``Bookkeeping``
(``bookkeeping.py``) keeps the counters and hands the rest to its parts: the metric rows and the
progress bar (``run_metrics.py``), the curriculum gate (``curriculum_gate.py``), checkpoint and
resume (``resume.py``).
"""

from __future__ import annotations

import logging
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from rvop_dist.config import Config, idle_eval_scenes
from rvop_dist.sac.learner import NonFiniteLossError
from rvop_dist.safety import SafetyConfig
from rvop_dist.train.backend import Backend, Future, LearnerHandle, LearnerLost, RolloutHandle, ShardHandle
from rvop_dist.train.bookkeeping import Bookkeeping
from rvop_dist.train.counters import Counters, RunSummary
from rvop_dist.train.idle_eval import SLICE_STEPS, EvalSlice
from rvop_dist.train.init_from import init_learner
from rvop_dist.train.resume import resume_hint
from rvop_dist.train.rollout import RolloutStats
from rvop_dist.train.run_dir import start_run_dir
from rvop_dist.train.schedule import updates_due
from rvop_dist.train.shard import RateLimiter
from rvop_dist.types import ACTION_DIM, PolicyWeights

log = logging.getLogger(__name__)
T = TypeVar("T")


def run(
    cfg: Config,
    backend: Backend,
    *,
    resume: bool = False,
    stop: threading.Event | None = None,
    accept_changed_scenes: bool = False,
    on_checkpoint: Callable[[Path], None] | None = None,
    init_from: Path | None = None,
    init_replay: bool = False,
) -> RunSummary:
    """Train until ``cfg.train.total_env_steps``; Ctrl-C or SIGTERM stops cleanly with a final checkpoint.

    ``stop``: setting this event from another thread stops the run the same way. A stop waits for
    the work in flight (a chunk, a train call) so that the final checkpoint is a state the run
    passes through; a second signal stops at once, keeping the last checkpoint written.
    ``on_checkpoint(folder)``: called with each checkpoint folder once it is written
    (``tools/soak_faults.py`` audits every one). ``init_from``: a new run that starts
    from that model's learner (and with ``init_replay`` its replay; ``train/init_from.py``).
    """
    stop = stop or threading.Event()
    # Refuses a used or locked folder; checks a resume completely before writing.
    plan = start_run_dir(cfg, resume=resume, accept_changed_scenes=accept_changed_scenes)
    try:
        parts = Components.start(cfg, backend, plan.run_dir)
        book = Bookkeeping(cfg, plan.run_dir, parts, failures=backend.failures, on_checkpoint=on_checkpoint)
        loop = TrainingLoop(cfg, backend, parts, book, stop=stop)
        if resume:
            loop.restore(book.restore())
        elif init_from is not None:
            init_learner(cfg, parts, init_from, plan.run_dir, replay=init_replay)
        book.open_sinks()
        with _StopOnSignals(stop, book):
            _train_then_close(loop, book)
    except LearnerLost as err:
        raise type(err)(f"{err}; {resume_hint(plan.run_dir)}") from None
    finally:
        # The run started its actors, so it ends them: on a shared cluster they would otherwise
        # hold their CPUs until the last handle is collected (the next run's placement waits).
        backend.release_actors()
        plan.release()
    if loop.nonfinite:
        raise _nonfinite_error(cfg, book.counters)
    return book.summary(interrupted=stop.is_set())


def _train_then_close(loop: TrainingLoop, book: Bookkeeping) -> None:
    """Run the loop, then close the books: with a final checkpoint of the drained loop if it
    ended by itself (done, stopped, out of time), without one if it raised (a lost learner's
    error names the checkpoint kept itself)."""
    try:
        loop.run()
    except LearnerLost:
        book.close(None, say_kept=False)
        raise
    except BaseException:
        book.close(None)
        raise
    book.close(loop.state())


def _nonfinite_error(cfg: Config, c: Counters) -> NonFiniteLossError:
    return NonFiniteLossError(
        f"{cfg.sac.max_nonfinite_in_a_row} SAC updates in a row had a non-finite loss or gradient "
        f"({c.skipped_updates} skipped in total, after {c.updates} updates); the last finite state is "
        "the final checkpoint. Check the batch for NaN/inf observations or rewards, or lower sac.lr / "
        "set sac.grad_clip."
    )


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
        num_shards = cfg.total_shards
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
        # Keeps the learner from sampling ahead of the data (the other direction is TrainingLoop's):
        # sampled rows per inserted row are the training schedule's, batch x updates per transition.
        limiter = RateLimiter(
            samples_per_insert=cfg.sac.batch_size * cfg.train.updates_per_transition,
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
            learners=cfg.resources.learners,
        )
        log.info(
            "run %s: %d rollout worker(s), %d replay shard(s), %d learner(s), backend %s, git %s",
            run_dir,
            num_workers,
            num_shards,
            cfg.resources.learners,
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
        # set_weights calls not yet seen to finish (worker, answer): each answer names the
        # worker's incarnation (a restart shows as a new one); a worker's loss fails them, and an
        # error nobody looks at is printed by Ray as an "unhandled error" traceback
        self.weight_acks: list[tuple[int, Future[int]]] = []
        # Workers lost and being restarted by the backend: the call that tells when one is back
        # (set_weights, asked again until it answers) and how many of its chunk slots wait for it.
        # Resubmitting at once would fail again and again while the actor restarts.
        self.restarting: dict[int, tuple[Future[int], int]] = {}
        self.lost_since: dict[int, float] = {}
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
            self._train(data_coming=bool(self.chunks) or self.submitted < total)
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
                if learner_is_the_brake:  # the calls just counted did not cover the debt: ask again
                    continue
                break
            self._wait_and_account(
                rollout_held=learner_is_the_brake and bool(self.ready) and self.submitted < total
            )
        self._drain()

    def _train(self, *, data_coming: bool) -> None:
        """Queue the owed train calls, and count those already finished (all of them in local
        mode), which publishes their weights at once. So a chunk that goes out next starts from the
        weights of every update asked before it, and the drained state a run ends in at its budget
        is one that the same run extended past that budget passes through: --resume of a finished
        run is exact."""
        self._queue_train_calls(data_coming=data_coming)
        if self.trains:
            self._account_trains(set(self.backend.wait([call.result for call in self.trains], timeout=0)))

    def _in_flight(self) -> list[Future[Any]]:
        probes = [probe for probe, _ in self.restarting.values()]
        return [*self.chunks, *self.evaluating, *(call.result for call in self.trains), *probes]

    def _drain(self) -> None:
        """Wait for every chunk, evaluation slice and train call in flight, and every lost worker
        to be back, and account for them."""
        while self._in_flight():
            self._wait_and_account(rollout_held=False)
        self._settle_acks()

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
                self._settle(added)  # it fails too (its chunk never came): seen here, not by Ray
                self._worker_lost(i, err)
                continue
            self.book.on_chunk(i, stats)
            self._check_added(added)
            if stats.policy_version < 0 and self.weights is not None:
                # Back from a restart, but the re-sent weights were lost with the restart
                # (Ray refuses tasks while an actor restarts): send them again.
                self.weight_acks.append((i, parts.workers[i].set_weights(self.weights)))
            self.ready.append(i)
        for slice_future in [f for f in self.evaluating if f in done]:
            i = self.evaluating.pop(slice_future)
            try:
                evaluated = slice_future.result()
            except backend.failures as err:
                self._worker_lost(i, err)
                continue
            self.ready.append(i)
            if evaluated.steps == 0:  # nothing to evaluate before the next weights
                self.eval_paused.add(i)
            self.book.on_eval(evaluated)
        self._account_trains(done)
        self._check_restarting(done)
        self._settle_acks()

    def _account_trains(self, done: set[Future[Any]]) -> None:
        """Count the finished train calls, in the order the learner ran them, and publish each
        call's weights."""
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
        for i, worker in enumerate(self.parts.workers):  # the same object goes to every worker
            if i not in self.restarting:  # one coming back gets the latest weights then
                self.weight_acks.append((i, worker.set_weights(weights)))
        self._settle_acks()

    def _settle_acks(self) -> None:
        """Look at the set_weights calls that have finished: one a worker's loss failed needs
        nothing more (the worker gets the weights again when it is back, ``_worker_lost``)."""
        if self.weight_acks:
            done = set(self.backend.wait([ack for _, ack in self.weight_acks], timeout=0))
            for i, ack in [(i, a) for i, a in self.weight_acks if a in done]:
                incarnation = self._settle(ack)
                if incarnation is not None:
                    self.book.on_incarnation(i, incarnation)
            self.weight_acks = [(i, a) for i, a in self.weight_acks if a not in done]

    def _settle(self, future: Future[T]) -> T | None:
        """A finished call's result; None if it was lost with its actor (accounted elsewhere)."""
        try:
            return future.result()
        except self.backend.failures:
            return None

    def _worker_lost(self, i: int, err: BaseException) -> None:
        """A call of worker ``i`` was lost with its actor: hold the call's slot until it is back
        (its other calls in flight fail too; one line for all of them)."""
        self.book.on_worker_lost()
        if i in self.restarting:
            probe, held = self.restarting[i]
            self.restarting[i] = (probe, held + 1)
            return
        if self.weights is None:  # nothing to probe with (before the first publish): resubmit
            self.ready.append(i)
            return
        log.warning(
            "rollout worker %d was lost (%s): its work in flight goes again once Ray has restarted it",
            i,
            type(err).__name__,
        )
        self.restarting[i] = (self.parts.workers[i].set_weights(self.weights), 1)
        self.lost_since[i] = time.monotonic()

    def _check_restarting(self, done: set[Future[Any]]) -> None:
        """A lost worker whose probe answered is back (with the latest weights): its held slots
        are free again. One that failed (still restarting) is asked again."""
        for i, (probe, held) in list(self.restarting.items()):
            if probe not in done:
                continue
            assert self.weights is not None  # a worker is only held once weights exist
            incarnation = self._settle(probe)
            if incarnation is None:
                self.restarting[i] = (self.parts.workers[i].set_weights(self.weights), held)
                continue
            del self.restarting[i]
            self.book.on_incarnation(i, incarnation)
            # the probe carried the weights of when it was sent: newer ones may have come since
            self.weight_acks.append((i, self.parts.workers[i].set_weights(self.weights)))
            self.ready.extend([i] * held)
            back_after = time.monotonic() - self.lost_since.pop(i)
            log.info("rollout worker %d is back after %.1f s, on a new random stream", i, back_after)

    def _check_added(self, added: Future[None]) -> None:
        """A dead shard loses that chunk; the backend restarts it from its last snapshot."""
        try:
            added.result()
        except self.backend.failures as err:
            self.book.on_shard_failure()
            log.warning(
                "replay shard lost a chunk (%s); it restarts from its last snapshot", type(err).__name__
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
