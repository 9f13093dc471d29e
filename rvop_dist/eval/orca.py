"""ORCA baseline: holonomic reciprocal collision avoidance with static obstacles, pure numpy.

Implements van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance"
(ISRR 2009), with RVO2's treatment of static obstacles, so that one ``compute_velocities`` call
matches one ``RVOSimulator.do_step`` of RVO2 (checked against ``pyrvo`` in tests/test_orca.py).
Used as the non-learning baseline of docs/reference.md#the-orca-baseline (radius 0.23 = robot
0.2 + margin 0.03, d_max 3 m, 16 neighbours, tau = tau_obst = 2 s, v_max 1 m/s).

Everything is in the world frame: metres, seconds, m/s.

Per control step, for every active robot A:

1. Neighbours: the ``max_neighbors`` nearest other robots with centre distance < ``neighbor_dist``;
   obstacle edges whose outer side faces A and whose distance is < ``time_horizon_obst * max_speed +
   radius``, nearest first.
2. Obstacle half-planes first (full responsibility, horizon ``time_horizon_obst``); an edge whose
   truncated velocity obstacle is already excluded by earlier obstacle lines is skipped.
3. Robot half-planes: the smallest change u of the relative velocity that leaves the truncated
   velocity obstacle (cut-off disc at ``time_horizon``; when already overlapping the cut-off uses
   ``time_step`` so the overlap resolves in one step). A takes half of u against an active robot
   and all of u against an inactive (parked) one, whose velocity is taken as zero.
4. A 2-D linear program picks the velocity closest to the preferred one inside all half-planes and
   the disc |v| <= max_speed (``_linear_program2``). If that is infeasible, ``_linear_program3`` keeps
   the obstacle lines hard and minimises the largest violation of the robot lines.

All obstacles are convex (circles become circumscribing regular polygons, walls are two-vertex
polygons), so every obstacle vertex is convex and RVO2's non-convex branches are not needed.
Neighbour search and line construction are vectorised over robots; the incremental LP loops over
line *slots* and is vectorised over robots, so no Python loop runs per robot. The robot lines and
the linear programs live in ``rvop_dist.safety`` (shared with the safety filter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import det as _det
from rvop_dist.geometry2d import dot as _dot
from rvop_dist.geometry2d import normalize as _normalize
from rvop_dist.geometry2d import perp as _perp
from rvop_dist.layout import Obstacles
from rvop_dist.safety.halfplanes import agent_lines as _agent_lines
from rvop_dist.safety.halfplanes import left_leg as _left_leg
from rvop_dist.safety.halfplanes import right_leg as _right_leg
from rvop_dist.safety.lp import RVO_EPSILON
from rvop_dist.safety.lp import linear_program2 as _linear_program2
from rvop_dist.safety.lp import linear_program3 as _linear_program3

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# --------------------------------------------------------------------------- obstacles


def obstacle_polygons(obstacles: Obstacles, *, circle_sides: int = 16) -> list[FloatArray]:
    """Convex obstacle outlines, counter-clockwise, (k, 2) each (k = 2 for a wall).

    A circle of radius r becomes a regular ``circle_sides``-gon with circumradius r / cos(pi / k),
    i.e. it circumscribes the circle, so avoiding the polygon also avoids the circle.
    """
    polys: list[FloatArray] = []
    angles = 2.0 * np.pi * np.arange(circle_sides) / circle_sides
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for cx, cy, r in np.asarray(obstacles.circles, dtype=float).reshape(-1, 3):
        polys.append(np.array([cx, cy]) + unit * (r / np.cos(np.pi / circle_sides)))
    polys.extend(np.asarray(p, dtype=float) for p in obstacles.polygons)
    polys.extend(w.reshape(2, 2) for w in np.asarray(obstacles.walls, dtype=float).reshape(-1, 4))
    return polys


@dataclass(frozen=True)
class ObstacleEdges:
    """Directed obstacle edges (E of them); the free side is on the right of each edge.

    start, end:      (E, 2) vertices.
    direction:       (E, 2) unit vector start -> end.
    prev_direction:  (E, 2) unit direction of the edge that ends at ``start``.
    next_direction:  (E, 2) unit direction of the edge that starts at ``end``.
    """

    start: FloatArray
    end: FloatArray
    direction: FloatArray
    prev_direction: FloatArray
    next_direction: FloatArray

    @classmethod
    def from_polygons(cls, polygons: list[FloatArray]) -> ObstacleEdges:
        """Edges of convex CCW polygons; a 2-vertex polygon (wall) gives both directions."""
        parts: list[list[FloatArray]] = [[], [], [], [], []]
        for verts in polygons:
            if len(verts) < 2:
                raise ValueError("an obstacle needs at least 2 vertices")
            ends = np.roll(verts, -1, axis=0)
            direction = ends - verts
            lengths = np.sqrt(_dot(direction, direction))
            if np.any(lengths <= 0.0):
                raise ValueError("obstacle has repeated vertices")
            direction = direction / lengths[:, None]
            if len(verts) > 2 and np.any(_det(direction, np.roll(direction, -1, axis=0)) < -1e-9):
                raise ValueError("obstacle polygon must be convex and counter-clockwise")
            for part, value in zip(
                parts,
                (verts, ends, direction, np.roll(direction, 1, axis=0), np.roll(direction, -1, axis=0)),
                strict=False,
            ):
                part.append(value)
        arrays = [np.concatenate(p) if p else np.zeros((0, 2)) for p in parts]
        return cls(*arrays)

    @property
    def count(self) -> int:
        return len(self.start)


def _obstacle_lines(
    rel1: FloatArray,
    rel2: FloatArray,
    edges: tuple[FloatArray, FloatArray, FloatArray],
    velocity: FloatArray,
    *,
    radius: float,
    inv_tau: float,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Candidate ORCA line of each (robot, obstacle edge) pair, before the "covered" test.

    rel1, rel2: (A, K, 2) edge start/end relative to the robot; edges: (direction, prev, next)
    directions (A, K, 2); velocity (A, 1, 2). Returns point (A, K, 2), direction (A, K, 2) and
    valid (A, K) (False where the velocity projects on a leg that belongs to a neighbouring edge,
    which then gives no constraint). The allowed side is left of ``direction``.
    """
    edge_dir, prev_dir, next_dir = edges
    r_sq = radius**2
    seg = rel2 - rel1
    dsq1, dsq2 = _dot(rel1, rel1), _dot(rel2, rel2)
    s = -_dot(rel1, seg) / _dot(seg, seg)
    dsq_line = _dot(rel1 + s[..., None] * seg, rel1 + s[..., None] * seg)

    # Already touching: a vertex, or the edge's interior.
    hit_start = (s < 0.0) & (dsq1 <= r_sq)
    hit_end = ~hit_start & (s > 1.0) & (dsq2 <= r_sq)
    hit_edge = ~hit_start & ~hit_end & (s >= 0.0) & (s < 1.0) & (dsq_line <= r_sq)
    touching = hit_start | hit_end | hit_edge

    # Seen obliquely, one vertex defines both legs of the velocity obstacle.
    oblique_start = ~touching & (s < 0.0) & (dsq_line <= r_sq)
    oblique_end = ~touching & ~oblique_start & (s > 1.0) & (dsq_line <= r_sq)
    single = oblique_start | oblique_end
    v_left = np.where(oblique_end[..., None], rel2, rel1)
    v_right = np.where(oblique_start[..., None], rel1, rel2)
    left_leg = _left_leg(v_left, radius)
    right_leg = _right_leg(v_right, radius)
    # A leg may not point into the neighbouring edge; use that edge's direction instead ("foreign").
    left_nb = np.where(oblique_end[..., None], edge_dir, prev_dir)
    right_nb = np.where(oblique_start[..., None], edge_dir, next_dir)
    foreign_left = _det(left_leg, -left_nb) >= 0.0
    foreign_right = _det(right_leg, right_nb) <= 0.0
    left_leg = np.where(foreign_left[..., None], -left_nb, left_leg)
    right_leg = np.where(foreign_right[..., None], right_nb, right_leg)

    left_cut, right_cut = inv_tau * v_left, inv_tau * v_right
    cut_vec = right_cut - left_cut
    cut_len_sq = _dot(cut_vec, cut_vec)
    t = np.where(single, 0.5, _dot(velocity - left_cut, cut_vec) / np.where(single, 1.0, cut_len_sq))
    t_left = _dot(velocity - left_cut, left_leg)
    t_right = _dot(velocity - right_cut, right_leg)

    on_left_disc = ((t < 0.0) & (t_left < 0.0)) | (single & (t_left < 0.0) & (t_right < 0.0))
    on_right_disc = ~on_left_disc & (t > 1.0) & (t_right < 0.0)
    disc = on_left_disc | on_right_disc
    inf = np.inf
    d_cut = np.where(
        (t < 0.0) | (t > 1.0) | single,
        inf,
        _dot(velocity - left_cut - t[..., None] * cut_vec, velocity - left_cut - t[..., None] * cut_vec),
    )
    d_left = np.where(
        t_left < 0.0,
        inf,
        _dot(
            velocity - left_cut - t_left[..., None] * left_leg,
            velocity - left_cut - t_left[..., None] * left_leg,
        ),
    )
    d_right = np.where(
        t_right < 0.0,
        inf,
        _dot(
            velocity - right_cut - t_right[..., None] * right_leg,
            velocity - right_cut - t_right[..., None] * right_leg,
        ),
    )
    on_cut = ~disc & (d_cut <= d_left) & (d_cut <= d_right)
    on_left_leg = ~disc & ~on_cut & (d_left <= d_right)
    on_right_leg = ~disc & ~on_cut & ~on_left_leg

    # Cut-off disc: the tangent at the projection of the velocity.
    centre = np.where(on_left_disc[..., None], left_cut, right_cut)
    unit_w = _normalize(velocity - centre)
    disc_dir = np.stack([unit_w[..., 1], -unit_w[..., 0]], axis=-1)
    disc_point = centre + radius * inv_tau * unit_w
    # Cut-off segment or a leg: the line through the offset cut-off vertex.
    leg_dir = np.where(on_cut[..., None], -edge_dir, np.where(on_left_leg[..., None], left_leg, -right_leg))
    leg_base = np.where(on_right_leg[..., None], right_cut, left_cut)
    leg_point = leg_base + radius * inv_tau * _perp(leg_dir)

    touch_dir = np.where(
        hit_start[..., None],
        _normalize(_perp(rel1)),
        np.where(hit_end[..., None], _normalize(_perp(rel2)), -edge_dir),
    )
    direction = np.where(touching[..., None], touch_dir, np.where(disc[..., None], disc_dir, leg_dir))
    point = np.where(touching[..., None], 0.0, np.where(disc[..., None], disc_point, leg_point))
    valid = np.where(
        touching,
        ~hit_end | (_det(rel2, next_dir) >= 0.0),  # the next edge handles this vertex otherwise
        ~(on_left_leg & foreign_left) & ~(on_right_leg & foreign_right),
    )
    return point, direction, valid


# --------------------------------------------------------------------------- planner


def _no_lines(n_rows: int) -> tuple[FloatArray, FloatArray, BoolArray]:
    return np.zeros((n_rows, 0, 2)), np.zeros((n_rows, 0, 2)), np.zeros((n_rows, 0), bool)


class OrcaPlanner:
    """ORCA velocities for a team of disc robots of one ``radius`` (robot radius + safety margin).

    Stateless between calls apart from the obstacles. ``time_step`` is the control period (s),
    used only to resolve overlaps within one step. ``circle_sides``: sides of the polygon that
    circumscribes each circular obstacle (the original's ORCA script used a 30-gon; 16 is cheaper and adds
    at most 2 % of the radius).
    """

    def __init__(
        self,
        *,
        radius: float,
        max_speed: float = 1.0,
        neighbor_dist: float = 3.0,
        max_neighbors: int = 16,
        time_horizon: float = 2.0,
        time_horizon_obst: float = 2.0,
        time_step: float,
        circle_sides: int = 16,
    ) -> None:
        if min(radius, max_speed, neighbor_dist, time_horizon, time_horizon_obst, time_step) <= 0:
            raise ValueError("ORCA parameters must be positive")
        self.radius = float(radius)
        self.max_speed = float(max_speed)
        self.neighbor_dist = float(neighbor_dist)
        self.max_neighbors = int(max_neighbors)
        self.time_horizon = float(time_horizon)
        self.time_horizon_obst = float(time_horizon_obst)
        self.time_step = float(time_step)
        self.circle_sides = int(circle_sides)
        self.edges = ObstacleEdges.from_polygons([])

    def set_obstacles(self, obstacles: Obstacles) -> None:
        """Replace the static obstacles (world frame; see ``obstacle_polygons``)."""
        self.edges = ObstacleEdges.from_polygons(obstacle_polygons(obstacles, circle_sides=self.circle_sides))

    def compute_velocities(
        self,
        positions: FloatArray,
        velocities: FloatArray,
        preferred: FloatArray,
        active: BoolArray,
    ) -> FloatArray:
        """New velocities (N, 2), m/s, world frame, |v| <= max_speed; zero for inactive robots.

        positions, velocities (current, measured), preferred: (N, 2) world frame; active (N,) bool.
        Inactive robots are obstacles-in-place: zero velocity, and active robots avoid them fully.
        """
        positions = np.asarray(positions, dtype=float)
        active = np.asarray(active, dtype=bool)
        out = np.zeros_like(positions)
        rows = np.flatnonzero(active)
        if rows.size == 0:
            return out
        vel_all = np.where(active[:, None], np.asarray(velocities, dtype=float), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):  # only in np.where branches not taken
            obst = self._obstacle_constraints(positions[rows], vel_all[rows])
            agent = self._agent_constraints(positions, vel_all, active, rows)
            points, dirs, valid = (np.concatenate([o, a], axis=1) for o, a in zip(obst, agent, strict=True))
            pref = np.asarray(preferred, dtype=float)[rows]
            result, fail = _linear_program2(points, dirs, valid, self.max_speed, pref, False)
            failed = np.flatnonzero(fail < valid.shape[1])
            if failed.size:
                result[failed] = _linear_program3(
                    points[failed],
                    dirs[failed],
                    valid[failed],
                    obst[2].shape[1],
                    fail[failed],
                    self.max_speed,
                    result[failed],
                )
        out[rows] = result
        return out

    def _agent_constraints(
        self,
        positions: FloatArray,
        vel_all: FloatArray,
        active: BoolArray,
        rows: npt.NDArray[np.int64],
    ) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Lines against the nearest robots, nearest first: (A, M, 2), (A, M, 2), (A, M)."""
        n = len(positions)
        m = min(self.max_neighbors, n - 1)
        if m <= 0:
            return _no_lines(len(rows))
        delta = positions[None, :, :] - positions[rows, None, :]
        dsq = _dot(delta, delta)
        dsq[np.arange(len(rows)), rows] = np.inf  # not your own neighbour
        order = np.argsort(dsq, axis=1, kind="stable")[:, :m]
        near_dsq = np.take_along_axis(dsq, order, axis=1)
        valid = near_dsq < self.neighbor_dist**2
        rel_pos = np.take_along_axis(delta, order[..., None], axis=1)
        rel_vel = vel_all[rows, None, :] - vel_all[order]
        responsibility = np.where(active[order], 0.5, 1.0)
        point, direction = _agent_lines(
            rel_pos,
            rel_vel,
            vel_all[rows, None, :],
            responsibility,
            combined_radius=2.0 * self.radius,
            inv_tau=1.0 / self.time_horizon,
            inv_dt=1.0 / self.time_step,
        )
        return point, direction, valid

    def _obstacle_constraints(
        self,
        pos: FloatArray,
        vel: FloatArray,
    ) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Obstacle lines, nearest edge first, after RVO2's "already covered" pruning."""
        e = self.edges
        n_rows = len(pos)
        if e.count == 0:
            return _no_lines(n_rows)
        rel1 = e.start[None] - pos[:, None]  # (A, E, 2)
        rel2 = e.end[None] - pos[:, None]
        seg = e.end - e.start
        s = np.clip(-_dot(rel1, seg) / _dot(seg, seg), 0.0, 1.0)
        closest = rel1 + s[..., None] * seg
        dsq = _dot(closest, closest)
        range_sq = (self.time_horizon_obst * self.max_speed + self.radius) ** 2
        # Only edges whose outer (right) side faces the robot, as in RVO2's obstacle query.
        near = (_det(rel1, seg) < 0.0) & (dsq < range_sq)
        k = int(near.sum(axis=1).max())
        if k == 0:
            return _no_lines(n_rows)
        order = np.argsort(np.where(near, dsq, np.inf), axis=1, kind="stable")[:, :k]
        present = np.take_along_axis(near, order, axis=1)
        r1 = np.take_along_axis(rel1, order[..., None], axis=1)
        r2 = np.take_along_axis(rel2, order[..., None], axis=1)
        inv_tau = 1.0 / self.time_horizon_obst
        point, direction, valid = _obstacle_lines(
            r1,
            r2,
            (e.direction[order], e.prev_direction[order], e.next_direction[order]),
            vel[:, None, :],
            radius=self.radius,
            inv_tau=inv_tau,
        )
        valid &= present
        # Skip an edge whose cut-off segment already lies beyond an accepted line (sequential in k).
        # covers[a, j, i]: line i keeps both end points of edge j's cut-off (offset by the radius) out.
        slack = inv_tau * self.radius - RVO_EPSILON
        covers = (_det(inv_tau * r1[:, :, None] - point[:, None], direction[:, None]) >= slack) & (
            _det(inv_tau * r2[:, :, None] - point[:, None], direction[:, None]) >= slack
        )
        accepted = valid.copy()
        for j in range(1, k):
            accepted[:, j] &= ~np.any(accepted[:, :j] & covers[:, j, :j], axis=1)
        return point, direction, accepted
