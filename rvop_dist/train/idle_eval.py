"""Held-out evaluation in a rollout worker's spare time.

With one rollout actor on two cores the learner is the brake: the update schedule holds the
actor back most of the time (74 % in ``tools/bench_dist.py --loop``). ``IdleEvaluator`` turns
that time into a learning curve measured the way ``rvop-dist eval`` measures a checkpoint: the
deterministic actor, the evaluation protocol (25 Hz, 30 s, each scene's evaluation gate ratio,
default physics), and fixed layouts from ``HELD_OUT_SEED`` that training never draws. It runs in
slices of a few control steps, so the worker is back to collecting within one slice. The
episodes are ``rvop-dist eval``'s own (``rvop_dist.eval_episode.EpisodeSteps``: how an episode
runs and what it counts), a bounded number of steps at a time and saved with the worker between
slices.

Each episode keeps the weights it started with (one policy version per result). A *round* is
every (scene, layout) once; ``Bookkeeping`` logs a round's robot success as ``eval/*`` metrics.
Plain Python, no Ray: the rollout worker owns one.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

from rvop_dist.config import EnvConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval_episode import ActorPolicy, EpisodeSteps
from rvop_dist.protocol import HELD_OUT_SEED, episode_seed, evaluation_env
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.types import ACTION_DIM, PolicyWeights


@dataclass
class EvalEpisode:
    """One finished held-out episode."""

    scene: str
    layout: int  # k of ``episode_seed(HELD_OUT_SEED, scene, k)``
    policy_version: int  # the weights the episode ran with, start to end
    num_robots: int
    successes: int  # robots that reached their goal without ever colliding
    collisions: int  # robots that collided at least once
    arrivals: int


@dataclass
class EvalSlice:
    episodes: list[EvalEpisode]
    steps: int  # control steps run (0: nothing to evaluate: no weights yet, or no layouts here)
    seconds: float  # compute time of the slice


# Control steps per evaluate() call: at 25 Hz about 0.1 s of a 14-robot scene on one core, so a
# worker the schedule releases is back to collecting after at most that.
SLICE_STEPS = 25

TARGETS = (0.5, 0.8, 0.9, 0.95)  # held-out robot success levels logged as milestones


def round_tasks(scenes: list[str], layouts: int) -> list[tuple[str, int]]:
    """Every (scene, layout) of a round, layout-major (a part of a round covers every scene)."""
    return [(scene, k) for k in range(layouts) for scene in scenes]


class IdleEvaluator:
    """Worker ``worker`` of ``workers`` runs every ``workers``-th task of the round, over and over."""

    def __init__(
        self,
        env_cfg: EnvConfig,
        tasks: list[tuple[str, int]],
        hidden_sizes: tuple[int, ...],
        *,
        worker: int = 0,
        workers: int = 1,
    ) -> None:
        self.env = MultiRobotEnv(evaluation_env(env_cfg))
        self.policy = InferencePolicy(env_cfg.obs.obs_dim, ACTION_DIM, hidden_sizes)
        self._actor = ActorPolicy(self.policy)  # the deterministic actor, as ``rvop-dist eval`` runs it
        stride = max(workers, 1)
        self.workers = stride
        self._tasks = tasks[worker % stride :: stride]
        self._next = 0  # index into _tasks of the next episode (they repeat in turn)
        self._episode: EpisodeSteps | None = None  # the episode in progress
        self._task = ("", 0)
        self._weights: PolicyWeights | None = None  # the episode in progress runs with these

    def run(self, num_steps: int, weights: PolicyWeights | None) -> EvalSlice:
        """Advance by up to ``num_steps`` control steps. ``weights``: the worker's latest; a new
        episode starts with them (None: no trained weights yet, nothing to evaluate)."""
        start = time.perf_counter()
        finished: list[EvalEpisode] = []
        steps = 0
        while steps < num_steps:
            if self._episode is None:
                if not self._tasks or weights is None or weights.version < 0:
                    break
                self._start(weights, self._tasks[self._next % len(self._tasks)])
                self._next += 1
            assert self._episode is not None
            steps += self._episode.run(num_steps - steps)
            if self._episode.over:
                finished.append(self._finish(self._episode))
        return EvalSlice(finished, steps, time.perf_counter() - start)

    def state_dict(self) -> dict:
        """Where the rounds stand, and the episode in progress with the weights it runs with."""
        state: dict = {"next": self._next, "workers": self.workers, "episode": None}
        if self._episode is not None and self._weights is not None:
            state["episode"] = {
                "task": list(self._task),
                **self._episode.state_dict(),  # env, obs, collided
                "version": self._weights.version,
                "actor": self._weights.actor_state,
            }
        return state

    def load_state_dict(self, state: dict) -> None:
        self._next = int(state["next"])
        episode = state["episode"]
        if episode is None:
            self._episode = None
            return
        self._weights = PolicyWeights(int(episode["version"]), dict(episode["actor"]))
        self.policy.set_weights(self._weights)
        self._task = (str(episode["task"][0]), int(episode["task"][1]))
        self._episode = EpisodeSteps.resume(self.env, self._actor, episode)

    def _start(self, weights: PolicyWeights, task: tuple[str, int]) -> None:
        self._weights = weights
        self.policy.set_weights(weights)
        self._task = scene, k = task
        seed = episode_seed(HELD_OUT_SEED, scene, k)
        self._episode = EpisodeSteps.start(self.env, self._actor, scene=scene, seed=seed)

    def _finish(self, episode: EpisodeSteps) -> EvalEpisode:
        outcomes = episode.outcomes()
        self._episode = None
        return EvalEpisode(
            scene=self._task[0],
            layout=self._task[1],
            policy_version=self.policy.version,
            num_robots=self.env.num_robots,
            successes=int(outcomes["success"].sum()),
            collisions=int(outcomes["collided"].sum()),
            arrivals=int(outcomes["arrived"].sum()),
        )


class EvalRounds:
    """Joins finished episodes into rounds (every task once; a repeat replaces the older result)
    and summarises each complete round as ``eval/*`` metrics."""

    def __init__(self, tasks: list[tuple[str, int]]) -> None:
        self.tasks = set(tasks)
        self.results: dict[tuple[str, int], EvalEpisode] = {}
        self.rounds = 0
        self.best = 0.0

    def state_dict(self) -> dict:
        """Rounds so far, the best success and the round in progress (its finished episodes)."""
        return {
            "rounds": self.rounds,
            "best": self.best,
            "results": [asdict(e) for e in self.results.values()],
        }

    def load_state_dict(self, state: dict) -> None:
        self.rounds, self.best = int(state["rounds"]), float(state["best"])
        episodes = [EvalEpisode(**e) for e in state["results"]]
        self.results = {(e.scene, e.layout): e for e in episodes}

    def add(self, episodes: list[EvalEpisode]) -> list[dict[str, float]]:
        """The summaries of the rounds these episodes complete (usually none)."""
        done = []
        for episode in episodes:
            key = (episode.scene, episode.layout)
            if key in self.tasks:
                self.results[key] = episode
            if len(self.results) == len(self.tasks):
                done.append(self._summary())
                self.results = {}
        return done

    def _summary(self) -> dict[str, float]:
        self.rounds += 1
        items = list(self.results.values())
        robots = sum(e.num_robots for e in items)
        out = {
            "eval/rounds": float(self.rounds),
            "eval/robot_success": sum(e.successes for e in items) / robots,
            "eval/robot_collision_rate": sum(e.collisions for e in items) / robots,
            "eval/arrival_rate": sum(e.arrivals for e in items) / robots,
            "eval/oldest_policy_version": float(min(e.policy_version for e in items)),
        }
        for scene in sorted({e.scene for e in items}):
            mine = [e for e in items if e.scene == scene]
            out[f"eval/{scene}/robot_success"] = sum(e.successes for e in mine) / sum(
                e.num_robots for e in mine
            )
        return out

    def new_milestones(self, success: float) -> list[float]:
        """The ``TARGETS`` a round with this success reaches for the first time."""
        reached = [t for t in TARGETS if self.best < t <= success]
        self.best = max(self.best, success)
        return reached
