"""Minimal-change safety filter: the velocity closest to the policy's command inside ORCA's
half-planes (issue 25). Pure numpy; world frame, metres, seconds, m/s.

Per robot A with position p, velocity v, radius R and speed limit v_max:

* one ORCA line per neighbour B (``halfplanes.agent_lines``): combined radius R + R_B + margin,
  horizon ``horizon``; A takes half of the avoidance when B is reciprocal (a policy robot running
  the same filter), all of it otherwise (a parked or unaware robot). When the discs (with margin)
  already overlap, ``halfplanes.overlap_lines``: the closing speed is at most gap / horizon;
* one line per static obstacle near enough to matter (``halfplanes.contour_lines``): the speed
  towards its nearest contour point is at most (clearance - margin) / ``obstacle_horizon``;
* the speed disc |v| <= v_max.

A command inside every half-plane and the disc is returned as is, bit for bit (tested before any
solving). Otherwise RVO2's linear program 2 gives the closest velocity in the intersection; when
that is empty, linear program 3 the least-violating one (obstacle lines hard, the largest robot
violation minimal; if the obstacle lines alone conflict, every line is soft).

Guarantee, under ORCA's assumptions: if every neighbour keeps inside its own half-plane (it runs
this filter, or a non-reciprocal one stands still) and velocities stay constant, no two discs
come closer than the margin within the horizon, and no robot reaches an obstacle's margin within
``obstacle_horizon``. A diff-drive robot only tracks the velocity approximately; the margin is
there to absorb that.

``safe_velocity`` is one robot (deploy); ``safe_velocities`` all robots of a scene at once
(evaluation). Both build the same lines in the same order and give the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from rvop_dist.obs.contours import Contours
from rvop_dist.safety.halfplanes import agent_lines, contour_lines, det, dot, overlap_lines, take_rows
from rvop_dist.safety.lp import linear_program2, linear_program3

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

MAX_NEIGHBOURS = 16  # O_max of the observation: the filter sees as many robots as the policy
LP_EPSILON = 1e-12  # parallel-line tolerance of LP 2: RVO2's 1e-5 would let a line be violated by ~1e-5


@dataclass(frozen=True)
class SafetyConfig:
    """Filter settings. margin: m of extra gap kept to robots and obstacles; horizon: s, ORCA's tau
    against robots; obstacle_horizon: s, tau against static obstacles (None: ``horizon``)."""

    margin: float = 0.03
    horizon: float = 1.0
    obstacle_horizon: float | None = None

    @classmethod
    def of(cls, section: object) -> SafetyConfig:
        """From anything with these three fields, e.g. the config tree's ``safety`` section (which
        this numpy-only package does not import: the config imports the simulator's package)."""
        return cls(section.margin, section.horizon, section.obstacle_horizon)  # type: ignore[attr-defined]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin) and self.margin >= 0.0):
            raise ValueError(f"safety margin must be finite and >= 0, got {self.margin}")
        for name in ("horizon", "obstacle_horizon"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"safety {name} must be finite and > 0, got {value}")

    @property
    def tau_obstacle(self) -> float:
        return self.horizon if self.obstacle_horizon is None else self.obstacle_horizon


class Neighbours(NamedTuple):
    """The other robots one robot senses, K rows: positions, velocities (K, 2), radii (K,) or one
    number; reciprocal (K,) bool, True (default) where the neighbour takes half the avoidance."""

    positions: npt.ArrayLike
    velocities: npt.ArrayLike
    radii: npt.ArrayLike
    reciprocal: npt.ArrayLike | None = None


class SafetyResult(NamedTuple):
    """velocity (2,) m/s; changed: False iff it is the command itself; feasible: every half-plane
    holds (False: least-violating); violation: m/s by which the worst half-plane is violated."""

    velocity: FloatArray
    changed: bool
    feasible: bool
    violation: float


class SafetyBatch(NamedTuple):
    """``SafetyResult`` for N robots: velocities (N, 2), changed, feasible (N,) bool, violation (N,)."""

    velocities: FloatArray
    changed: BoolArray
    feasible: BoolArray
    violation: FloatArray


def finite(name: str, value: npt.ArrayLike, shape: tuple[int, ...] | None = None) -> FloatArray:
    """``value`` as float64 (of ``shape``, -1 free), or a ValueError that names the field."""
    a = np.asarray(value, dtype=np.float64)
    if shape is not None:
        try:
            a = a.reshape(shape)
        except ValueError:
            raise ValueError(f"{name} must have shape {shape}, got {np.shape(value)}") from None
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name} must be finite, got {a[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return a


def _positive(name: str, value: float) -> float:
    v = float(finite(name, value, ()))
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v}")
    return v


class _Rows(NamedTuple):
    """B robots to filter and the candidates they may see: neighbour j of row b is candidate
    ``order[b, j]`` (``in_range`` where it counts); ``combined`` = own radius + candidate radius."""

    pos: FloatArray
    vel: FloatArray
    order: IntArray
    in_range: BoolArray
    nb_pos: FloatArray
    nb_vel: FloatArray
    combined: FloatArray
    reciprocal: BoolArray


def safe_velocity(
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    command: npt.ArrayLike,
    *,
    radius: float,
    max_speed: float,
    neighbours: Neighbours | None = None,
    contours: Contours | None = None,
    config: SafetyConfig = SafetyConfig(),
    max_neighbours: int = MAX_NEIGHBOURS,
    sensing_range: float = math.inf,
) -> SafetyResult:
    """The filtered velocity of one robot (world frame).

    position, velocity (measured), command (the policy's velocity): (2,). contours: the static
    obstacles inflated by ``radius`` (``static_contours(obstacles, radius)``, as the observation).
    Neighbours beyond ``sensing_range`` (centre distance) are ignored; of the rest the
    ``max_neighbours`` nearest are kept (a documented truncation, as the observation keeps O_max).
    No neighbours and no obstacles: the command, limited to ``max_speed``.
    """
    cmd = finite("command", command, (2,))
    rows = _one_robot(position, velocity, radius, neighbours, max_neighbours, sensing_range)
    points, dirs, valid, n_hard = _lines(rows, _positive("max_speed", max_speed), contours, config)
    out = solve(points, dirs, valid, n_hard, cmd[None], max_speed)
    return SafetyResult(
        out.velocities[0], bool(out.changed[0]), bool(out.feasible[0]), float(out.violation[0])
    )


def half_planes(
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    *,
    radius: float,
    max_speed: float,
    neighbours: Neighbours | None = None,
    contours: Contours | None = None,
    config: SafetyConfig = SafetyConfig(),
    max_neighbours: int = MAX_NEIGHBOURS,
    sensing_range: float = math.inf,
) -> tuple[FloatArray, FloatArray, int]:
    """The lines ``safe_velocity`` enforces (arguments as there): points, directions (L, 2), the
    allowed side on the left; the first ``n_hard`` are the obstacles' (for tests and diagnostics)."""
    rows = _one_robot(position, velocity, radius, neighbours, max_neighbours, sensing_range)
    points, dirs, valid, n_hard = _lines(rows, _positive("max_speed", max_speed), contours, config)
    return points[valid], dirs[valid], int(valid[0, :n_hard].sum())


def _one_robot(
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    radius: float,
    neighbours: Neighbours | None,
    max_neighbours: int,
    sensing_range: float,
) -> _Rows:
    """Checked inputs of one robot as one row."""
    pos = finite("position", position, (2,))
    vel = finite("velocity", velocity, (2,))
    radius = _positive("radius", radius)
    if neighbours is None:
        nb_pos, nb_vel, nb_rad, nb_rec = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool)
    else:
        nb_pos = finite("neighbours.positions", neighbours.positions, (-1, 2))
        k = len(nb_pos)
        nb_vel = finite("neighbours.velocities", neighbours.velocities, (k, 2))
        radii = np.asarray(neighbours.radii, dtype=np.float64)
        nb_rad = finite("neighbours.radii", radii if radii.ndim else np.full(k, radii), (k,))
        if np.any(nb_rad < 0.0):
            raise ValueError("neighbours.radii must be >= 0")
        rec = np.ones(k, bool) if neighbours.reciprocal is None else neighbours.reciprocal
        if np.shape(rec) != (k,):
            raise ValueError(f"neighbours.reciprocal must have shape ({k},), got {np.shape(rec)}")
        nb_rec = np.asarray(rec, dtype=bool)
    rel = nb_pos - pos
    order, in_range = _nearest(dot(rel, rel)[None], max_neighbours, sensing_range)
    return _Rows(pos[None], vel[None], order, in_range, nb_pos, nb_vel, radius + nb_rad, nb_rec)


def safe_velocities(
    positions: npt.ArrayLike,
    velocities: npt.ArrayLike,
    commands: npt.ArrayLike,
    *,
    radius: float,
    max_speed: float,
    active: npt.ArrayLike | None = None,
    contours: Contours | None = None,
    config: SafetyConfig = SafetyConfig(),
    max_neighbours: int = MAX_NEIGHBOURS,
    sensing_range: float = math.inf,
) -> SafetyBatch:
    """``safe_velocity`` for every robot of a scene, each seeing all the others as neighbours.

    positions, velocities, commands: (N, 2); one ``radius`` for all. Inactive robots (parked at
    their goal) are not filtered (their command comes back as is) and count as non-reciprocal
    neighbours. Row i equals ``safe_velocity`` of robot i given the others in index order.
    """
    pos = finite("positions", positions, (-1, 2))
    n = len(pos)
    vel = finite("velocities", velocities, (n, 2))
    cmd = finite("commands", commands, (n, 2))
    radius, max_speed = _positive("radius", radius), _positive("max_speed", max_speed)
    act = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool).reshape(n)
    rows = np.flatnonzero(act)
    rel = pos[None, :, :] - pos[rows, None, :]
    dsq = dot(rel, rel)
    dsq[np.arange(len(rows)), rows] = np.inf  # not your own neighbour
    order, in_range = _nearest(dsq, max_neighbours, sensing_range)
    lines = _lines(
        _Rows(pos[rows], vel[rows], order, in_range, pos, vel, np.full(n, 2.0 * radius), act),
        max_speed,
        contours,
        config,
    )
    out = solve(*lines, cmd[rows], max_speed)
    if len(rows) == n:  # every robot filtered (the common case): the rows are the scene's
        return out
    velocities_out = cmd.copy()
    velocities_out[rows] = out.velocities
    changed, feasible, violation = np.zeros(n, bool), np.ones(n, bool), np.zeros(n)
    changed[rows], feasible[rows], violation[rows] = out.changed, out.feasible, out.violation
    return SafetyBatch(velocities_out, changed, feasible, violation)


def _nearest(dsq: FloatArray, max_neighbours: int, sensing_range: float) -> tuple[IntArray, BoolArray]:
    """Indices (B, M) of the M nearest candidates per row and which are within range (stable ties)."""
    if max_neighbours < 0:
        raise ValueError(f"max_neighbours must be >= 0, got {max_neighbours}")
    m = min(max_neighbours, dsq.shape[1])
    order = np.argsort(dsq, axis=1, kind="stable")[:, :m]
    in_range = take_rows(dsq, order) < sensing_range**2
    m = int(in_range.sum(axis=1).max(initial=0))  # nearest first: the slots after are out of range
    return order[:, :m], in_range[:, :m]


def _lines(
    rows: _Rows, max_speed: float, contours: Contours | None, config: SafetyConfig
) -> tuple[FloatArray, FloatArray, BoolArray, int]:
    """(points, dirs (B, L, 2), valid (B, L), n_hard): obstacle lines first, then the robots'."""
    inv_tau = 1.0 / config.horizon
    order = rows.order
    rel_pos = rows.nb_pos[order] - rows.pos[:, None]
    args = (rel_pos, rows.vel[:, None] - rows.nb_vel[order], rows.vel[:, None])
    share = np.where(rows.reciprocal[order], 0.5, 1.0)
    combined = rows.combined[order] + config.margin
    with np.errstate(divide="ignore", invalid="ignore"):  # only in np.where branches not taken
        point, direction = agent_lines(
            *args, share, combined_radius=combined, inv_tau=inv_tau, inv_dt=inv_tau
        )
        overlap = dot(rel_pos, rel_pos) <= combined**2
        if overlap.any():
            o_point, o_direction = overlap_lines(*args, share, combined_radius=combined, inv_tau=inv_tau)
            point = np.where(overlap[..., None], o_point, point)
            direction = np.where(overlap[..., None], o_direction, direction)
    # A line whose forbidden side misses the speed disc (det(d, p) <= -v_max) never binds: drop it,
    # and move the remaining lines to the front so the LP loops over fewer slots.
    valid = rows.in_range & (det(direction, point) > -max_speed)
    keep = np.argsort(~valid, axis=1, kind="stable")[:, : int(valid.sum(axis=1).max(initial=0))]
    point, direction, valid = take_rows(point, keep), take_rows(direction, keep), take_rows(valid, keep)
    b = len(rows.pos)
    if contours is None:
        obst = np.zeros((b, 0, 2)), np.zeros((b, 0, 2)), np.zeros((b, 0), bool)
    else:
        tau_o = config.tau_obstacle
        reach = max_speed * tau_o
        obst = contour_lines(rows.pos, contours, margin=config.margin, inv_tau=1.0 / tau_o, reach=reach)
    points = np.concatenate([obst[0], point], axis=1)
    dirs = np.concatenate([obst[1], direction], axis=1)
    return points, dirs, np.concatenate([obst[2], valid], axis=1), obst[2].shape[1]


def violations(points: FloatArray, dirs: FloatArray, valid: BoolArray, v: FloatArray) -> FloatArray:
    """(B,) the largest violation det(d, p - v) over each row's valid lines, at least 0."""
    viol = np.where(valid, det(dirs, points - v[:, None]), 0.0)
    return np.maximum(viol.max(axis=1, initial=0.0), 0.0)


def solve(
    points: FloatArray,
    dirs: FloatArray,
    valid: BoolArray,
    n_hard: int,
    commands: FloatArray,
    max_speed: float,
) -> SafetyBatch:
    """Closest velocity to each command (B, 2) inside the valid lines (B, L) and |v| <= max_speed;
    the first ``n_hard`` slots stay hard in the infeasible case. Commands already inside pass."""
    speed = np.hypot(commands[:, 0], commands[:, 1])
    passes = (speed <= max_speed) & (violations(points, dirs, valid, commands) <= 0.0)
    out = commands.copy()
    feasible = np.ones(len(commands), bool)
    rows = np.flatnonzero(~passes)
    if rows.size:
        p, d, ok = points[rows], dirs[rows], valid[rows]
        result, fail = linear_program2(p, d, ok, max_speed, commands[rows], False, eps=LP_EPSILON)
        infeasible = fail < ok.shape[1]
        if infeasible.any():  # rare: skip the grouping when every row is feasible
            for hard, group in ((n_hard, fail >= n_hard), (0, fail < n_hard)):  # obstacles hard, then none
                g = np.flatnonzero(group & infeasible)
                if g.size:
                    result[g] = linear_program3(p[g], d[g], ok[g], hard, fail[g], max_speed, result[g])
        # the disc's edge in floating point may lie an ulp outside: pull those just inside
        s = np.hypot(result[:, 0], result[:, 1])
        over = s > max_speed
        if over.any():
            result[over] *= (max_speed / s[over] * (1.0 - 4.0 * np.finfo(float).eps))[:, None]
        out[rows] = result
        feasible[rows] = ~infeasible
    violation = np.zeros(len(commands))
    bad = np.flatnonzero(~feasible)
    if bad.size:
        violation[bad] = violations(points[bad], dirs[bad], valid[bad], out[bad])
    return SafetyBatch(out, ~passes, feasible, violation)
