"""Half-planes in velocity space for reciprocal collision avoidance, pure numpy.

Shared by the ORCA baseline (``rvop_dist.eval.orca``) and the safety filter. A line is a point p
and a unit direction d (arrays (..., 2)); the allowed velocities are on its left,
{v : det(d, p - v) <= 0}.

* ``agent_lines``: ORCA's line against each neighbour robot (van den Berg et al. 2011): u is the
  smallest change of the relative velocity that leaves the velocity obstacle truncated at the
  horizon tau, and the robot takes its share of u.
* ``contour_lines``: one line per static obstacle, at the nearest point of its inflated contour
  (``rvop_dist.obs.contours``): the speed towards that point is at most gap / tau. Obstacles are
  convex, so the tangent line at the nearest point separates the robot from the whole obstacle
  and the robot cannot reach it within tau. Unlike RVO2's edge lines it does not depend on the
  current velocity, which keeps it simple and conservative.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def det(a: FloatArray, b: FloatArray) -> FloatArray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def perp(a: FloatArray) -> FloatArray:
    """Rotate by +90 degrees."""
    return np.stack([-a[..., 1], a[..., 0]], axis=-1)


def normalize(a: FloatArray) -> FloatArray:
    n = np.sqrt(dot(a, a))[..., None]
    return a / np.where(n > 0.0, n, 1.0)


def left_leg(rel: FloatArray, radius: float | FloatArray) -> FloatArray:
    """Unit direction of the left tangent from the origin to a disc of ``radius`` at ``rel``."""
    dsq = dot(rel, rel)
    leg = np.sqrt(np.maximum(dsq - radius**2, 0.0))
    x, y = rel[..., 0], rel[..., 1]
    return np.stack([x * leg - y * radius, x * radius + y * leg], axis=-1) / dsq[..., None]


def right_leg(rel: FloatArray, radius: float | FloatArray) -> FloatArray:
    dsq = dot(rel, rel)
    leg = np.sqrt(np.maximum(dsq - radius**2, 0.0))
    x, y = rel[..., 0], rel[..., 1]
    return np.stack([x * leg + y * radius, -x * radius + y * leg], axis=-1) / dsq[..., None]


def agent_lines(
    rel_pos: FloatArray,
    rel_vel: FloatArray,
    velocity: FloatArray,
    responsibility: FloatArray,
    *,
    combined_radius: float | FloatArray,
    inv_tau: float,
    inv_dt: float,
) -> tuple[FloatArray, FloatArray]:
    """ORCA lines against neighbour robots. rel_pos = p_B - p_A, rel_vel = v_A - v_B: (A, M, 2);
    velocity (A, 1, 2); responsibility (A, M) share of u taken by A (0.5 or 1); combined_radius
    r_A + r_B, a number or (A, M). Returns (point, direction), (A, M, 2) each: the allowed side is
    left of ``direction``, through ``point`` = v_A + responsibility * u (ORCA's line)."""
    dsq = dot(rel_pos, rel_pos)
    r, r_sq = combined_radius, combined_radius**2
    apart = dsq > r_sq
    # Cut-off centre at rel_pos / tau when apart; at rel_pos / dt when already overlapping.
    w = rel_vel - np.where(apart, inv_tau, inv_dt)[..., None] * rel_pos
    w_sq = dot(w, w)
    dot1 = dot(w, rel_pos)
    on_disc = ~apart | ((dot1 < 0.0) & (dot1**2 > r_sq * w_sq))
    w_len = np.sqrt(w_sq)
    unit_w = w / np.where(w_len > 0.0, w_len, 1.0)[..., None]
    disc_dir = np.stack([unit_w[..., 1], -unit_w[..., 0]], axis=-1)
    disc_u = (r * np.where(apart, inv_tau, inv_dt) - w_len)[..., None] * unit_w

    left = det(rel_pos, w) > 0.0  # legs are only used when apart, so dsq > r_sq > 0 there
    leg_dir = np.where(left[..., None], left_leg(rel_pos, r), -right_leg(rel_pos, r))
    leg_u = dot(rel_vel, leg_dir)[..., None] * leg_dir - rel_vel

    direction = np.where(on_disc[..., None], disc_dir, leg_dir)
    u = np.where(on_disc[..., None], disc_u, leg_u)
    return velocity + responsibility[..., None] * u, direction
