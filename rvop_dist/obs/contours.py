"""Inflated obstacle contours (thesis pp. 16-17): the boundary of each obstacle's Minkowski sum with a
disc of radius ``inflate`` (the robot radius R), as flat arrays of pieces. World frame, metres.

Two piece kinds, each row owned by one entity (``*_owner``, an entity index):

* straight (S, 6): ``[n_x, n_y, p1x, p1y, p2x, p2y]``; n is the unit normal pointing INTO the
  obstacle, p1/p2 the end points (already offset outward by R).
* arc (A, 9): ``[c_x, c_y, rho, a1x, a1y, a2x, a2y, m_x, m_y]``; centre, radius, end points and
  the arc midpoint, which says which of the two arcs between a1 and a2 is meant.

Per obstacle type (entities in ``Obstacles`` order: circles, then polygons, then walls):

* circle (c, r): two semicircles of radius r + R with end points c +- (r + R, 0), upper one first.
* convex CCW polygon x_0..x_{k-1}: for edge x_{i-1} -> x_i (i = 0..k-1) the outward normal
  n_i = (dy, -dx)/|d|, a straight piece x_{i-1} + R n_i -> x_i + R n_i with stored normal -n_i;
  at each vertex x_i an arc of radius R from x_i + R n_i to x_i + R n_{i+1} (rounded corner).
* wall p1 -> p2 (direction l, right normal n = (l_y, -l_x)): a capsule: straight pieces offset by
  +R n (stored normal -n) and -R n (stored normal +n), end caps of radius R at p1 (midpoint
  p1 - R l) and p2 (midpoint p2 + R l).
* another robot j: a circle of radius 2R at its position, two semicircles (``robot_arcs``).

Static contours are built once per episode; robot arcs every step (vectorised).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import ccross
from rvop_dist.layout import Obstacles

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
ComplexArray = npt.NDArray[np.complex128]


class StraightTerms(NamedTuple):
    """Straight pieces as complex numbers x + iy, (S,) each, plus derived edge terms."""

    normal: ComplexArray
    p1: ComplexArray
    p2: ComplexArray
    edge: ComplexArray  # p2 - p1
    edge_sq: FloatArray  # |p2 - p1|^2
    length: FloatArray  # |p2 - p1|

    def take(self, rows: IntArray) -> StraightTerms:
        """Only the pieces ``rows``."""
        return StraightTerms(
            self.normal[rows],
            self.p1[rows],
            self.p2[rows],
            self.edge[rows],
            self.edge_sq[rows],
            self.length[rows],
        )


class ArcTerms(NamedTuple):
    """Arcs as complex numbers, (A,) each. w1, w2: the lines (c, a1), (c, a2) as directions
    signed so that the arc lies on their left: x is on the arc iff cross(w_k, x - c) >= 0."""

    centre: ComplexArray
    rho: FloatArray
    a1: ComplexArray
    a2: ComplexArray
    w1: ComplexArray
    w2: ComplexArray

    def take(self, rows: IntArray) -> ArcTerms:
        """Only the arcs ``rows``."""
        return ArcTerms(
            self.centre[rows], self.rho[rows], self.a1[rows], self.a2[rows], self.w1[rows], self.w2[rows]
        )


def straight_terms(straight: FloatArray) -> StraightTerms:
    """Complex form of (S, 6) straight pieces."""
    s = np.asarray(straight, dtype=np.float64).reshape(-1, 6)
    normal, p1, p2 = s[:, 0] + 1j * s[:, 1], s[:, 2] + 1j * s[:, 3], s[:, 4] + 1j * s[:, 5]
    edge = p2 - p1
    edge_sq = edge.real**2 + edge.imag**2
    return StraightTerms(normal, p1, p2, edge, edge_sq, np.sqrt(edge_sq))


def arc_terms(arcs: FloatArray) -> ArcTerms:
    """Complex form of (A, 9) arcs, with the arc-membership lines of ``ArcTerms``."""
    a = np.asarray(arcs, dtype=np.float64).reshape(-1, 9)
    centre, a1, a2 = a[:, 0] + 1j * a[:, 1], a[:, 3] + 1j * a[:, 4], a[:, 5] + 1j * a[:, 6]
    r1, r2, rm = a1 - centre, a2 - centre, a[:, 7] + 1j * a[:, 8] - centre

    def towards_mid(r: ComplexArray) -> ComplexArray:
        # sign flip by exactly +-1 keeps the side tests bit-identical to cross(r, x) * cross(r, m)
        return r * np.where(ccross(r, rm) >= 0.0, 1.0, -1.0)

    return ArcTerms(centre, a[:, 2].copy(), a1, a2, towards_mid(r1), towards_mid(r2))


@dataclass(frozen=True)
class Contours:
    """Inflated contours of ``num_entities`` static entities, plus lookup tables made once.

    straight, straight_owner: (S, 6) pieces and (S,) owning entity index.
    arcs, arc_owner:          (A, 9) pieces and (A,) owning entity index.
    num_circles:   the first num_circles entities are circles (two semicircles each).
    bounds:        (num_entities, 3) ``[cx, cy, radius]``, a disc containing the whole inflated
                   contour (used to skip far entities cheaply).
    piece_table:   (num_entities, max pieces per entity) piece ids, -1 padding: id < S is
                   ``straight[id]``, id >= S is ``arcs[id - S]``; per entity its straight pieces
                   then its arcs, in contour order (the original's processing order).
    """

    straight: FloatArray
    straight_owner: IntArray
    arcs: FloatArray
    arc_owner: IntArray
    num_entities: int
    num_circles: int
    bounds: FloatArray
    piece_table: IntArray

    def pieces_of(self, entity: int) -> tuple[FloatArray, FloatArray]:
        """(straight (s, 6), arcs (a, 9)) of one entity in contour order (for tests/reference)."""
        return (
            self.straight[self.straight_owner == entity],
            self.arcs[self.arc_owner == entity],
        )

    @cached_property
    def straight_terms(self) -> StraightTerms:
        return straight_terms(self.straight)

    @cached_property
    def arc_terms(self) -> ArcTerms:
        return arc_terms(self.arcs)


def circle_arcs(centres: FloatArray, radii: FloatArray) -> FloatArray:
    """Two semicircles per circle: (2K, 9), rows 2k (upper) and 2k + 1 (lower) for circle k.

    centres (K, 2), radii (K,) are the already inflated radii rho.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    rho = np.asarray(radii, dtype=np.float64).reshape(-1)
    k = len(centres)
    cx, cy = centres[:, 0], centres[:, 1]
    arcs = np.empty((k, 2, 9))
    arcs[:, :, 0] = cx[:, None]
    arcs[:, :, 1] = cy[:, None]
    arcs[:, :, 2] = rho[:, None]
    arcs[:, :, 3] = (cx + rho)[:, None]  # a1 = c + (rho, 0)
    arcs[:, :, 4] = cy[:, None]
    arcs[:, :, 5] = (cx - rho)[:, None]  # a2 = c - (rho, 0)
    arcs[:, :, 6] = cy[:, None]
    arcs[:, :, 7] = cx[:, None]
    arcs[:, 0, 8] = cy + rho  # upper midpoint
    arcs[:, 1, 8] = cy - rho  # lower midpoint
    return arcs.reshape(2 * k, 9)


def robot_arcs(positions: FloatArray, robot_radius: float) -> FloatArray:
    """Contours of the robots as seen by another robot: circles of radius 2R, (2N, 9).

    Rows 2j, 2j + 1 belong to robot j. positions (N, 2), world frame.
    """
    positions = np.asarray(positions, dtype=np.float64)
    return circle_arcs(positions, np.full(len(positions), 2.0 * robot_radius))


def polygon_pieces(vertices: FloatArray, inflate: float) -> tuple[FloatArray, FloatArray]:
    """Inflated convex polygon: (straight (k, 6), arcs (k, 9)). vertices (k, 2), CCW order."""
    x = np.asarray(vertices, dtype=np.float64)
    prev = np.roll(x, 1, axis=0)  # x_{i-1}
    edge = x - prev
    normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / np.linalg.norm(edge, axis=1, keepdims=True)
    straight = np.concatenate([-normal, prev + inflate * normal, x + inflate * normal], axis=1)
    next_normal = np.roll(normal, -1, axis=0)  # n_{i+1}, normal of the edge leaving x_i
    bisector = normal + next_normal
    bisector /= np.linalg.norm(bisector, axis=1, keepdims=True)
    arcs = np.concatenate(
        [
            x,
            np.full((len(x), 1), inflate),
            x + inflate * normal,
            x + inflate * next_normal,
            x + inflate * bisector,
        ],
        axis=1,
    )
    return straight, arcs


def wall_pieces(walls: FloatArray, inflate: float) -> tuple[FloatArray, FloatArray]:
    """Capsules around segments: (straight (2W, 6), arcs (2W, 9)), rows 2w, 2w + 1 for wall w."""
    walls = np.asarray(walls, dtype=np.float64).reshape(-1, 4)
    p1, p2 = walls[:, 0:2], walls[:, 2:4]
    direction = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1, keepdims=True)
    normal = np.stack([direction[:, 1], -direction[:, 0]], axis=1)  # right normal
    off = inflate * normal
    radius = np.full((len(walls), 1), inflate)
    straight = np.stack(
        [
            np.concatenate([-normal, p1 + off, p2 + off], axis=1),
            np.concatenate([normal, p1 - off, p2 - off], axis=1),
        ],
        axis=1,
    ).reshape(-1, 6)
    arcs = np.stack(
        [
            np.concatenate([p1, radius, p1 + off, p1 - off, p1 - inflate * direction], axis=1),
            np.concatenate([p2, radius, p2 + off, p2 - off, p2 + inflate * direction], axis=1),
        ],
        axis=1,
    ).reshape(-1, 9)
    return straight, arcs


def static_contours(obstacles: Obstacles, inflate: float) -> Contours:
    """Inflated contours of all static obstacles; entity e = index in circles, polygons, walls."""
    circles = np.asarray(obstacles.circles, dtype=np.float64).reshape(-1, 3)
    walls = np.asarray(obstacles.walls, dtype=np.float64).reshape(-1, 4)
    n_c, n_p, n_w = len(circles), len(obstacles.polygons), len(walls)

    straight_parts = [np.zeros((0, 6))]
    straight_owner = [np.zeros(0, dtype=np.int64)]
    arc_parts = [circle_arcs(circles[:, :2], circles[:, 2] + inflate)]
    arc_owner = [np.repeat(np.arange(n_c), 2)]
    bounds = [np.concatenate([circles[:, :2], circles[:, 2:3] + inflate], axis=1)]

    for k, vertices in enumerate(obstacles.polygons):
        vertices = np.asarray(vertices, dtype=np.float64)
        s, a = polygon_pieces(vertices, inflate)
        entity = n_c + k
        straight_parts.append(s)
        straight_owner.append(np.full(len(s), entity))
        arc_parts.append(a)
        arc_owner.append(np.full(len(a), entity))
        centre = vertices.mean(axis=0)
        radius = np.linalg.norm(vertices - centre, axis=1).max() + inflate
        bounds.append(np.array([[centre[0], centre[1], radius]]))

    s, a = wall_pieces(walls, inflate)
    wall_entities = n_c + n_p + np.arange(n_w)
    straight_parts.append(s)
    straight_owner.append(np.repeat(wall_entities, 2))
    arc_parts.append(a)
    arc_owner.append(np.repeat(wall_entities, 2))
    mid = 0.5 * (walls[:, 0:2] + walls[:, 2:4])
    half = 0.5 * np.linalg.norm(walls[:, 2:4] - walls[:, 0:2], axis=1, keepdims=True)
    bounds.append(np.concatenate([mid, half + inflate], axis=1))

    num_entities = n_c + n_p + n_w
    straight_owner_all = np.concatenate(straight_owner)
    arc_owner_all = np.concatenate(arc_owner)
    return Contours(
        straight=np.concatenate(straight_parts),
        straight_owner=straight_owner_all,
        arcs=np.concatenate(arc_parts),
        arc_owner=arc_owner_all,
        num_entities=num_entities,
        num_circles=n_c,
        bounds=np.concatenate(bounds).reshape(-1, 3),
        piece_table=_piece_table(np.concatenate([straight_owner_all, arc_owner_all]), num_entities),
    )


def _piece_table(owner: IntArray, num_entities: int) -> IntArray:
    """(num_entities, max pieces) indices of each entity's pieces in input order, -1 padding."""
    counts = np.bincount(owner, minlength=num_entities) if len(owner) else np.zeros(num_entities, np.int64)
    width = int(counts.max()) if num_entities else 0
    table = np.full((num_entities, width), -1, dtype=np.int64)
    order = np.argsort(owner, kind="stable")
    slot = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    table[owner[order], slot] = order
    return table
