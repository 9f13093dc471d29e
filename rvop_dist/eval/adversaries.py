"""Policies that try to collide, to test the safety filter's guarantee in closed loop (the filter
must keep filtered robots apart whatever they are told). Both implement ``eval.policies.Policy``
and read only the physical state, so the env needs no observation.

* ``RandomPolicy``: uniform random body-frame commands in [-1, 1]^2, a new draw every
  ``hold_steps`` control steps (held so that robots build up speed and momentum).
* ``ChaserPolicy``: every robot drives at full speed at its nearest other robot.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rvop_dist.env import MultiRobotEnv
from rvop_dist.obs.observation import rotate_to_body


class RandomPolicy:
    needs_observation = False

    def __init__(self, seed: int, hold_steps: int = 5) -> None:
        self.rng = np.random.default_rng(seed)
        self.hold_steps = hold_steps
        self.actions = np.zeros((0, 2))

    def reset(self, env: MultiRobotEnv) -> None:
        self.actions = np.zeros((env.num_robots, 2))

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        if env.steps % self.hold_steps == 0:
            self.actions = self.rng.uniform(-1.0, 1.0, self.actions.shape)
        return self.actions


class ChaserPolicy:
    needs_observation = False

    def reset(self, env: MultiRobotEnv) -> None:
        pass

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        pos = env.sim.positions
        rel = pos[None, :, :] - pos[:, None, :]
        dsq = np.einsum("ijk,ijk->ij", rel, rel)
        np.fill_diagonal(dsq, np.inf)
        to = rel[np.arange(len(pos)), np.argmin(dsq, axis=1)]
        world = to / np.maximum(np.linalg.norm(to, axis=1, keepdims=True), 1e-9)
        return np.clip(rotate_to_body(world, env.sim.headings), -1.0, 1.0)
