"""Per-robot episode outcomes: the one definition of success, arrival, collision and timeout.

Evaluation (:mod:`rvop_dist.eval.metrics`, whose docstring gives the full recording convention)
and the training rollout's episode statistics both derive their rates here, so a training
"success rate" means what an evaluation one means. Pure numpy, below both.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

BoolArray = npt.NDArray[np.bool_]

# Robot-level rate name -> the per-robot outcome flag it is the fraction of.
OUTCOME_RATES = {
    "robot_success_rate": "success",
    "arrival_rate": "arrived",
    "robot_collision_rate": "collided",
    "timeout_rate": "timeout",
}


def robot_outcomes(arrived: npt.ArrayLike, collided: npt.ArrayLike) -> dict[str, BoolArray]:
    """Outcome flags (N,) of one episode's robots.

    ``arrived``: reached the goal within the time limit (collisions allowed); ``collided``:
    collided at some step up to and including the arrival step (a parked robot's later contacts
    do not count). success = arrived and not collided; timeout = neither arrived nor collided.
    """
    arrived, collided = np.asarray(arrived, bool), np.asarray(collided, bool)
    success, timeout = arrived & ~collided, ~arrived & ~collided
    return {"arrived": arrived, "collided": collided, "success": success, "timeout": timeout}


def outcome_rates(outcomes: Mapping[str, npt.ArrayLike]) -> dict[str, float]:
    """The robot-level rates of one episode (``OUTCOME_RATES`` names): each flag's mean over robots."""
    return {name: float(np.mean(np.asarray(outcomes[flag], bool))) for name, flag in OUTCOME_RATES.items()}
