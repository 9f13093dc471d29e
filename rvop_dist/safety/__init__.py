"""Safety filter (issue 25): the smallest change of a policy's velocity command that keeps ORCA's
half-planes against the sensed neighbours and obstacles. Pure numpy (no torch, MuJoCo or Ray), so
the on-robot runtime can import it. See ``filter`` for the constraints and the guarantee."""

from rvop_dist.safety.commands import (
    command_velocity,
    filter_action,
    filter_actions,
    velocity_to_action,
    velocity_wheel_speeds,
)
from rvop_dist.safety.filter import (
    Neighbours,
    SafetyBatch,
    SafetyConfig,
    SafetyResult,
    half_planes,
    safe_velocities,
    safe_velocity,
)

__all__ = [
    "Neighbours",
    "SafetyBatch",
    "SafetyConfig",
    "SafetyResult",
    "command_velocity",
    "filter_action",
    "filter_actions",
    "half_planes",
    "safe_velocities",
    "safe_velocity",
    "velocity_to_action",
    "velocity_wheel_speeds",
]
