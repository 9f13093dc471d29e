"""Slow, loop-based transcription of the RVOp algorithm (thesis pp. 9-10) for ONE robot and ONE entity.

Only the tests use it, as an independent reference for the vectorised ``rvop.compute_rvop``.
It follows the algorithm's description step by step with plain Python floats. World frame, metres.
"""

from __future__ import annotations

import math

import numpy as np


# Its own plain-float helpers on purpose, not rvop_dist.geometry2d's: the tests compare the
# vectorised code against this file, so the two share no code.
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _norm(a):
    return math.hypot(a[0], a[1])


def _rotate_about(centre, point, angle):
    """Rotate ``point`` about ``centre`` by ``angle`` (CCW positive)."""
    dx, dy = point[0] - centre[0], point[1] - centre[1]
    c, s = math.cos(angle), math.sin(angle)
    return (centre[0] + c * dx - s * dy, centre[1] + s * dx + c * dy)


def on_arc(x, centre, a1, a2, mid) -> bool:
    """Arc membership: x on the same side as the midpoint of both lines (c, a1), (c, a2)."""
    r1, r2, rm, rx = _sub(a1, centre), _sub(a2, centre), _sub(mid, centre), _sub(x, centre)
    return _cross(r1, rx) * _cross(r1, rm) >= 0.0 and _cross(r2, rx) * _cross(r2, rm) >= 0.0


def straight_candidates(p, piece, d_max: float) -> list[tuple[float, float]]:
    """Candidate points of one straight piece ``[n, p1, p2]`` seen from p, in the order added."""
    n, p1, p2 = (piece[0], piece[1]), (piece[2], piece[3]), (piece[4], piece[5])
    e = _sub(p2, p1)
    t = _dot(_sub(p, p1), e) / _dot(e, e)
    foot = (p1[0] + t * e[0], p1[1] + t * e[1])
    to_foot = _sub(foot, p)
    if _norm(to_foot) > d_max or _dot(to_foot, n) < 0.0:  # too far, or seen from the inner side
        return []
    points = [q for q in (p1, p2) if _norm(_sub(q, p)) < d_max]

    def on_segment(x):
        return _dot(_sub(p1, x), _sub(p2, x)) <= 0.0

    if len(points) < 2:
        # line/circle intersections: foot +- s * unit direction, s^2 + |foot - p|^2 = d_max^2
        half = math.sqrt(max(d_max**2 - _dot(to_foot, to_foot), 0.0)) / _norm(e)
        for sign in (1.0, -1.0):
            x = (foot[0] + sign * half * e[0], foot[1] + sign * half * e[1])
            if on_segment(x):
                points.append(x)
    if on_segment(foot):
        points.append(foot)
    return points


def arc_candidates(p, arc, d_max: float) -> list[tuple[float, float]]:
    """Candidate points of one arc ``[c, rho, a1, a2, m]`` seen from p, in the order added."""
    c, rho = (arc[0], arc[1]), arc[2]
    a1, a2, mid = (arc[3], arc[4]), (arc[5], arc[6]), (arc[7], arc[8])
    rel = _sub(p, c)
    dist = _norm(rel)
    direction = (rel[0] / dist, rel[1] / dist) if dist > 0.0 else (1.0, 0.0)  # centre: any direction
    x0 = (c[0] + rho * direction[0], c[1] + rho * direction[1])
    if _norm(_sub(x0, p)) > d_max:
        return []
    points = []
    beta = math.acos(min(rho / dist, 1.0)) if dist > 0.0 else 0.0
    for sign in (1.0, -1.0):
        tangent = _rotate_about(c, x0, sign * beta)
        if _norm(_sub(tangent, p)) < d_max and on_arc(tangent, c, a1, a2, mid):
            points.append(tangent)
    if points:
        if on_arc(x0, c, a1, a2, mid):
            points.append(x0)
        return points
    if dist > 0.0:
        cos_gamma = (dist**2 + rho**2 - d_max**2) / (2.0 * dist * rho)
        if abs(cos_gamma) < 1.000001:
            gamma = math.acos(min(max(cos_gamma, -1.0), 1.0))
            for sign in (1.0, -1.0):
                x = _rotate_about(c, x0, sign * gamma)
                if on_arc(x, c, a1, a2, mid):
                    points.append(x)
    for q in (a1, a2):
        if _norm(_sub(q, p)) < d_max:
            points.append(q)
    if on_arc(x0, c, a1, a2, mid):
        points.append(x0)
    return points


def reference_rvop(
    position,
    velocity,
    other_velocity,
    straight,
    arcs,
    *,
    sensing_range: float,
    apex: str = "rvo",
    nearest: str = "min",
) -> tuple[bool, np.ndarray]:
    """RVOp of one entity seen by one robot: (observed, [v_p, v_1, v_2, v_n] (8,), world frame).

    straight (s, 6) and arcs (a, 9) are the entity's pieces in contour order.
    nearest="last": each piece's nearest candidate is the last point it added (the original rule);
    nearest="min": the nearest of all candidate points (what ``compute_rvop`` does). They agree
    whenever the robot is outside the inflated contour.
    """
    p = (float(position[0]), float(position[1]))
    all_points: list[tuple[float, float]] = []
    piece_nearest: list[tuple[float, float]] = []
    for piece in straight:
        pts = straight_candidates(p, [float(v) for v in piece], sensing_range)
        all_points += pts
        piece_nearest += pts[-1:]
    for arc in arcs:
        pts = arc_candidates(p, [float(v) for v in arc], sensing_range)
        all_points += pts
        piece_nearest += pts[-1:]
    pool = piece_nearest if nearest == "last" else all_points
    best, best_dist = None, math.inf
    for q in pool:
        d = _norm(_sub(q, p))
        if d < best_dist:
            best, best_dist = q, d
    if best is None or best_dist > sensing_range:
        return False, np.zeros(8)
    v_n = _sub(best, p)
    # v_n itself (theta = 0) is among the points, so both sides are always overwritten below
    left, left_theta, right, right_theta = v_n, -math.inf, v_n, math.inf
    for q in all_points:
        s = _sub(q, p)
        theta = math.atan2(_cross(v_n, s), _dot(v_n, s))
        if theta >= 0.0 and theta >= left_theta:  # ties go to the later point
            left, left_theta = s, theta
        if theta <= 0.0 and theta <= right_theta:
            right, right_theta = s, theta
    v_a = (float(velocity[0]), float(velocity[1]))
    v_b = (float(other_velocity[0]), float(other_velocity[1]))
    v_p = ((v_a[0] + v_b[0]) / 2.0, (v_a[1] + v_b[1]) / 2.0) if apex == "rvo" else v_b
    return True, np.array([*v_p, *left, *right, *v_n])
