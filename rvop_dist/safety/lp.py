"""RVO2's incremental 2-D linear programs, batched over rows (robots), pure numpy.

Shared by the ORCA baseline (``rvop_dist.eval.orca``) and the safety filter. A line is a point p
and a unit direction d; its allowed half-plane is the left side, {v : det(d, p - v) <= 0}, and
det(d, p - v) is the (signed) distance by which v violates it. Every program also keeps v inside
the speed disc |v| <= radius.

* ``linear_program1``: the best point on one line, given the earlier lines (a 1-D interval);
* ``linear_program2``: Seidel-style incremental LP: the point closest to ``opt`` (or furthest
  along a direction) in all half-planes, visiting each line once and re-solving on it only when
  the current optimum violates it;
* ``linear_program3``: the infeasible case: the least-violating velocity, i.e. the minimum over v
  of the largest violation of the soft lines, with the first ``n_obstacle_slots`` lines hard.

The loops run over line slots, vectorised over rows; invalid slots (padding) are skipped.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import det, dot, normalize, perp

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

RVO_EPSILON = 1e-5  # same tolerance as RVO2 for parallel lines and "already covered" tests


def linear_program1(
    points: FloatArray,
    dirs: FloatArray,
    prior_valid: BoolArray,
    radius: float,
    opt: FloatArray,
    direction_opt: bool,
    eps: float = RVO_EPSILON,
) -> tuple[BoolArray, FloatArray]:
    """Best point on the last line of ``points``/``dirs`` (R, i+1, 2) inside the earlier valid
    lines and the speed disc. Returns (feasible (R,), point (R, 2))."""
    p, d = points[:, -1], dirs[:, -1]
    pd = dot(p, d)
    disc = pd**2 + radius**2 - dot(p, p)
    feasible = disc >= 0.0
    root = np.sqrt(np.maximum(disc, 0.0))
    t_left, t_right = -pd - root, -pd + root
    if points.shape[1] > 1:
        pj, dj = points[:, :-1], dirs[:, :-1]
        den = det(d[:, None], dj)
        num = det(dj, p[:, None] - pj)
        parallel = np.abs(den) <= eps
        feasible &= ~np.any(prior_valid & parallel & (num < 0.0), axis=1)
        t = num / np.where(parallel, 1.0, den)
        bounding = prior_valid & ~parallel
        t_right = np.minimum(t_right, np.where(bounding & (den >= 0.0), t, np.inf).min(axis=1))
        t_left = np.maximum(t_left, np.where(bounding & (den < 0.0), t, -np.inf).max(axis=1))
    feasible &= t_left <= t_right
    if direction_opt:
        t_best = np.where(dot(opt, d) > 0.0, t_right, t_left)
    else:
        t_best = np.minimum(np.maximum(dot(d, opt - p), t_left), t_right)
    return feasible, p + t_best[:, None] * d


def linear_program2(
    points: FloatArray,
    dirs: FloatArray,
    valid: BoolArray,
    radius: float,
    opt: FloatArray,
    direction_opt: bool,
    eps: float = RVO_EPSILON,
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Incremental 2-D LP, batched over rows: the point of the disc |v| <= radius that is left of
    every valid line and closest to ``opt`` (or, with ``direction_opt``, furthest along the unit
    vector ``opt``). points/dirs (B, L, 2), valid (B, L), opt (B, 2).

    Returns (result (B, 2), fail (B,)): fail is the slot of the first line that made the problem
    infeasible (result is then the optimum of the earlier lines) or L when feasible. ``eps``: lines
    whose directions' cross product is at most this are treated as parallel (RVO2's 1e-5).
    """
    n_rows, n_slots = valid.shape
    if direction_opt:
        result = opt * radius
    else:
        speed = np.sqrt(dot(opt, opt))[:, None]
        result = np.where(speed > radius, opt * (radius / np.where(speed > 0, speed, 1.0)), opt)
    fail = np.full(n_rows, n_slots, dtype=np.int64)
    for i in range(n_slots):
        violated = (fail == n_slots) & valid[:, i] & (det(dirs[:, i], points[:, i] - result) > 0.0)
        rows = np.flatnonzero(violated)
        if rows.size == 0:
            continue
        ok, new = linear_program1(
            points[rows, : i + 1],
            dirs[rows, : i + 1],
            valid[rows, :i],
            radius,
            opt[rows],
            direction_opt,
            eps,
        )
        result[rows[ok]] = new[ok]
        fail[rows[~ok]] = i
    return result, fail


def linear_program3(
    points: FloatArray,
    dirs: FloatArray,
    valid: BoolArray,
    n_obstacle_slots: int,
    begin: npt.NDArray[np.int64],
    radius: float,
    result: FloatArray,
) -> FloatArray:
    """Fallback when the LP is infeasible: keep obstacle lines hard and minimise the largest
    violation of the robot lines, by a 1-D sweep of LPs over each violated line's projection.
    Rows start at slot ``begin`` (B,) with the partial ``result`` (B, 2); returns (B, 2)."""
    result = result.copy()
    distance = np.zeros(len(result))
    k = n_obstacle_slots
    for i in range(int(begin.min()), valid.shape[1]):
        p_i, d_i = points[:, i], dirs[:, i]
        need = (i >= begin) & valid[:, i] & (det(d_i, p_i - result) > distance)
        rows = np.flatnonzero(need)
        if rows.size == 0:
            continue
        pi, di = p_i[rows, None], d_i[rows, None]
        pj, dj = points[rows, k:i], dirs[rows, k:i]
        det_ij = det(di, dj)
        parallel = np.abs(det_ij) <= RVO_EPSILON
        along = det(dj, pi - pj) / np.where(parallel, 1.0, det_ij)
        proj_point = np.where(parallel[..., None], 0.5 * (pi + pj), pi + along[..., None] * di)
        proj_valid = valid[rows, k:i] & ~(parallel & (dot(di, dj) > 0.0))
        lines_p = np.concatenate([points[rows, :k], proj_point], axis=1)
        lines_d = np.concatenate([dirs[rows, :k], normalize(dj - di)], axis=1)
        lines_v = np.concatenate([valid[rows, :k], proj_valid], axis=1)
        new, fail = linear_program2(lines_p, lines_d, lines_v, radius, perp(d_i[rows]), True)
        good = fail == lines_v.shape[1]
        result[rows[good]] = new[good]
        distance[rows] = det(d_i[rows], p_i[rows] - result[rows])
    return result
