"""The policy's action <-> the world-frame velocity the filter works on, and the filtered velocity
-> wheel speeds through the training controller (``rvop_dist.sim.control``).

The action is a body-frame command / v_max in [-1, 1]^2 (``MultiRobotEnv.step``,
``RobotPolicy.command``); the controller then limits its norm to v_max. So the velocity the
policy asks for is R(heading) · clip_norm(clip(action, -1, 1) · v_max). Shapes are (..., 2) for
actions and velocities, (...) for headings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import pair
from rvop_dist.safety.filter import (
    SafetyBatch,
    SafetyConfig,
    SafetyResult,
    compiled_filter,
    finite,
    safe_velocities,
    safe_velocity,
)
from rvop_dist.sim.control import clip_norm, differential_wheel_speeds

FloatArray = npt.NDArray[np.float64]


def _rotate(vectors: FloatArray, angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    x, y = vectors[..., 0], vectors[..., 1]
    return pair(c * x - s * y, s * x + c * y)


def command_velocity(actions: npt.ArrayLike, headings: npt.ArrayLike, max_speed: float) -> FloatArray:
    """World-frame velocity the controller is asked for by ``actions`` at ``headings``."""
    a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0) * max_speed
    body = clip_norm(a.reshape(-1, 2), max_speed).reshape(a.shape)
    v = _rotate(body, np.asarray(headings, dtype=np.float64))
    # the rotation may round the norm an ulp above v_max; the filter would count that as a change
    speed = np.hypot(v[..., 0], v[..., 1])[..., None]
    over = speed > max_speed
    if not over.any():  # the common case, and the scene filter's hot path: nothing to pull in
        return v
    # divide only where it is used: a robot at rest (speed 0) would warn of a division by zero
    scale = np.divide(max_speed, speed, out=np.ones_like(speed), where=over)
    return np.where(over, v * (scale * (1.0 - 4.0 * np.finfo(float).eps)), v)


def velocity_to_action(velocities: npt.ArrayLike, headings: npt.ArrayLike, max_speed: float) -> FloatArray:
    """The action whose command is ``velocities`` (|v| <= v_max): the body-frame velocity / v_max."""
    body = _rotate(np.asarray(velocities, dtype=np.float64), -np.asarray(headings, dtype=np.float64))
    return np.clip(body / max_speed, -1.0, 1.0)


def velocity_wheel_speeds(
    velocities: npt.ArrayLike,
    headings: npt.ArrayLike,
    *,
    max_speed: float,
    wheel_radius: float,
    wheel_separation: float,
    heading_tau: float,
    wheel_formula: str = "thesis",
) -> FloatArray:
    """Wheel speeds [left, right] (N, 2), rad/s, for world-frame velocities (N, 2): the controller's
    ``differential_wheel_speeds`` of the body-frame command."""
    body = _rotate(np.asarray(velocities, dtype=np.float64), -np.asarray(headings, dtype=np.float64))
    return differential_wheel_speeds(
        body.reshape(-1, 2),
        max_speed=max_speed,
        wheel_radius=wheel_radius,
        wheel_separation=wheel_separation,
        heading_tau=heading_tau,
        wheel_formula=wheel_formula,
    )


def filter_action(
    action: npt.ArrayLike, heading: float, position: npt.ArrayLike, velocity: npt.ArrayLike, **kwargs: Any
) -> tuple[npt.ArrayLike, SafetyResult]:
    """``safe_velocity`` on the policy's action (2,): (action to execute, result). The action comes
    back as the very object passed when the filter leaves it alone. ``kwargs``: ``safe_velocity``'s."""
    max_speed = float(kwargs["max_speed"])
    cmd = command_velocity(finite("action", action, (2,)), finite("heading", heading, ()), max_speed)
    result = safe_velocity(position, velocity, cmd, heading=float(heading), **kwargs)
    if not result.changed:
        return action, result
    return velocity_to_action(result.velocity, heading, max_speed), result


def filter_actions(
    actions: npt.ArrayLike,
    headings: npt.ArrayLike,
    positions: npt.ArrayLike,
    velocities: npt.ArrayLike,
    **kwargs: Any,
) -> tuple[FloatArray, SafetyBatch]:
    """``safe_velocities`` on a scene's actions (N, 2): rows the filter leaves alone are the input's."""
    max_speed = float(kwargs["max_speed"])
    acts = finite("actions", actions, (-1, 2)).copy()
    heads = finite("headings", np.broadcast_to(np.asarray(headings, dtype=np.float64), acts.shape[:-1]))
    fast = compiled_filter(kwargs.get("config", SafetyConfig()), kwargs.get("kernel", "auto"))
    to_velocity = command_velocity if fast is None else fast.command_velocities  # same to rounding
    commands = to_velocity(acts, heads, max_speed)
    out = safe_velocities(positions, velocities, commands, headings=heads, **kwargs)
    if fast is not None:
        fast.actions_of(acts, out.velocities, heads, out.changed, max_speed)
        return acts, out
    rows = np.flatnonzero(out.changed)
    acts[rows] = velocity_to_action(out.velocities[rows], heads[rows], max_speed)
    return acts, out
