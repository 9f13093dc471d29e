"""The policy's observation: robot-frame self state + the nearest entities' RVOp (docs/method.md "Observation
index map").

Every vector is rotated into the observing robot's body frame L (x along its heading):
q_L = Rot(-phi) q_world. Units: metres, m/s, rad/s; no normalisation.

Observation index map, one row per robot, ``obs_dim = 4 + max_entities * 11`` (180 with the
default ``max_entities = 16``)::

    index            content
    0, 1             goal vector T - p, robot frame (m)
    2                forward speed v . heading (m/s), SIGNED (the original used |v|)
    3                yaw rate (rad/s)
    4 + 11k + 0      slot k present flag: 1 present, 0 empty
    4 + 11k + 1, 2   v_p  RVO apex (velocity space, m/s)
    4 + 11k + 3, 4   v_1  left (CCW) cone leg, to the contour (m)
    4 + 11k + 5, 6   v_2  right (CW) cone leg (m)
    4 + 11k + 7, 8   v_n  nearest point of the inflated contour (m); |v_n| = clearance
    4 + 11k + 9, 10  intent: the other robot's own goal vector T_j - p_j (m); (0, 0) for obstacles

Slots k = 0..max_entities-1 hold the observed entities sorted by |v_n| ascending (ties by
entity index). Empty slots are all zeros, flag included (the original filled them, flag too,
with 6 or 60, values that real entries also take).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from rvop_dist.obs.rvop import RVOpResult

if TYPE_CHECKING:  # only numpy at run time: rvop_dist/deploy builds observations on robots
    from rvop_dist.config import ObsConfig

# Bump when the index map above changes meaning: exported policies record it and the on-robot
# runtime (rvop_dist/deploy) refuses weights made for another one.
INDEX_MAP_VERSION = 1
SELF_DIM = 4
SLOT_DIM = 11
# offsets inside one slot
FLAG, APEX, LEFT, RIGHT, NEAREST, INTENT = 0, 1, 3, 5, 7, 9


def rotate_to_body(vectors: npt.ArrayLike, headings: npt.ArrayLike) -> np.ndarray:
    """World -> body frame: Rot(-phi) applied to each robot's vectors.

    vectors (N, ..., 2) world frame; headings (N,) radians. Returns (N, ..., 2), same dtype rules
    as numpy (float64 for float64 input).
    """
    vec = np.asarray(vectors)
    phi = np.asarray(headings, dtype=np.float64).reshape((-1,) + (1,) * (vec.ndim - 2))
    cos, sin = np.cos(phi), np.sin(phi)
    x, y = vec[..., 0], vec[..., 1]
    return np.stack([cos * x + sin * y, -sin * x + cos * y], axis=-1)


def build_observation(
    result: RVOpResult,
    *,
    positions: npt.ArrayLike,
    headings: npt.ArrayLike,
    velocities: npt.ArrayLike,
    yaw_rates: npt.ArrayLike,
    goals: npt.ArrayLike,
    cfg: ObsConfig,
) -> npt.NDArray[np.float32]:
    """(N, cfg.obs_dim) float32 observations, robot frame (index map in the module docstring).

    result: ``compute_rvop`` output for the same robots. positions, velocities, goals (N, 2)
    world frame; headings, yaw_rates (N,). Goals of other robots are their communicated intent.
    """
    return assemble_observation(
        result,
        positions=positions,
        headings=headings,
        velocities=velocities,
        yaw_rates=yaw_rates,
        goals=goals,
        max_entities=cfg.max_entities,
    )


def assemble_observation(
    result: RVOpResult,
    *,
    positions: npt.ArrayLike,
    headings: npt.ArrayLike,
    velocities: npt.ArrayLike,
    yaw_rates: npt.ArrayLike,
    goals: npt.ArrayLike,
    max_entities: int,
) -> npt.NDArray[np.float32]:
    """``build_observation`` with the slot count as a plain number (no config object):
    (N, 4 + 11 * max_entities) float32."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    phi = np.asarray(headings, dtype=np.float64).reshape(-1)
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    n, n_entities = result.distance.shape
    keep = min(max_entities, n_entities)
    # vectors as complex numbers x + iy: multiplying by exp(-i phi) is Rot(-phi)
    to_body = np.exp(-1j * phi)

    obs = np.zeros((n, SELF_DIM + max_entities * SLOT_DIM), dtype=np.float32)
    to_goal = np.asarray(goals, dtype=np.float64).reshape(-1, 2) - p
    goal_world = to_goal[:, 0] + 1j * to_goal[:, 1]
    goal_body = goal_world * to_body
    obs[:, 0], obs[:, 1] = goal_body.real, goal_body.imag
    obs[:, 2] = np.cos(phi) * vel[:, 0] + np.sin(phi) * vel[:, 1]  # signed forward speed
    obs[:, 3] = np.asarray(yaw_rates, dtype=np.float64).reshape(-1)

    # nearest first (unobserved entities have distance inf and sort last); flat gathers
    order = np.argsort(result.distance, axis=1, kind="stable")[:, :keep]
    flat = (order + n_entities * np.arange(n)[:, None]).reshape(-1)
    present = result.observed.reshape(-1)[flat].reshape(n, keep)
    chosen = np.empty((n, keep, 5), dtype=np.complex128)  # v_p, v_1, v_2, v_n, intent (world)
    chosen[:, :, :4] = result.rvop.reshape(-1, 8)[flat].view(np.complex128).reshape(n, keep, 4)
    intent = np.concatenate([np.zeros(n_entities - n), goal_world])  # robots' own goal vectors
    chosen[:, :, 4] = intent[order] * present
    chosen *= to_body[:, None, None]
    block = obs[:, SELF_DIM:].reshape(n, max_entities, SLOT_DIM)  # a view into obs
    block[:, :keep, FLAG] = present
    block[:, :keep, APEX:] = chosen.view(np.float64)
    return obs
