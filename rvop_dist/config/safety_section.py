"""The ``safety`` section: the settings of the safety filter between the policy and the wheels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from rvop_dist.config.fields import Section, setting


@dataclass(frozen=True, slots=True)
class SafetyFilterConfig(Section):
    """The safety filter (issue 25, ``rvop_dist.safety``) that ``eval``/``render --safety-filter``
    and an exported policy's ``RobotPolicy(safety=...)`` put between the policy and the wheels.
    ``rvop_dist.safety.SafetyConfig.of(section)`` turns it into the filter's settings; the
    defaults are the filter's own (tests/test_config.py keeps them equal). ``in_training`` puts
    it in the rollout workers too (``train/rollout.py``)."""

    margin: float = setting(0.03, "gap (m) kept to other robots and obstacles beyond the seen radius", ge=0)
    horizon: float = setting(1.0, "tau (s): no robot contact within this time at constant velocities", gt=0)
    obstacle_horizon: float | None = setting(None, "tau (s) against static obstacles; null: horizon", gt=0)
    obstacle_margin: float | None = setting(None, "gap (m) kept to static obstacles; null: margin", ge=0)
    dynamics: Literal["lag", "holonomic"] = setting(
        "lag",
        "lag: the lines constrain where the robot will be (its velocity converges to the command with "
        "forward_lag along its heading, turn_lag across it); holonomic: the commanded velocity, as if "
        "the robot took it at once",
    )
    forward_lag: float = setting(0.12, "time constant (s) of the velocity along the heading", ge=0)
    turn_lag: float = setting(0.6, "time constant (s) of the velocity across the heading (a turn)", ge=0)
    keep_forward: bool = setting(
        True,
        "lag only: a command the filter changes stays on the robot's forward side (v . h >= 0) where "
        "the other lines allow it (a differential drive turns on the spot before it follows a "
        "command behind it, which the lag lines do not model)",
    )
    in_training: bool = setting(
        False,
        "training: the rollout workers filter every action (warm-up included) before the env "
        "steps, and replay stores the executed, filtered action; idle evaluation stays raw",
    )
