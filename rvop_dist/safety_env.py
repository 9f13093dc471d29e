"""The safety filter on a ``MultiRobotEnv``: what each robot senses goes into ``rvop_dist.safety``,
and what the filter did is counted. Evaluation (``--safety-filter``), training
(``safety.in_training``) and the PettingZoo wrapper all filter through here, so they run the same
filter on the same inputs. Its own module so that ``eval`` and ``train`` can both import it
without importing each other."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from rvop_dist.safety import SafetyBatch, SafetyConfig, command_velocity, filter_actions

if TYPE_CHECKING:
    from rvop_dist.env import MultiRobotEnv


class SafetyCounts(NamedTuple):
    """What the safety filter did in one episode: robot-steps seen, changed, summed change (m/s)."""

    steps: int
    acted: int
    change: float


def filter_env_actions(
    env: MultiRobotEnv, actions: npt.ArrayLike, settings: SafetyConfig
) -> tuple[npt.NDArray[np.float64], SafetyBatch]:
    """``filter_actions`` on the env's (N, 2) actions with what each robot senses: the other robots
    (the nearest O_max within d_max; parked ones as non-reciprocal obstacles) and the contours the
    observation uses, at the seen radius (robot radius + env.obs.safety_margin)."""
    sim, obs_cfg = env.sim, env.cfg.obs
    return filter_actions(
        actions,
        sim.headings,
        sim.positions,
        sim.velocities,
        radius=env.seen_radius,
        max_speed=env.cfg.robot.max_speed,
        active=~env.reached,
        contours=env.contours,
        config=settings,
        max_neighbours=obs_cfg.max_entities,
        sensing_range=obs_cfg.sensing_range,
    )


def filter_and_count(
    env: MultiRobotEnv, actions: npt.ArrayLike, settings: SafetyConfig
) -> tuple[npt.NDArray[np.float64], SafetyBatch, SafetyCounts]:
    """``filter_env_actions`` and what it did this step: the active robots, the rows it changed and
    their summed |v_filtered - v_command| (m/s). Evaluation and training
    (``safety.in_training``) both filter through here."""
    acts = np.asarray(actions)
    filtered, out = filter_env_actions(env, acts, settings)
    rows = np.flatnonzero(out.changed)
    change = 0.0
    if rows.size:
        asked = command_velocity(acts[rows], env.sim.headings[rows], env.cfg.robot.max_speed)
        change = float(np.hypot(*(out.velocities[rows] - asked).T).sum())
    return filtered, out, SafetyCounts(int((~env.reached).sum()), int(rows.size), change)


def add_counts(a: SafetyCounts, b: SafetyCounts) -> SafetyCounts:
    return SafetyCounts(a.steps + b.steps, a.acted + b.acted, a.change + b.change)
