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
  current velocity, which keeps it simple and conservative. The nearest point comes from the
  obstacle itself (circle, or the convex polygon / wall edges recovered from the contour's
  straight pieces): clearance = signed distance to the obstacle - inflation.
* ``overlap_lines``: the filter's line for a neighbour already within the combined radius.
"""

from __future__ import annotations

from typing import NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import det, dot, pair, perp
from rvop_dist.obs.contours import Contours

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_X_AXIS = np.array([1.0, 0.0])
_Scalar = TypeVar("_Scalar", bound=np.generic)


def take_rows(a: npt.NDArray[_Scalar], index: npt.NDArray[np.intp]) -> npt.NDArray[_Scalar]:
    """``a[b, index[b, j]]`` for (B, K) ``index``: ``take_along_axis`` along axis 1 as plain fancy
    indexing, which keeps any trailing axes of ``a`` and costs a third as much on small arrays."""
    return a[np.arange(len(index))[:, None], index]


def left_leg(rel: FloatArray, radius: float | FloatArray) -> FloatArray:
    """Unit direction of the left tangent from the origin to a disc of ``radius`` at ``rel``."""
    dsq = dot(rel, rel)
    leg = np.sqrt(np.maximum(dsq - radius**2, 0.0))
    x, y = rel[..., 0], rel[..., 1]
    return pair(x * leg - y * radius, x * radius + y * leg) / dsq[..., None]


def right_leg(rel: FloatArray, radius: float | FloatArray) -> FloatArray:
    dsq = dot(rel, rel)
    leg = np.sqrt(np.maximum(dsq - radius**2, 0.0))
    x, y = rel[..., 0], rel[..., 1]
    return pair(x * leg + y * radius, -x * radius + y * leg) / dsq[..., None]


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
    disc_dir = -perp(unit_w)  # (w_y, -w_x)
    disc_u = (r * np.where(apart, inv_tau, inv_dt) - w_len)[..., None] * unit_w

    # The left leg where det(rel_pos, w) > 0, else minus the right one, as one formula with the
    # sign s = +-1 on the terms with the leg length: the values of ``left_leg`` and ``-right_leg``
    # (a sign flip is exact; at most an exact zero may differ in sign), at half the cost. Legs are
    # only used when apart, so dsq > r_sq > 0 there.
    sign = np.where(det(rel_pos, w) > 0.0, 1.0, -1.0)
    leg = np.sqrt(np.maximum(dsq - r_sq, 0.0))
    x, y = rel_pos[..., 0], rel_pos[..., 1]
    leg_dir = pair((sign * x) * leg - y * r, x * r + (sign * y) * leg) / dsq[..., None]
    leg_u = dot(rel_vel, leg_dir)[..., None] * leg_dir - rel_vel

    direction = np.where(on_disc[..., None], disc_dir, leg_dir)
    u = np.where(on_disc[..., None], disc_u, leg_u)
    return velocity + responsibility[..., None] * u, direction


class _Shapes(NamedTuple):
    """A ``Contours`` as shapes: circles (centre, inflated radius) and, for every other entity
    (convex polygon or wall), its edges before inflation, padded to W by repeating the first:
    start (E', W, 2), edge vector, 1 / |edge|^2, outward unit normal; and the inflation (E',)."""

    centre: FloatArray
    rho: FloatArray
    start: FloatArray
    edge: FloatArray
    inv_len_sq: FloatArray
    out_normal: FloatArray
    inflate: FloatArray


# The last contours used (Contours is frozen, so identity is enough): the map rarely changes.
_shapes_cache: list[tuple[Contours, _Shapes]] = []


def _shapes(contours: Contours) -> _Shapes:
    if _shapes_cache and _shapes_cache[0][0] is contours:
        return _shapes_cache[0][1]
    nc, n_straight = contours.num_circles, len(contours.straight)
    table = contours.piece_table[nc:]
    ids = np.where((table >= 0) & (table < n_straight), table, -1)
    # straight pieces come first in an entity's row: pad with its first one (same min and max)
    ids = np.where(ids >= 0, ids, ids[:, :1])[:, : int((ids >= 0).sum(axis=1).max(initial=1))]
    s = contours.straight[ids] if len(ids) else np.zeros((0, 1, 6))
    # (the table of a map without obstacles has no columns: argmax over none is an error)
    first_arc = np.argmax(table >= n_straight, axis=1) if table.shape[1] else np.zeros(0, np.intp)
    inflate = (
        contours.arcs[table[np.arange(len(table)), first_arc] - n_straight, 2] if len(ids) else np.zeros(0)
    )
    n_in = s[..., 0:2]
    start = s[..., 2:4] + inflate[:, None, None] * n_in  # the straight piece is the edge moved out
    edge = s[..., 4:6] - s[..., 2:4]
    shapes = _Shapes(
        contours.bounds[:nc, :2], contours.bounds[:nc, 2], start, edge, 1.0 / dot(edge, edge), -n_in, inflate
    )
    _shapes_cache[:] = [(contours, shapes)]
    return shapes


def contour_clearance(
    positions: FloatArray, contours: Contours, *, within: float = np.inf
) -> tuple[FloatArray, FloatArray]:
    """Nearest point of every static entity's inflated contour, for every robot.

    positions (B, 2). Returns (normal (B, E, 2), clearance (B, E)): ``normal`` is the unit vector
    from the robot into the obstacle at its nearest contour point, ``clearance`` the distance to
    that point, negative inside the contour (minus the penetration depth). The inflated contour is
    the obstacle grown by the inflation, so clearance = signed distance to the obstacle - inflation.
    Polygons and walls whose bounding disc is ``within`` or farther get clearance inf (not computed).
    """
    sh = _shapes(contours)
    nc = contours.num_circles
    to_c = sh.centre - positions[:, None, :]  # circles: closed form
    dc = np.sqrt(dot(to_c, to_c))
    normal = np.zeros((len(positions), contours.num_entities, 2))
    normal[:, :nc] = np.where((dc > 0.0)[..., None], to_c / np.where(dc > 0.0, dc, 1.0)[..., None], _X_AXIS)
    clearance = np.full((len(positions), contours.num_entities), np.inf)
    clearance[:, :nc] = dc - sh.rho
    # convex polygons and walls, only the (robot, entity) pairs whose bounding disc is near
    to_b = contours.bounds[nc:, :2] - positions[:, None, :]
    rows, ents = np.nonzero(np.sqrt(dot(to_b, to_b)) - contours.bounds[nc:, 2] < within)
    if rows.size:
        n, c = _polygon_clearance(positions[rows], ents, sh)
        normal[rows, nc + ents], clearance[rows, nc + ents] = n, c
    return normal, clearance


def _polygon_clearance(
    pos: FloatArray, ents: npt.NDArray[np.intp], sh: _Shapes
) -> tuple[FloatArray, FloatArray]:
    """``contour_clearance`` of polygon/wall ``ents`` (P,) (indices among them) from ``pos`` (P, 2):
    outside, the nearest edge point; inside, the nearest edge line."""
    start, edge, out_normal = sh.start[ents], sh.edge[ents], sh.out_normal[ents]  # (P, W, 2)
    rel = pos[:, None, :] - start
    t = np.clip(dot(rel, edge) * sh.inv_len_sq[ents], 0.0, 1.0)
    from_edge = rel - t[..., None] * edge
    dsq = dot(from_edge, from_edge)
    beyond = dot(rel, out_normal)
    every = np.arange(len(ents))
    nearest, deepest = np.argmin(dsq, axis=1), np.argmax(beyond, axis=1)
    depth = beyond[every, deepest]
    inside = depth < 0.0  # strictly inside every edge line (never for a wall: its two sides cancel)
    dist = np.sqrt(dsq[every, nearest])
    on_edge = ~inside & (dist <= 0.0)
    away = from_edge[every, nearest] / np.where(on_edge, 1.0, dist)[:, None]
    normal = np.where((inside | on_edge)[:, None], -out_normal[every, deepest], -away)
    return normal, np.where(inside, depth, dist) - sh.inflate[ents]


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
    normal, clearance = contour_clearance(positions, contours, within=reach + margin)
    gap = clearance - margin
    near = gap < reach
    k = int(near.sum(axis=1).max(initial=0))
    order = np.argsort(np.where(near, gap, np.inf), axis=1, kind="stable")[:, :k]
    n, valid = take_rows(normal, order), take_rows(near, order)
    gap = np.where(valid, take_rows(gap, order), 0.0)  # padding: inf -> a harmless 0
    return n * (gap * inv_tau)[..., None], perp(n), valid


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
