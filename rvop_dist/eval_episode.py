"""One evaluation episode: the policy interface it steps (``Policy``), the deterministic actor
(``ActorPolicy``) and ``EpisodeSteps``, the one place that says how an evaluation episode runs and
what it counts.

Below eval/ and train/ (eval/ imports train's ``Backend``, so train/ cannot import eval/): the
evaluation runner (``eval.episodes.run_episode``) runs an episode to its end and records it; the
rollout workers' idle evaluation (``train.idle_eval``) runs it a bounded number of steps at a
time and saves it with the worker between slices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from rvop_dist.env import MultiRobotEnv, StepInfo
from rvop_dist.outcomes import robot_outcomes

if TYPE_CHECKING:
    from rvop_dist.sac.policy import InferencePolicy


class Policy(Protocol):
    needs_observation: bool  # False: ``act`` ignores ``obs`` (the env may skip observation and reward)

    def reset(self, env: MultiRobotEnv) -> None:
        """Called after ``env.reset`` (new layout, new obstacles)."""

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.floating[Any]]:
        """(N, 2) body-frame commands in [-1, 1] for the env's current state (float32, or float64
        where a float32 would round them: the safety filter's)."""


def needs_observation(policy: Policy) -> bool:
    """Whether ``policy`` reads ``obs`` (True for a policy that does not say: the safe default)."""
    return bool(getattr(policy, "needs_observation", True))


class ActorPolicy:
    """The deterministic actor, tanh(mu), of an ``InferencePolicy``: a checkpoint's
    (``eval.policies.CheckpointPolicy``) or a rollout worker's latest weights (``train.idle_eval``)."""

    needs_observation = True

    def __init__(self, policy: InferencePolicy) -> None:
        self.policy = policy

    def reset(self, env: MultiRobotEnv) -> None:
        if env.obs_dim != self.policy.obs_dim:
            raise ValueError(
                f"the actor expects obs_dim {self.policy.obs_dim}, "
                f"the env gives {env.obs_dim} (check env.obs settings / the run's config.yaml)"
            )

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        return self.policy.act(obs, deterministic=True)


class EpisodeSteps:
    """One evaluation episode in progress.

    Runs: every control step the policy acts on the latest observation, until every robot has
    reached its goal or ``env.cfg.max_steps`` control steps have passed (the evaluation protocol
    does not end a robot at a contact, so no other end). Counts: ``collided``, the robots in
    contact at some step up to and including their arrival step (a parked robot's later contacts
    do not count, ``eval.metrics``'s convention), and ``env.reached``; ``outcomes()`` turns them
    into ``rvop_dist.outcomes`` flags.

    ``run(max_steps)`` steps a bounded number of steps; ``state_dict`` / ``resume`` carry an
    episode across checkpoints.
    """

    def __init__(
        self,
        env: MultiRobotEnv,
        policy: Policy,
        obs: npt.NDArray[np.float32],
        collided: npt.ArrayLike | None = None,
    ) -> None:
        self.env, self.policy, self.obs = env, policy, obs
        n = env.num_robots
        self.collided = np.zeros(n, dtype=bool) if collided is None else np.array(collided, dtype=bool)

    @classmethod
    def start(cls, env: MultiRobotEnv, policy: Policy, *, scene: str, seed: int) -> EpisodeSteps:
        """A new episode of ``scene`` with the layout of ``seed``."""
        obs = env.reset(seed, scene=scene)
        policy.reset(env)
        return cls(env, policy, obs)

    @classmethod
    def resume(cls, env: MultiRobotEnv, policy: Policy, state: dict) -> EpisodeSteps:
        """Continue the episode of a ``state_dict()``."""
        env.load_state_dict(state["env"])
        policy.reset(env)
        return cls(env, policy, np.asarray(state["obs"]), state["collided"])

    def state_dict(self) -> dict:
        """The env's episode, the latest observation and the collisions so far."""
        return {"env": self.env.state_dict(), "obs": self.obs, "collided": self.collided.copy()}

    @property
    def over(self) -> bool:
        return self.env.steps >= self.env.cfg.max_steps or bool(self.env.reached.all())

    def run(self, max_steps: int | None = None, on_step: Callable[[StepInfo], None] | None = None) -> int:
        """Step until the episode is over, or ``max_steps`` control steps; returns the steps run.
        ``on_step(info)`` after each step (the evaluation runner records the state there)."""
        steps = 0
        while not self.over and (max_steps is None or steps < max_steps):
            result = self.env.step(self.policy.act(self.env, self.obs))
            self.obs = result.obs
            self.collided |= result.info.collided & ~result.info.was_done
            if on_step is not None:
                on_step(result.info)
            steps += 1
        return steps

    def outcomes(self) -> dict[str, npt.NDArray[np.bool_]]:
        """Per-robot success, arrival, collision and timeout of the episode so far."""
        return robot_outcomes(self.env.reached, self.collided)
