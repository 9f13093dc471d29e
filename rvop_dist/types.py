"""Data that crosses module or process boundaries. Shapes, dtypes and frames documented once.

Everything is numpy (cheap to serialise, no torch in rollout processes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]

# Width of one robot's action: the body-frame velocity command (v_x, v_y) / v_max in [-1, 1].
ACTION_DIM = 2


@dataclass
class Batch:
    """A flat batch of robot-transitions (one row per robot per control step).

    obs, next_obs: (B, obs_dim) float32, robot frame (see docs/method.md "Observation index map").
    action:        (B, ACTION_DIM) float32, body-frame velocity command in [-1, 1] (times v_max).
    reward:        (B,) float32.
    done:          (B,) float32, 1.0 only on the step the robot reached its goal; time-outs are 0
                   (bootstrapped). With train.n_step > 1 an m-step row that bootstraps holds
                   1 - gamma^(m-1), so the target's gamma (1 - done) is gamma^m (train/nstep.py).
    policy_version:(B,) int64, version of the weights that chose the action (-1: random warm-up).
    """

    obs: F32
    action: F32
    reward: F32
    next_obs: F32
    done: F32
    policy_version: npt.NDArray[np.int64]

    FIELDS = ("obs", "action", "reward", "next_obs", "done", "policy_version")

    def __len__(self) -> int:
        return len(self.reward)

    @staticmethod
    def concat(batches: list[Batch]) -> Batch:
        return Batch(*(np.concatenate([getattr(b, f) for b in batches]) for f in Batch.FIELDS))


@dataclass
class PolicyWeights:
    """Actor weights of one learner version, on CPU as numpy arrays (name -> array)."""

    version: int
    actor_state: dict[str, np.ndarray] = field(default_factory=dict)
