"""RolloutWorker: owns K MuJoCo envs (lanes) and a CPU copy of the policy; collects robot-transitions.

Plain Python (no Ray): the local mode calls it directly, ``actors.py`` makes it remote.
``rollout.envs_per_worker`` = K steps K scenes in lockstep with one batched policy forward per
round; K = 1 is the single-env worker, draw for draw. The run's env step s is always lane
s mod K's, and every lane draws from a random stream of its own, so how the steps are cut into
chunks (a resume's last chunk, say) changes no row.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from rvop_dist.config import EnvConfig, TrainConfig, idle_eval_scenes
from rvop_dist.env import MultiRobotEnv
from rvop_dist.outcomes import outcome_rates, robot_outcomes
from rvop_dist.reward import TERMS
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.safety import SafetyConfig
from rvop_dist.safety_env import SafetyCounts, add_counts, filter_and_count
from rvop_dist.train.idle_eval import EvalSlice, IdleEvaluator, round_tasks
from rvop_dist.train.nstep import NStepAccumulator
from rvop_dist.train.schedule import curriculum_scene, use_random_actions
from rvop_dist.types import ACTION_DIM, Batch, PolicyWeights

WORKER_STATE_FORMAT = "rvop-rollout-worker-v2"  # v2: one episode and n-step state per lane
# The largest float32 below 1: a filtered action is stored inside the open interval (-1, 1) that
# the tanh-squashed policy can sample, so its atanh (and log-probability) stays finite.
OPEN_ACTION_LIMIT = float(np.nextafter(np.float32(1.0), np.float32(0.0)))


@dataclass
class EpisodeStats:
    """One finished episode, averaged over its robots."""

    scene: str
    num_robots: int
    steps: int
    episode_return: float  # sum over steps of the mean reward over robots (docs/reference.md#sac-update)
    success_rate: float  # reached without ever colliding
    arrival_rate: float
    collision_rate: float  # robots that collided at least once
    reward_terms: dict[str, float] = field(default_factory=dict)  # per-robot episode sums, averaged


@dataclass
class RolloutStats:
    env_steps: int
    robot_transitions: int
    seconds: float
    policy_version: int
    episodes: list[EpisodeStats] = field(default_factory=list)
    safety: SafetyCounts | None = None  # with safety.in_training: what the filter did in this chunk
    # Drawn when the worker is built: a new value from the same worker id means it was restarted.
    incarnation: int = 0


def lane_streams(entropy: list[int], lanes: int) -> list[np.random.Generator]:
    """The lanes' random streams from one seed: lane 0's is the single-env worker's stream
    (``SeedSequence(entropy)``), lane k's that sequence's k-th spawned child."""
    return [
        np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(k - 1,) if k else ()))
        for k in range(lanes)
    ]


@dataclass
class Lane:
    """One scene of a worker: its env, its random stream (layouts, warm-up actions, exploration
    noise) and the episode in progress in it (``obs`` None: none)."""

    env: MultiRobotEnv
    rng: np.random.Generator
    nstep: NStepAccumulator | None
    obs: np.ndarray | None = None
    episode: dict = field(default_factory=dict)

    def state_dict(self) -> dict:
        episode = None
        if self.obs is not None:
            episode = {**self.episode, "env": self.env.state_dict(), "obs": self.obs}
        return {
            "rng": self.rng.bit_generator.state,
            "episode": episode,
            "nstep": self.nstep.state_dict() if self.nstep is not None else None,
        }

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        episode = state["episode"]
        self.obs = None
        if episode is not None:
            self.env.load_state_dict(episode["env"])
            self.obs = np.asarray(episode["obs"])
            self.episode = {
                "scene": str(episode["scene"]),
                "steps": int(episode["steps"]),
                "return": float(episode["return"]),
                "collided": np.array(episode["collided"], dtype=bool),
                "terms": {name: np.array(v, dtype=np.float64) for name, v in episode["terms"].items()},
            }
        if self.nstep is not None:
            if state["nstep"] is None:
                self.nstep.reset()
            else:
                self.nstep.load_state_dict(state["nstep"])


class RolloutWorker:
    def __init__(
        self,
        env_cfg: EnvConfig,
        train_cfg: TrainConfig,
        hidden_sizes: tuple[int, ...],
        *,
        seed: int,
        gamma: float,
        worker_id: int = 0,
        safety: SafetyConfig | None = None,
        envs: int = 1,
    ) -> None:
        if envs < 1:
            raise ValueError(f"envs (rollout.envs_per_worker) must be >= 1, got {envs}")
        # n_step 1 keeps the one-step rows as they are; more sums rewards over a window (nstep.py).
        self.lanes = [
            Lane(
                MultiRobotEnv(env_cfg),
                rng,
                NStepAccumulator(train_cfg.n_step, gamma) if train_cfg.n_step > 1 else None,
            )
            for rng in lane_streams([seed, worker_id], envs)
        ]
        self.safety = safety  # None: the policy's actions go to the env as sampled
        self.train_cfg = train_cfg
        self.worker_id = worker_id
        self.seed = seed
        self.policy = InferencePolicy(env_cfg.obs.obs_dim, ACTION_DIM, hidden_sizes)
        self._weights: PolicyWeights | None = None  # the latest, for the idle evaluator's episodes
        self._evaluator: IdleEvaluator | None = None  # built on the first evaluate() call
        self.incarnation = int.from_bytes(os.urandom(7), "little")  # not from the seed: a restart differs

    @property
    def env(self) -> MultiRobotEnv:
        """The first lane's env (the only one with ``envs`` = 1)."""
        return self.lanes[0].env

    @property
    def policy_version(self) -> int:
        return self.policy.version

    def set_weights(self, weights: PolicyWeights) -> None:
        self.policy.set_weights(weights)
        self._weights = weights

    def evaluate(self, num_steps: int, *, workers: int = 1) -> EvalSlice:
        """``num_steps`` control steps of held-out evaluation (``train.idle_eval_scenes``), for
        the time the update schedule holds this worker back; ``workers`` share a round's
        layouts. Training state is untouched."""
        return self._idle_evaluator(workers).run(num_steps, self._weights)

    def _idle_evaluator(self, workers: int) -> IdleEvaluator:
        if self._evaluator is None:
            tasks = round_tasks(idle_eval_scenes(self.train_cfg), self.train_cfg.idle_eval_layouts)
            self._evaluator = IdleEvaluator(
                self.env.cfg, tasks, self.policy.hidden_sizes, worker=self.worker_id, workers=workers
            )
        return self._evaluator

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict:
        """Everything the next ``collect`` depends on besides the weights: the random stream, each
        lane's episode in progress (physics included) and open n-step windows, and the idle
        evaluator. Numpy arrays and plain values; ``train/checkpoint.py`` stores them."""
        return {
            "format": WORKER_STATE_FORMAT,
            "worker_id": self.worker_id,
            "lanes": [lane.state_dict() for lane in self.lanes],
            "idle_eval": self._evaluator.state_dict() if self._evaluator is not None else None,
        }

    def load_state_dict(self, state: dict) -> None:
        fmt = state.get("format")
        if fmt != WORKER_STATE_FORMAT or int(state["worker_id"]) != self.worker_id:
            raise ValueError(f"not the state of rollout worker {self.worker_id} ({fmt!r})")
        lanes = state["lanes"]
        if lanes is None:  # fresh_stream_state: new streams from its seed, no episode in any lane
            streams = lane_streams(list(state["entropy"]), len(self.lanes))
            lanes = [{"rng": g.bit_generator.state, "episode": None, "nstep": None} for g in streams]
        if len(lanes) != len(self.lanes):
            raise ValueError(
                f"rollout worker {self.worker_id}: the saved state has {len(lanes)} env(s), this "
                f"worker {len(self.lanes)} (rollout.envs_per_worker must match the run it resumes)"
            )
        for lane, lane_state in zip(self.lanes, lanes, strict=True):
            lane.load_state_dict(lane_state)
        if state["idle_eval"] is not None:
            self._idle_evaluator(int(state["idle_eval"]["workers"])).load_state_dict(state["idle_eval"])

    def new_stream(self, entropy: int) -> None:
        """Leave the seeded stream for an independent one, and the episode in progress with it:
        a restarted worker (Ray re-runs its constructor) must not replay the stream it had."""
        streams = lane_streams([self.seed, self.worker_id, entropy], len(self.lanes))
        for lane, rng in zip(self.lanes, streams, strict=True):
            lane.rng = rng
            lane.obs = None
            if lane.nstep is not None:
                lane.nstep.reset()

    def _start_episode(self, lane: Lane, env_steps: int, gated_phase: int) -> None:
        scene = curriculum_scene(self.train_cfg, lane.env.cfg.scene, env_steps, lane.rng, gated_phase)
        lane.obs = lane.env.reset(int(lane.rng.integers(2**31)), scene=scene)
        n = lane.env.num_robots
        lane.episode = {
            "scene": scene,
            "steps": 0,
            "return": 0.0,
            "collided": np.zeros(n, bool),
            "terms": {t: np.zeros(n) for t in TERMS},
        }

    def collect(
        self, num_steps: int, *, env_steps_so_far: int = 0, curriculum_phase: int = 0
    ) -> tuple[Batch, RolloutStats]:
        """Run ``num_steps`` control steps, summed over the lanes (episodes restart as needed); one
        row per active robot per step.

        The run's env step s (``env_steps_so_far`` counts from it) is lane s mod K's: its warm-up
        and curriculum follow s. The lanes step in rounds, one per block of K consecutive steps
        (the first and last may be partial), one policy forward per round; rows come in the order
        of the steps.
        ``curriculum_phase``: the phase the success gate has reached (the driver's counter).
        """
        start = time.perf_counter()
        rows: list[tuple[np.ndarray, ...]] = []
        finished: list[EpisodeStats] = []
        counts = SafetyCounts(0, 0, 0.0)
        k, step, end = len(self.lanes), env_steps_so_far, env_steps_so_far + num_steps
        while step < end:
            steps = range(step, min(end, (step // k + 1) * k))  # to the end of this block of K
            step = steps.stop
            lanes = [self.lanes[s % k] for s in steps]
            for lane, global_step in zip(lanes, steps, strict=True):
                if lane.obs is None:
                    self._start_episode(lane, global_step, curriculum_phase)
            for lane, (actions, version) in zip(lanes, self._actions(lanes, steps), strict=True):
                if self.safety is not None:  # replay gets the action the env executes
                    actions, step_counts = self._filter(lane.env, actions)
                    counts = add_counts(counts, step_counts)
                result = lane.env.step(actions)
                rows.extend(self._rows(lane, actions, version, result))
                self._record(lane, result)
                lane.obs = result.obs
                if result.episode_over:
                    finished.append(self._finish_episode(lane))
                    lane.obs = None
        if rows:
            batch = Batch(*(np.concatenate(parts) for parts in zip(*rows, strict=True)))
        else:  # n-step windows all still open
            batch = _empty_batch(self.env.cfg.obs.obs_dim)
        stats = RolloutStats(
            env_steps=num_steps,
            robot_transitions=len(batch),
            seconds=time.perf_counter() - start,
            policy_version=self.policy.version,
            episodes=finished,
            safety=counts if self.safety is not None else None,
            incarnation=self.incarnation,
        )
        return batch, stats

    def _actions(self, lanes: list[Lane], steps: range) -> list[tuple[np.ndarray, int]]:
        """Each lane's actions for this round, with the policy version that chose them (-1: uniform
        random, in the warm-up or before the first weights). The random lanes draw first, in lane
        order; then one policy forward over the robots of all the other lanes, which is the saving
        of K lanes over K workers."""
        chosen: list[tuple[np.ndarray, int] | None] = [None] * len(lanes)
        by_policy, obs, noise = [], [], []
        for j, (lane, global_step) in enumerate(zip(lanes, steps, strict=True)):
            assert lane.obs is not None  # _start_episode sets it
            if use_random_actions(self.train_cfg, global_step) or self.policy.version < 0:
                uniform = lane.rng.uniform(-1.0, 1.0, size=(len(lane.obs), ACTION_DIM))
                chosen[j] = (uniform.astype(np.float32), -1)
            else:  # the noise each lane's own stream would give a forward of its own
                by_policy.append(j)
                obs.append(lane.obs)
                noise.append(lane.rng.standard_normal((len(lane.obs), ACTION_DIM)))
        if by_policy:
            join = (lambda parts: parts[0]) if len(obs) == 1 else np.concatenate
            actions = self.policy.act(join(obs), deterministic=False, noise=join(noise))
            ends = np.cumsum([len(o) for o in obs])[:-1]
            for j, part in zip(by_policy, np.split(actions, ends), strict=True):
                chosen[j] = (part, self.policy.version)
        return [c for c in chosen if c is not None]

    def _filter(self, env: MultiRobotEnv, actions: np.ndarray) -> tuple[np.ndarray, SafetyCounts]:
        """The evaluation's filter (``safety_env.filter_and_count``) on sampled ``actions``: rows
        it leaves alone stay the sampled float32 values bit for bit; changed rows become float32
        inside (-1, 1). The env executes exactly what is returned, so replay stores it."""
        assert self.safety is not None
        filtered, out, counts = filter_and_count(env, actions, self.safety)
        rows = np.flatnonzero(out.changed)
        executed = actions.copy()
        executed[rows] = np.clip(filtered[rows], -OPEN_ACTION_LIMIT, OPEN_ACTION_LIMIT)
        return executed, counts

    def _rows(self, lane: Lane, actions, version: int, result) -> list[tuple[np.ndarray, ...]]:
        """This step's replay rows of ``lane``: one per robot still active before it."""
        obs, active = lane.obs, ~result.info.was_done
        assert obs is not None
        if lane.nstep is not None:
            return self._nstep_rows(lane.nstep, obs, actions, result, active, version)
        return [
            (
                obs[active],
                actions[active],
                result.reward[active],
                result.obs[active],
                result.terminated[active].astype(np.float32),
                np.full(int(active.sum()), version, np.int64),
            )
        ]

    @staticmethod
    def _nstep_rows(
        nstep: NStepAccumulator, obs, actions, result, active, version
    ) -> list[tuple[np.ndarray, ...]]:
        robots = np.flatnonzero(active)
        finished = nstep.add(
            robots,
            obs[active],
            actions[active],
            result.reward[active],
            result.obs[active],
            result.terminated[active],
            version,
            episode_over=bool(result.episode_over),
        )
        if not finished:
            return []
        o, a, r, o2, d, v = zip(*finished, strict=True)
        return [
            (
                np.stack(o).astype(np.float32),
                np.stack(a).astype(np.float32),
                np.array(r, np.float32),
                np.stack(o2).astype(np.float32),
                np.array(d, np.float32),
                np.array(v, np.int64),
            )
        ]

    @staticmethod
    def _record(lane: Lane, result) -> None:
        ep = lane.episode
        ep["steps"] += 1
        ep["return"] += float(result.reward.mean())
        ep["collided"] |= result.info.collided & ~result.info.was_done
        for name, values in result.info.reward_terms.items():
            ep["terms"][name] += values

    @staticmethod
    def _finish_episode(lane: Lane) -> EpisodeStats:
        ep = lane.episode
        reached = lane.env.reached
        rates = outcome_rates(robot_outcomes(reached, ep["collided"]))  # as in evaluation
        return EpisodeStats(
            scene=ep["scene"],
            num_robots=len(reached),
            steps=ep["steps"],
            episode_return=ep["return"],
            success_rate=rates["robot_success_rate"],
            arrival_rate=rates["arrival_rate"],
            collision_rate=rates["robot_collision_rate"],
            reward_terms={name: float(values.mean()) for name, values in ep["terms"].items()},
        )


def fresh_stream_state(seed: int, worker_id: int, env_steps: int, new_streams: int | None = None) -> dict:
    """A worker state for a resume from a checkpoint without worker states: no episode, and a
    stream of its own for this point of the run (not the one every earlier segment began with).
    ``new_streams``: a fork's request for streams of its own (``run_dir.fork_run``)."""
    extra = [] if new_streams is None else [new_streams]
    return {
        "format": WORKER_STATE_FORMAT,
        "worker_id": worker_id,
        "entropy": [seed, worker_id, env_steps, *extra],  # seeds lane_streams
        "lanes": None,  # none saved: every lane starts a new episode
        "idle_eval": None,
    }


def _empty_batch(obs_dim: int) -> Batch:
    f32 = np.float32
    return Batch(
        np.zeros((0, obs_dim), f32),
        np.zeros((0, ACTION_DIM), f32),
        np.zeros(0, f32),
        np.zeros((0, obs_dim), f32),
        np.zeros(0, f32),
        np.zeros(0, np.int64),
    )
