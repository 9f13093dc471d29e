"""RolloutWorker: owns one MuJoCo env and a CPU copy of the policy; collects robot-transitions.

Plain Python (no Ray): the local mode calls it directly, ``actors.py`` makes it remote.
"""

from __future__ import annotations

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

WORKER_STATE_FORMAT = "rvop-rollout-worker-v1"
# The largest float32 below 1: a filtered action is stored inside the open interval (-1, 1) that
# the tanh-squashed policy can sample, so its atanh (and log-probability) stays finite.
OPEN_ACTION_LIMIT = float(np.nextafter(np.float32(1.0), np.float32(0.0)))


@dataclass
class EpisodeStats:
    """One finished episode, averaged over its robots."""

    scene: str
    num_robots: int
    steps: int
    episode_return: float  # sum over steps of the mean reward over robots (spec §5.3)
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
    ) -> None:
        self.env = MultiRobotEnv(env_cfg)
        self.safety = safety  # None: the policy's actions go to the env as sampled
        self.train_cfg = train_cfg
        self.worker_id = worker_id
        self.seed = seed
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, worker_id]))
        self.policy = InferencePolicy(env_cfg.obs.obs_dim, ACTION_DIM, hidden_sizes)
        self._weights: PolicyWeights | None = None  # the latest, for the idle evaluator's episodes
        self._evaluator: IdleEvaluator | None = None  # built on the first evaluate() call
        self._obs: np.ndarray | None = None
        self._episode: dict = {}
        # n_step 1 keeps the one-step rows as they are; more sums rewards over a window (nstep.py).
        self._nstep = NStepAccumulator(train_cfg.n_step, gamma) if train_cfg.n_step > 1 else None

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
        """Everything the next ``collect`` depends on besides the weights: the random stream, the
        episode in progress (physics included), the open n-step windows and the idle evaluator.
        Numpy arrays and plain values; ``train/checkpoint.py`` stores them."""
        episode = None
        if self._obs is not None:
            episode = {**self._episode, "env": self.env.state_dict(), "obs": self._obs}
        return {
            "format": WORKER_STATE_FORMAT,
            "worker_id": self.worker_id,
            "rng": self.rng.bit_generator.state,
            "episode": episode,
            "nstep": self._nstep.state_dict() if self._nstep is not None else None,
            "idle_eval": self._evaluator.state_dict() if self._evaluator is not None else None,
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != WORKER_STATE_FORMAT or int(state["worker_id"]) != self.worker_id:
            raise ValueError(f"not the state of rollout worker {self.worker_id} ({state.get('format')!r})")
        self.rng.bit_generator.state = state["rng"]
        episode = state["episode"]
        self._obs = None
        if episode is not None:
            self.env.load_state_dict(episode["env"])
            self._obs = np.asarray(episode["obs"])
            self._episode = {
                "scene": str(episode["scene"]),
                "steps": int(episode["steps"]),
                "return": float(episode["return"]),
                "collided": np.array(episode["collided"], dtype=bool),
                "terms": {name: np.array(v, dtype=np.float64) for name, v in episode["terms"].items()},
            }
        if self._nstep is not None and state["nstep"] is not None:
            self._nstep.load_state_dict(state["nstep"])
        if state["idle_eval"] is not None:
            self._idle_evaluator(int(state["idle_eval"]["workers"])).load_state_dict(state["idle_eval"])

    def new_stream(self, entropy: int) -> None:
        """Leave the seeded stream for an independent one, and the episode in progress with it:
        a restarted worker (Ray re-runs its constructor) must not replay the stream it had."""
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.worker_id, entropy]))
        self._obs = None
        if self._nstep is not None:
            self._nstep.reset()

    def _start_episode(self, env_steps: int, gated_phase: int) -> None:
        scene = curriculum_scene(self.train_cfg, self.env.cfg.scene, env_steps, self.rng, gated_phase)
        self._obs = self.env.reset(int(self.rng.integers(2**31)), scene=scene)
        n = self.env.num_robots
        self._episode = {
            "scene": scene,
            "steps": 0,
            "return": 0.0,
            "collided": np.zeros(n, bool),
            "terms": {t: np.zeros(n) for t in TERMS},
        }

    def collect(
        self, num_steps: int, *, env_steps_so_far: int = 0, curriculum_phase: int = 0
    ) -> tuple[Batch, RolloutStats]:
        """Run ``num_steps`` control steps (episodes restart as needed); one row per active robot per step.

        ``curriculum_phase``: the phase the success gate has reached (the driver's counter).
        """
        start = time.perf_counter()
        rows: list[tuple[np.ndarray, ...]] = []
        finished: list[EpisodeStats] = []
        counts = SafetyCounts(0, 0, 0.0)
        for step in range(num_steps):
            global_step = env_steps_so_far + step
            if self._obs is None:
                self._start_episode(global_step, curriculum_phase)
            obs = self._obs
            assert obs is not None  # _start_episode sets it
            if use_random_actions(self.train_cfg, global_step) or self.policy.version < 0:
                actions = self.rng.uniform(-1.0, 1.0, size=(len(obs), ACTION_DIM)).astype(np.float32)
                version = -1
            else:
                actions = self.policy.act(obs, deterministic=False, rng=self.rng)
                version = self.policy.version
            if self.safety is not None:  # replay gets the action the env executes
                actions, step_counts = self._filter(actions)
                counts = add_counts(counts, step_counts)
            result = self.env.step(actions)
            active = ~result.info.was_done
            if self._nstep is None:
                rows.append(
                    (
                        obs[active],
                        actions[active],
                        result.reward[active],
                        result.obs[active],
                        result.terminated[active].astype(np.float32),
                        np.full(int(active.sum()), version, np.int64),
                    )
                )
            else:
                rows.extend(self._nstep_rows(obs, actions, result, active, version))
            self._record(result)
            self._obs = result.obs
            if result.episode_over:
                finished.append(self._finish_episode())
                self._obs = None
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
        )
        return batch, stats

    def _filter(self, actions: np.ndarray) -> tuple[np.ndarray, SafetyCounts]:
        """The evaluation's filter (``safety_env.filter_and_count``) on sampled ``actions``: rows
        it leaves alone stay the sampled float32 values bit for bit; changed rows become float32
        inside (-1, 1). The env executes exactly what is returned, so replay stores it."""
        assert self.safety is not None
        filtered, out, counts = filter_and_count(self.env, actions, self.safety)
        rows = np.flatnonzero(out.changed)
        executed = actions.copy()
        executed[rows] = np.clip(filtered[rows], -OPEN_ACTION_LIMIT, OPEN_ACTION_LIMIT)
        return executed, counts

    def _nstep_rows(self, obs, actions, result, active, version) -> list[tuple[np.ndarray, ...]]:
        assert self._nstep is not None
        robots = np.flatnonzero(active)
        finished = self._nstep.add(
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

    def _record(self, result) -> None:
        ep = self._episode
        ep["steps"] += 1
        ep["return"] += float(result.reward.mean())
        ep["collided"] |= result.info.collided & ~result.info.was_done
        for name, values in result.info.reward_terms.items():
            ep["terms"][name] += values

    def _finish_episode(self) -> EpisodeStats:
        ep = self._episode
        reached = self.env.reached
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


def fresh_stream_state(seed: int, worker_id: int, env_steps: int) -> dict:
    """A worker state for a resume from a checkpoint without worker states: no episode, and a
    stream of its own for this point of the run (not the one every earlier segment began with)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, worker_id, env_steps]))
    return {
        "format": WORKER_STATE_FORMAT,
        "worker_id": worker_id,
        "rng": rng.bit_generator.state,
        "episode": None,
        "nstep": None,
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
