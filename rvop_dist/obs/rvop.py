"""Vectorised RVOp (thesis pp. 9-10): the truncated reciprocal velocity obstacle of every entity as seen
by every robot, in the WORLD frame. Pure numpy, no MuJoCo.

Entities: 0..num_static-1 are the static obstacles (``Obstacles`` order: circles, polygons,
walls), then entity num_static + j is robot j (a circle of radius 2R). A robot never observes
itself. For each (robot i, entity e) pair the 8 numbers are

    v_p  apex in velocity space: (v_i + v_e)/2 ("rvo") or v_e ("vo"); v_e = 0 for static ones;
    v_1  vector from p_i to the CCW-most (left) candidate point of the contour;
    v_2  vector from p_i to the CW-most (right) candidate point;
    v_n  vector from p_i to the nearest point of the inflated contour (|v_n| = clearance).

How it is vectorised (no Python loop over robots, entities or pieces):

1. Far pairs are dropped with one bounding-disc test per (robot, entity).
2. Circles (cylinders and other robots) seen from outside use a closed form: nearest point x0
   (radial projection), legs = the two tangent points if they are closer than d_max, else the
   two intersections with the sensing circle. This is exactly what the original two-semicircle
   procedure returns from outside (every other candidate it adds lies on the circle inside
   that cone), and the tests check it against ``reference.py``.
3. All other pairs (polygons, walls, and circles the robot penetrates) take the general path:
   every piece of every pair gets fixed candidate slots (straight piece: p1, p2, two d_max
   intersections, foot; arc: two tangent points, two d_max intersections, a1, a2, x0) with a
   validity mask that encodes ``reference.py``'s "add if ..." rules. Valid points are packed per pair
   in the reference insertion order (straight pieces, then arcs, in contour order), and the
   nearest point and the two angular extremes are segmented reductions (``ufunc.reduceat``),
   ties going to the later point as in ``reference.py``.

Angles are compared through the monotone pseudo-angle dot/(|dot| + |cross|) instead of atan2
(same order; arctan2 was the costliest op). Points are complex numbers x + iy (rotation =
product), but dot and cross products are formed from real parts (``rvop_dist.geometry2d``).

Deviation, documented: the nearest point q* is the nearest of ALL candidate points rather than
the nearest of each piece's "last point added". Both give the same q* whenever the robot is
outside the inflated contour (the true nearest point is always some piece's last point: the
foot of a front-facing straight piece or x0 of an arc); they can differ only when the robot
penetrates a polygon, where "last point" may pick a farther arc end point.

Penetration (robot inside an inflated contour) gives finite output: v_n points from the robot to
the nearest contour point (outward), |v_n| is the penetration depth; the legs are whatever the
candidate rules of ``reference.py`` produce (for a penetrated circle they include the end points of the
semicircles, so they depend on the world axes). A robot exactly at a circle's centre uses the
direction (1, 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import ccross, cdot
from rvop_dist.obs.contours import ArcTerms, Contours, StraightTerms, arc_terms, robot_arcs

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

STRAIGHT_SLOTS = 5  # p1, p2, intersection +, intersection -, foot
ARC_SLOTS = 7  # tangent +, tangent -, intersection +, intersection -, a1, a2, x0


@dataclass(frozen=True)
class RVOpResult:
    """RVOp of every entity for every robot. N robots, E = num_static + N entities.

    rvop:     (N, E, 8) float64, WORLD frame ``[v_p, v_1, v_2, v_n]`` (m/s for v_p, metres for
              the rest); zeros where not observed.
    observed: (N, E) bool; False for the robot itself and for entities out of range.
    distance: (N, E) float64, |v_n| in metres, ``inf`` where not observed.
    is_robot: (E,) bool, True for the last N entities.

    A robot inside an inflated contour (contact) still sees a finite v_n, but it points OUT of
    the obstacle (to the nearest contour point) and |v_n| is the penetration depth.
    """

    rvop: FloatArray
    observed: BoolArray
    distance: FloatArray
    is_robot: BoolArray

    @property
    def num_static(self) -> int:
        return int(np.count_nonzero(~self.is_robot))


def compute_rvop(
    positions: FloatArray,
    velocities: FloatArray,
    static: Contours,
    *,
    robot_radius: float,
    sensing_range: float,
    apex: Literal["rvo", "vo"] = "rvo",
    circle_closed_form: bool = True,
) -> RVOpResult:
    """RVOp of all entities seen by all robots (world frame).

    positions, velocities: (N, 2) world frame (m, m/s). static: from ``static_contours`` with
    inflate = robot_radius. sensing_range: d_max (m). apex: "rvo" or "vo".
    circle_closed_form: False routes circles through the general piece path too (same result,
    slower; the tests use it to check both paths).
    """
    if apex not in ("rvo", "vo"):
        raise ValueError(f"apex must be 'rvo' or 'vo', got {apex!r}")
    xy = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
    p = xy[:, 0] + 1j * xy[:, 1]
    n, n_static = len(p), static.num_entities
    n_entities = n_static + n
    d_max = float(sensing_range)

    # bounding discs of all entities; for circles (static ones first, robots last) they are exact
    centre = np.concatenate([static.bounds[:, 0] + 1j * static.bounds[:, 1], p])
    radius = np.concatenate([static.bounds[:, 2], np.full(n, 2.0 * robot_radius)])
    centre_dist = np.abs(p[:, None] - centre)  # (N, E)
    near = centre_dist <= radius + d_max
    near.reshape(-1)[n_static :: n_entities + 1] = False  # not oneself: entity n_static + i for robot i
    closed_form = near & (centre_dist > radius)
    if circle_closed_form:
        closed_form[:, static.num_circles : n_static] = False  # polygons and walls
    else:
        closed_form[:] = False

    found = []  # (robot index, entity index, legs) of the observed pairs of each path
    for path, mask in ((_circle_legs, closed_form), (_contour_legs, near & ~closed_form)):
        robot_idx, entity_idx = np.nonzero(mask)
        if len(robot_idx):
            seen, legs = path(p, robot_idx, entity_idx, centre, radius, static, robot_radius, d_max)
            found.append((robot_idx[seen], entity_idx[seen], legs[seen]))

    # only the observed pairs are written: strided passes over (N, E, 8) are slow
    rvop = np.zeros((n, n_entities, 8))
    observed = np.zeros((n, n_entities), dtype=bool)
    distance = np.full((n, n_entities), np.inf)
    if found:
        robot_idx, entity_idx, legs = (np.concatenate(part) for part in zip(*found, strict=True))
        other_velocity = np.concatenate([np.zeros(n_static), vel[:, 0] + 1j * vel[:, 1]])[entity_idx]
        rows = np.empty((len(robot_idx), 4), dtype=np.complex128)  # v_p, v_1, v_2, v_n
        if apex == "rvo":  # apex in velocity space; static entities have v_B = 0
            rows[:, 0] = 0.5 * (vel[robot_idx, 0] + 1j * vel[robot_idx, 1] + other_velocity)
        else:
            rows[:, 0] = other_velocity
        rows[:, 1:] = legs
        rvop[robot_idx, entity_idx] = rows.view(np.float64)
        observed[robot_idx, entity_idx] = True
        distance[robot_idx, entity_idx] = np.abs(legs[:, 2])
    is_robot = np.arange(n_entities) >= n_static
    return RVOpResult(rvop=rvop, observed=observed, distance=distance, is_robot=is_robot)


# Both paths take the same arguments: p (N,) robot positions as complex numbers; robot_idx,
# entity_idx (K,) the pairs; centres, radii (E,) the entities' bounding discs (exact for
# circles); and return observed (K,) and legs [v_1, v_2, v_n] (K, 3) complex, world frame.


def _circle_legs(
    p: ComplexArray,
    robot_idx: IntArray,
    entity_idx: IntArray,
    centres: ComplexArray,
    radii: FloatArray,
    static: Contours,
    robot_radius: float,
    d_max: float,
) -> tuple[BoolArray, ComplexArray]:
    """Closed form for K circles seen from OUTSIDE (|p - c| > rho).

    Rotating the radial vector x0 - c about c by -angle gives the left (CCW, seen from p)
    point, by +angle the right one.
    """
    p, centre, rho = p[robot_idx], centres[entity_idx], radii[entity_idx]
    rel = p - centre
    dist = np.abs(rel)
    radial = rel * (rho / dist)
    tangent_sq = dist * dist - rho * rho
    # tangent points if they are inside the sensing disc, else where the circle leaves it
    cos = np.where(
        tangent_sq < d_max**2, rho / dist, (tangent_sq + 2.0 * rho * rho - d_max**2) / (2.0 * dist * rho)
    )
    cos = np.minimum(np.maximum(cos, -1.0), 1.0)
    turn = cos + 1j * np.sqrt((1.0 - cos) * (1.0 + cos))
    legs = np.empty((len(p), 3), dtype=np.complex128)
    legs[:, 0] = radial * turn.conjugate()
    legs[:, 1] = radial * turn
    legs[:, 2] = radial
    legs += (centre - p)[:, None]
    return dist - rho <= d_max, legs


def _contour_legs(
    p: ComplexArray,
    robot_idx: IntArray,
    entity_idx: IntArray,
    centres: ComplexArray,
    radii: FloatArray,
    static: Contours,
    robot_radius: float,
    d_max: float,
) -> tuple[BoolArray, ComplexArray]:
    """General path (candidate points of every piece) for K (robot, entity) pairs."""
    k, table, arcs = len(robot_idx), static.piece_table, static.arc_terms
    n_straight, n_static = len(static.straight), static.num_entities
    if entity_idx.max() >= n_static:  # robots inside one another: add their semicircles
        n = len(p)
        extra = arc_terms(robot_arcs(np.stack([p.real, p.imag], axis=1), robot_radius))
        arcs = ArcTerms(*(np.concatenate([a, b]) for a, b in zip(arcs, extra, strict=True)))
        width = max(table.shape[1], 2)
        robot_rows = n_straight + len(static.arcs) + 2 * np.arange(n)[:, None] + np.arange(2)
        table = np.full((n_static + n, width), -1, dtype=np.int64)
        table[:n_static, : static.piece_table.shape[1]] = static.piece_table
        table[n_static:, :2] = robot_rows

    # one row per (pair, piece), pair-major and in reference.py's piece order, ARC_SLOTS slots each
    pieces = table[entity_idx]
    pair, col = np.nonzero(pieces >= 0)
    ids = pieces[pair, col]
    robot_p = p[robot_idx[pair]]
    points = np.empty((len(ids), ARC_SLOTS), dtype=np.complex128)
    valid = np.zeros((len(ids), ARC_SLOTS), dtype=bool)
    is_arc = ids >= n_straight
    if not is_arc.all():
        rows = ~is_arc
        points[rows, :STRAIGHT_SLOTS], valid[rows, :STRAIGHT_SLOTS] = _straight_candidates(
            robot_p[rows], static.straight_terms, ids[rows], d_max
        )
    if is_arc.any():
        points[is_arc], valid[is_arc] = _arc_candidates(
            robot_p[is_arc], arcs, ids[is_arc] - n_straight, d_max
        )

    # pack the valid points; they stay grouped by pair and in insertion order
    flat = np.flatnonzero(valid)
    seen = np.zeros(k, dtype=bool)
    legs = np.zeros((k, 3), dtype=np.complex128)
    if not len(flat):
        return seen, legs
    owner = pair[flat // ARC_SLOTS]
    rel = points.reshape(-1)[flat] - robot_p[flat // ARC_SLOTS]
    new_pair = np.empty(len(flat), dtype=bool)
    new_pair[0] = True
    np.not_equal(owner[1:], owner[:-1], out=new_pair[1:])
    first = np.flatnonzero(new_pair)  # segment starts
    segment = np.cumsum(new_pair) - 1  # segment of every point
    index = np.arange(len(flat))

    dist_sq = cdot(rel, rel)
    nearest_sq = np.minimum.reduceat(dist_sq, first)
    # the first of equally near points, as in reference.py
    v_n = rel[np.minimum.reduceat(np.where(dist_sq == nearest_sq[segment], index, len(index)), first)]
    toward = v_n[segment]
    dot, cross = cdot(toward, rel), ccross(toward, rel)  # cross(v_n, v_n) is exactly 0
    denominator = np.abs(dot) + np.abs(cross)
    # pseudo-angle: decreases strictly with |theta| in [0, pi]; a point at the robot is theta 0
    cos_like = np.divide(dot, denominator, out=np.ones_like(denominator), where=denominator > 0)
    left = _last_argmin(np.where(cross >= 0.0, cos_like, np.inf), first, segment, index)
    right = _last_argmin(np.where(cross <= 0.0, cos_like, np.inf), first, segment, index)

    pairs = owner[first]
    seen[pairs] = nearest_sq <= d_max**2
    legs[pairs, 0] = rel[left]
    legs[pairs, 1] = rel[right]
    legs[pairs, 2] = v_n
    return seen, legs


def _last_argmin(score: FloatArray, first: IntArray, segment: IntArray, index: IntArray) -> IntArray:
    """Per segment, the index of the minimum of ``score``; ties go to the LAST (as in ``reference.py``)."""
    lowest = np.minimum.reduceat(score, first)
    return np.maximum.reduceat(np.where(score == lowest[segment], index, -1), first)


def _straight_candidates(
    p: ComplexArray, terms: StraightTerms, rows: IntArray, d_max: float
) -> tuple[ComplexArray, BoolArray]:
    """Candidate slots of M straight pieces ``terms[rows]`` seen from p (M,).

    Returns points (M, 5) and validity (M, 5), slots in reference.py's insertion order: p1, p2,
    intersection (+), intersection (-), foot of the perpendicular.
    """
    normal, p1, p2, edge, edge_sq, length = terms.take(rows)
    d_sq = d_max**2
    foot = p1 + edge * (cdot(p - p1, edge) / edge_sq)
    to_foot = foot - p
    foot_sq = to_foot.real**2 + to_foot.imag**2
    # too far, or the robot sees the piece from the inner side (back-face culling)
    keep = (foot_sq <= d_sq) & (cdot(to_foot, normal) >= 0.0)
    step = edge * (np.sqrt(np.maximum(d_sq - foot_sq, 0.0)) / length)
    points = np.empty((len(p), STRAIGHT_SLOTS), dtype=np.complex128)
    points[:, 0], points[:, 1], points[:, 4] = p1, p2, foot
    points[:, 2], points[:, 3] = foot + step, foot - step
    ends = points[:, :2] - p[:, None]
    near = (ends.real**2 + ends.imag**2 < d_sq) & keep[:, None]
    on_segment = cdot(p1[:, None] - points[:, 2:], p2[:, None] - points[:, 2:]) <= 0.0
    valid = np.empty((len(p), STRAIGHT_SLOTS), dtype=bool)
    valid[:, :2] = near
    valid[:, 2:4] = on_segment[:, :2] & (keep & ~(near[:, 0] & near[:, 1]))[:, None]  # < 2 ends added
    valid[:, 4] = on_segment[:, 2] & keep
    return points, valid


def _arc_candidates(
    p: ComplexArray, terms: ArcTerms, rows: IntArray, d_max: float
) -> tuple[ComplexArray, BoolArray]:
    """Candidate slots of M arcs ``terms[rows]`` seen from p (M,).

    Returns points (M, 7) and validity (M, 7), slots in reference.py's insertion order: tangent (+),
    tangent (-), intersection (+), intersection (-), a1, a2, x0. The tangent branch uses slots
    0, 1, 6; the other branch slots 2..6.
    """
    centre, rho, a1, a2, w1, w2 = terms.take(rows)
    d_sq = d_max**2
    rel = p - centre
    dist = np.abs(rel)
    at_centre = dist == 0.0
    safe = dist + at_centre  # 1 at the centre, where any direction will do: (1, 0)
    unit = rel / safe
    unit.real += at_centre
    radial = unit * rho
    cos_gamma = (dist * dist + rho * rho - d_sq) / (2.0 * safe * rho)
    cosines = np.empty((len(p), 2))
    cosines[:, 0] = np.minimum(rho / safe, 1.0)  # tangent points
    cosines[:, 1] = np.minimum(np.maximum(cos_gamma, -1.0), 1.0)  # intersections with the sensing circle
    turn = cosines + 1j * np.sqrt((1.0 - cosines) * (1.0 + cosines))

    points = np.empty((len(p), ARC_SLOTS), dtype=np.complex128)
    points[:, 0:4:2] = centre[:, None] + radial[:, None] * turn
    points[:, 1:4:2] = centre[:, None] + radial[:, None] * turn.conjugate()
    points[:, 4], points[:, 5], points[:, 6] = a1, a2, centre + radial
    to_point = points - p[:, None]
    dist_sq = to_point.real**2 + to_point.imag**2
    keep = dist_sq[:, 6] <= d_sq
    near = dist_sq < d_sq
    from_centre = points - centre[:, None]
    on_arc = (ccross(w1[:, None], from_centre) >= 0.0) & (ccross(w2[:, None], from_centre) >= 0.0)

    valid = np.empty((len(p), ARC_SLOTS), dtype=bool)
    valid[:, :2] = near[:, :2] & on_arc[:, :2] & keep[:, None]
    other_branch = keep & ~(valid[:, 0] | valid[:, 1])
    has_cuts = other_branch & ~at_centre & (np.abs(cos_gamma) < 1.000001)
    valid[:, 2:4] = on_arc[:, 2:4] & has_cuts[:, None]
    valid[:, 4:6] = near[:, 4:6] & other_branch[:, None]
    valid[:, 6] = on_arc[:, 6] & keep
    return points, valid
