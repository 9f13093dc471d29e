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

from rvop_dist.obs.contours import Contours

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


def contour_clearance(positions: FloatArray, contours: Contours) -> tuple[FloatArray, FloatArray]:
    """Nearest point of every static entity's inflated contour, for every robot.

    positions (B, 2). Returns (normal (B, E, 2), clearance (B, E)): ``normal`` is the unit vector
    from the robot into the obstacle at its nearest contour point, ``clearance`` the distance to
    that point, negative when the robot is inside the contour (penetration depth).
    """
    pos = positions[:, None, :]
    s = contours.straight
    # Straight pieces: nearest point of the segment; inside when on the obstacle side of its line.
    p1, edge, n_in = s[:, 2:4], s[:, 4:6] - s[:, 2:4], s[:, 0:2]
    rel1 = p1 - pos
    t = np.clip(-dot(rel1, edge) / dot(edge, edge), 0.0, 1.0)
    to_s = rel1 + t[..., None] * edge
    dist_s = np.sqrt(dot(to_s, to_s))
    inside_s = dot(rel1, n_in) < 0.0
    # from the robot into the obstacle; a robot exactly on the contour takes the piece's normal
    normal_s = np.where(
        (dist_s > 0.0)[..., None],
        to_s / np.where(dist_s > 0.0, dist_s, 1.0)[..., None] * np.where(inside_s, -1.0, 1.0)[..., None],
        n_in,
    )
    # Arcs: the radial projection when it falls on the arc, else the nearer end point.
    a, terms = contours.arcs, contours.arc_terms
    centre, rho = a[:, 0:2], a[:, 2]
    w1 = np.stack([terms.w1.real, terms.w1.imag], axis=-1)
    w2 = np.stack([terms.w2.real, terms.w2.imag], axis=-1)
    from_c = pos - centre
    dc = np.sqrt(dot(from_c, from_c))
    radial = (det(w1, from_c) >= 0.0) & (det(w2, from_c) >= 0.0) & (dc > 0.0)
    to_a1, to_a2 = a[:, 3:5] - pos, a[:, 5:7] - pos
    d1, d2 = dot(to_a1, to_a1), dot(to_a2, to_a2)
    to_end = np.where((d1 <= d2)[..., None], to_a1, to_a2)
    to_a = np.where(radial[..., None], from_c * (rho / np.where(dc > 0.0, dc, 1.0) - 1.0)[..., None], to_end)
    dist_a = np.sqrt(dot(to_a, to_a))
    inside_a = dc < rho
    normal_a = np.where(
        (dist_a > 0.0)[..., None],
        to_a / np.where(dist_a > 0.0, dist_a, 1.0)[..., None] * np.where(inside_a, -1.0, 1.0)[..., None],
        normalize(-from_c),
    )
    # Per entity, the piece nearest to the robot; index -1 (table padding) hits the inf column.
    dist = np.concatenate([dist_s, dist_a, np.full((len(positions), 1), np.inf)], axis=1)
    signed = np.concatenate(
        [np.where(inside_s, -dist_s, dist_s), np.where(inside_a, -dist_a, dist_a)], axis=1
    )
    normals = np.concatenate([normal_s, normal_a], axis=1)
    pieces = contours.piece_table[None]  # (1, E, P)
    best = np.take_along_axis(pieces, np.argmin(dist[:, pieces[0]], axis=2)[..., None], axis=2)[..., 0]
    return np.take_along_axis(normals, best[..., None], axis=1), np.take_along_axis(signed, best, axis=1)


def contour_lines(
    positions: FloatArray,
    contours: Contours,
    *,
    margin: float,
    inv_tau: float,
    reach: float,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One line per static entity whose gap (clearance - margin) is below ``reach``, nearest first:
    {v : v . n <= gap * inv_tau}. Farther entities are dropped: with |v| <= v_max their line cannot
    bind once gap * inv_tau >= v_max, so ``reach`` = v_max * tau. Returns (point, direction, valid),
    (B, K, 2), (B, K, 2), (B, K), K = the most entities any robot keeps."""
    n_rows = len(positions)
    if contours.num_entities == 0:
        return np.zeros((n_rows, 0, 2)), np.zeros((n_rows, 0, 2)), np.zeros((n_rows, 0), bool)
    normal, clearance = contour_clearance(positions, contours)
    gap = clearance - margin
    near = gap < reach
    k = int(near.sum(axis=1).max(initial=0))
    order = np.argsort(np.where(near, gap, np.inf), axis=1, kind="stable")[:, :k]
    n = np.take_along_axis(normal, order[..., None], axis=1)
    point = n * (np.take_along_axis(gap, order, axis=1) * inv_tau)[..., None]
    return point, perp(n), np.take_along_axis(near, order, axis=1)


def overlap_lines(
    rel_pos: FloatArray,
    rel_vel: FloatArray,
    velocity: FloatArray,
    responsibility: FloatArray,
    *,
    combined_radius: FloatArray,
    inv_tau: float,
) -> tuple[FloatArray, FloatArray]:
    """Lines for neighbours already closer than ``combined_radius`` (arguments as ``agent_lines``).

    Every relative velocity is then in the velocity obstacle, so ORCA's nearest-boundary rule has
    nothing to hold on to (RVO2 resolves the overlap within one time step, a hard push). Instead,
    like an obstacle line: the closing speed along n = rel_pos / |rel_pos| becomes at most
    gap / tau (gap < 0: they separate at |gap| / tau), and A takes its share of the change u.
    A neighbour at the same position has no direction and gives no constraint (zero direction).
    """
    dist = np.sqrt(dot(rel_pos, rel_pos))
    n = rel_pos / np.where(dist > 0.0, dist, 1.0)[..., None]
    gap = dist - combined_radius
    u = (gap * inv_tau - dot(rel_vel, n))[..., None] * n
    return velocity + responsibility[..., None] * u, perp(n)
