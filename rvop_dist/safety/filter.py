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
``obstacle_horizon``.

The robot does not take a velocity at once (``dynamics``). With ``"holonomic"`` (the filter
before the dynamics-aware lines) the lines constrain the commanded velocity, as if it did. With
``"lag"`` (the default) they constrain where the robot will be: its velocity is modelled as
converging to the command along its heading with time constant ``forward_lag`` and across it
(which needs a turn) with ``turn_lag`` (both measured in MuJoCo: docs/research/filter-dynamics.md).
Then the mean velocity over a horizon tau is w = (I - K) v + K v0, with K = R diag(k_f, k_s) R^T
in the heading's frame and k = (delta / tau)(1 - exp(-tau / delta)) (AVO's convergence, van den
Berg et al. 2011), and each ORCA line on w is a line on the command v: ``lag_lines``. A robot
whose lines cannot all be met brakes along its heading (``brake_along_heading``) instead of
taking a least-violating sideways command that it could not follow.

``safe_velocity`` is one robot (deploy); ``safe_velocities`` all robots of a scene at once
(evaluation). Both build the same lines in the same order and give the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rvop_dist.geometry2d import det, dot, pair, perp
from rvop_dist.obs.contours import Contours
from rvop_dist.safety.halfplanes import agent_lines, contour_lines, overlap_lines, take_rows
from rvop_dist.safety.lp import linear_program2, linear_program3

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

MAX_NEIGHBOURS = 16  # O_max of the observation: the filter sees as many robots as the policy
DYNAMICS = ("lag", "holonomic")
KERNELS = ("auto", "numba", "numpy")  # safe_velocities' implementations of the "lag" lines
# Time constants (s) of the MuJoCo robot's velocity response to a command, along its heading and
# across it (docs/research/filter-dynamics.md: the position lag of the forward step, and of
# sideways steps that need a turn).
FORWARD_LAG = 0.12
TURN_LAG = 0.6
LP_EPSILON = 1e-12  # parallel-line tolerance of LP 2: RVO2's 1e-5 would let a line be violated by ~1e-5


@dataclass(frozen=True)
class SafetyConfig:
    """Filter settings. margin: m of extra gap kept to robots and obstacles; horizon: s, ORCA's tau
    against robots; obstacle_horizon: s, tau against static obstacles (None: ``horizon``);
    obstacle_margin: m of gap kept to static obstacles (None: ``margin``). Most of the contacts
    left through the filter are with obstacles (docs/research/filter-dynamics.md section 8), so
    their gap is a setting of its own. keep_forward ("lag" only): a command the filter changes
    stays on the robot's forward side (v . h >= 0) where the other lines allow it; the lag
    lines model a robot that keeps its heading, and a command behind it makes a differential drive
    turn on the spot first (section 9)."""

    margin: float = 0.03
    horizon: float = 1.0
    obstacle_horizon: float | None = None
    obstacle_margin: float | None = None
    dynamics: str = "lag"
    forward_lag: float = FORWARD_LAG
    turn_lag: float = TURN_LAG
    keep_forward: bool = True

    @classmethod
    def of(cls, section: object) -> SafetyConfig:
        """From anything with these fields, e.g. the config tree's ``safety`` section (which this
        numpy-only package does not import: the config imports the simulator's package)."""
        return cls(**{f: getattr(section, f) for f in cls.__dataclass_fields__})

    def __post_init__(self) -> None:
        for name in ("margin", "obstacle_margin"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"safety {name} must be finite and >= 0, got {value}")
        for name in ("horizon", "obstacle_horizon"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"safety {name} must be finite and > 0, got {value}")
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"safety dynamics must be one of {', '.join(DYNAMICS)}, got {self.dynamics!r}")
        for name in ("forward_lag", "turn_lag"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"safety {name} must be finite and >= 0, got {value}")

    @property
    def tau_obstacle(self) -> float:
        return self.horizon if self.obstacle_horizon is None else self.obstacle_horizon

    @property
    def margin_obstacle(self) -> float:
        return self.margin if self.obstacle_margin is None else self.obstacle_margin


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
    heading: FloatArray | None  # (B,) rad; needed by the "lag" dynamics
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
    heading: float | None = None,
) -> SafetyResult:
    """The filtered velocity of one robot (world frame).

    position, velocity (measured), command (the policy's velocity): (2,); heading (rad): needed
    with ``config.dynamics`` "lag" (the default). contours: the static
    obstacles inflated by ``radius`` (``static_contours(obstacles, radius)``, as the observation).
    Neighbours beyond ``sensing_range`` (centre distance) are ignored; of the rest the
    ``max_neighbours`` nearest are kept (a documented truncation, as the observation keeps O_max).
    No neighbours and no obstacles: the command, limited to ``max_speed``.
    """
    cmd = finite("command", command, (2,))
    rows = _one_robot(position, velocity, heading, radius, neighbours, max_neighbours, sensing_range, config)
    points, dirs, valid, n_hard = _lines(rows, _positive("max_speed", max_speed), contours, config)
    out = solve(
        points, dirs, valid, n_hard, cmd[None], max_speed, _brake_headings(rows, config), config.keep_forward
    )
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
    heading: float | None = None,
) -> tuple[FloatArray, FloatArray, int]:
    """The lines ``safe_velocity`` enforces (arguments as there): points, directions (L, 2), the
    allowed side on the left; the first ``n_hard`` are the obstacles' (for tests and diagnostics)."""
    rows = _one_robot(position, velocity, heading, radius, neighbours, max_neighbours, sensing_range, config)
    points, dirs, valid, n_hard = _lines(rows, _positive("max_speed", max_speed), contours, config)
    return points[valid], dirs[valid], int(valid[0, :n_hard].sum())


def _one_robot(
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    heading: float | None,
    radius: float,
    neighbours: Neighbours | None,
    max_neighbours: int,
    sensing_range: float,
    config: SafetyConfig,
) -> _Rows:
    """Checked inputs of one robot as one row."""
    pos = finite("position", position, (2,))
    vel = finite("velocity", velocity, (2,))
    head = _headings("heading", heading, (1,), config)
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
    return _Rows(pos[None], vel[None], head, order, in_range, nb_pos, nb_vel, radius + nb_rad, nb_rec)


def _headings(
    name: str, value: npt.ArrayLike | None, shape: tuple[int, ...], config: SafetyConfig
) -> FloatArray | None:
    """Checked headings, or None where the dynamics do not use them."""
    if value is None:
        if config.dynamics == "lag":
            raise ValueError(
                f"{name} is needed: the safety filter's 'lag' dynamics model the robot's heading"
            )
        return None
    return finite(name, value, shape)


def _brake_headings(rows: _Rows, config: SafetyConfig) -> FloatArray | None:
    """Headings along which robots brake when their lines cannot all be met ("lag" only)."""
    return rows.heading if config.dynamics == "lag" else None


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
    headings: npt.ArrayLike | None = None,
    kernel: str = "auto",
) -> SafetyBatch:
    """``safe_velocity`` for every robot of a scene, each seeing all the others as neighbours.

    positions, velocities, commands: (N, 2); headings (N,); one ``radius`` for all. Inactive robots (parked at
    their goal) are not filtered (their command comes back as is) and count as non-reciprocal
    neighbours. Row i equals ``safe_velocity`` of robot i given the others in index order.
    kernel: "numba" runs the "lag" lines compiled (``rvop_dist.safety.fast``, the ``fast`` extra;
    the same velocities to rounding), "numpy" the arrays below, "auto" numba where it is installed.
    """
    fast = compiled_filter(config, kernel)
    pos = finite("positions", positions, (-1, 2))
    n = len(pos)
    vel = finite("velocities", velocities, (n, 2))
    cmd = finite("commands", commands, (n, 2))
    radius, max_speed = _positive("radius", radius), _positive("max_speed", max_speed)
    act = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool).reshape(n)
    heads = _headings("headings", headings, (n,), config)
    rows = np.flatnonzero(act)
    if fast is not None:
        assert heads is not None  # checked above: the lag lines need headings
        return _scene_batch(
            cmd,
            rows,
            *fast.lag_filter(
                pos, vel, cmd, heads, act, rows, radius=radius, max_speed=max_speed,
                sensing_range=sensing_range, max_neighbours=max_neighbours, contours=contours,
                config=config, min_contact=MIN_CONTACT_TIME, brake_time=BRAKE_TIME,
                brake_speeds=BRAKE_SPEEDS, lp_eps=LP_EPSILON,
            ),
        )  # fmt: skip
    rel = pos[None, :, :] - pos[rows, None, :]
    dsq = dot(rel, rel)
    dsq[np.arange(len(rows)), rows] = np.inf  # not your own neighbour
    order, in_range = _nearest(dsq, max_neighbours, sensing_range)
    robots = _Rows(
        pos[rows],
        vel[rows],
        None if heads is None else heads[rows],
        order,
        in_range,
        pos,
        vel,
        np.full(n, 2.0 * radius),
        act,
    )
    lines = _lines(robots, max_speed, contours, config)
    headings = _brake_headings(robots, config)
    return _scene_batch(cmd, rows, *solve(*lines, cmd[rows], max_speed, headings, config.keep_forward))


def compiled_filter(config: SafetyConfig, kernel: str) -> Any:
    """``rvop_dist.safety.fast`` where ``safe_velocities(kernel=kernel)`` runs compiled, else None."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if config.dynamics != "lag" or kernel == "numpy":
        return None
    from rvop_dist.safety import fast  # numba's import (a second) only where the scene filter runs

    return fast if fast.kernel_for(config, kernel) == "numba" else None


def _scene_batch(
    cmd: FloatArray,
    rows: IntArray,
    velocities: FloatArray,
    changed: BoolArray,
    feasible: BoolArray,
    violation: FloatArray,
) -> SafetyBatch:
    """The filtered ``rows`` as the scene's batch: the other robots keep their commands."""
    n = len(cmd)
    if len(rows) == n:  # every robot filtered (the common case): the rows are the scene's
        return SafetyBatch(velocities, changed, feasible, violation)
    velocities_out = cmd.copy()
    velocities_out[rows] = velocities
    changed_out, feasible_out, violation_out = np.zeros(n, bool), np.ones(n, bool), np.zeros(n)
    changed_out[rows], feasible_out[rows], violation_out[rows] = changed, feasible, violation
    return SafetyBatch(velocities_out, changed_out, feasible_out, violation_out)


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
    lag = config.dynamics == "lag"
    if lag:  # the lines on the mean velocity until the contact would come, as lines on the command
        assert rows.heading is not None  # checked with the inputs
        when = contact_time(rel_pos, args[1], combined, config.horizon)
        # the mean velocity mixes the command and the velocity now, axis by axis (heading,
        # across): each component is at most the larger of theirs, so |w| <= hypot(v_max, |v0|)
        fastest = np.sqrt(max_speed**2 + dot(rows.vel, rows.vel))
        b_point, b_dir = brake_lines(rel_pos, share, combined, fastest)
        k = b_point.shape[1]  # the neighbours, nearest first, up to the farthest whose line can bind
        # one mapping for both sets (each line is mapped on its own: the same as two calls)
        point, direction = lag_lines(
            np.concatenate([point, b_point], 1),
            np.concatenate([direction, b_dir], 1),
            rows.vel,
            rows.heading,
            _gains(config, np.concatenate([when, np.full(when[:, :k].shape, BRAKE_TIME)], 1)),
        )
        rows = rows._replace(
            order=np.concatenate([rows.order, rows.order[:, :k]], 1),
            in_range=np.concatenate([rows.in_range, rows.in_range[:, :k]], 1),
        )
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
        # with the lag, the robot's momentum can make a line bind from farther away
        reach = max_speed * tau_o * (2.0 if lag else 1.0)
        obst = contour_lines(
            rows.pos, contours, margin=config.margin_obstacle, inv_tau=1.0 / tau_o, reach=reach
        )
        if lag and obst[0].shape[1]:
            assert rows.heading is not None
            gap = np.sqrt(dot(obst[0], obst[0])) * tau_o  # the line's point is n * |gap| / tau
            when = np.clip(gap / max_speed, MIN_CONTACT_TIME, tau_o)
            obst = (*lag_lines(obst[0], obst[1], rows.vel, rows.heading, _gains(config, when)), obst[2])
    points = np.concatenate([obst[0], point], axis=1)
    dirs = np.concatenate([obst[1], direction], axis=1)
    return points, dirs, np.concatenate([obst[2], valid], axis=1), obst[2].shape[1]


MIN_CONTACT_TIME = 0.1  # s: the earliest contact the lag lines plan for (a few control periods)
BRAKE_TIME = 0.25  # s: a robot's toward-speed must let it stop within its share of the gap in this


def brake_lines(
    rel_pos: FloatArray, share: FloatArray, combined: FloatArray, fastest: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per neighbour: the robot's mean speed towards it over BRAKE_TIME is at most its share of
    the gap / BRAKE_TIME, so that braking now still stops it in time. Lines on the mean velocity:
    the caller maps them to the command with the lag over BRAKE_TIME (``lag_lines``).

    A line whose bound is at least ``fastest`` (B,), the fastest the mean velocity can be, never
    binds: the columns (neighbours, nearest first) after the last that can bind in any row are
    left out, so fewer lines are mapped and solved; the result is the same."""
    dist = np.sqrt(dot(rel_pos, rel_pos))
    n = rel_pos / np.where(dist > 0.0, dist, 1.0)[..., None]
    bound = share * (dist - combined) / BRAKE_TIME
    binding = np.flatnonzero((bound < fastest[:, None]).any(axis=0))
    k = int(binding[-1]) + 1 if binding.size else 0
    return n[:, :k] * bound[:, :k, None], perp(n[:, :k])


def contact_time(
    rel_pos: FloatArray, rel_vel: FloatArray, combined: FloatArray, horizon: float
) -> FloatArray:
    """(B, M) s: when the discs would touch at the current relative velocity (rel_pos = p_B - p_A,
    rel_vel = v_A - v_B), within [MIN_CONTACT_TIME, horizon]; the horizon if they never would."""
    a = dot(rel_vel, rel_vel)
    b = dot(rel_pos, rel_vel)
    c = dot(rel_pos, rel_pos) - combined**2
    disc = b * b - a * c
    hits = (b > 0.0) & (disc >= 0.0) & (a > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(hits, (b - np.sqrt(np.maximum(disc, 0.0))) / np.where(a > 0.0, a, 1.0), horizon)
    return np.clip(np.where(c <= 0.0, MIN_CONTACT_TIME, t), MIN_CONTACT_TIME, horizon)


def _gains(config: SafetyConfig, when: FloatArray) -> FloatArray:
    """(..., 2): (k_f, k_s) of the mean velocity until ``when`` (s)."""
    out = np.empty(when.shape + (2,))
    out[..., 0], out[..., 1] = convergence(config.forward_lag, when), convergence(config.turn_lag, when)
    return out


def convergence(delta: float, tau: FloatArray) -> FloatArray:
    """k: the share of the start velocity in the mean velocity over tau of a velocity converging
    to the command with time constant delta, (delta / tau)(1 - exp(-tau / delta)); 0 for delta 0."""
    if delta == 0.0:
        return np.zeros_like(tau)
    return delta / tau * -np.expm1(-tau / delta)


def lag_lines(
    points: FloatArray, dirs: FloatArray, velocity: FloatArray, heading: FloatArray, gain: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """ORCA lines on the mean velocity w over the horizon as lines on the command v.

    points, dirs (B, L, 2); velocity (B, 2) now (v0); heading (B,); gain (B, L, 2): (k_f, k_s) of
    each line. With K = k_f h h^T + k_s h' h'^T (h the heading, h' across it), w = (I - K) v + K v0.
    A line {w : n . w >= n . p} (n = perp(d), its allowed side) becomes {v : m . v >= n . (p - K v0)}
    with m = (I - K) n; it is returned as a unit normal's direction and a point on the line."""
    h = pair(np.cos(heading), np.sin(heading))[:, None, :]  # (B, 1, 2)
    across = perp(h)
    n = perp(dirs)
    k_f, k_s = gain[..., 0], gain[..., 1]
    m = n - (k_f * dot(h, n))[..., None] * h - (k_s * dot(across, n))[..., None] * across
    v0 = velocity[:, None, :]
    offset = dot(n, points) - k_f * dot(h, v0) * dot(h, n) - k_s * dot(across, v0) * dot(across, n)
    # |m| >= (1 - max k) |n|: zero only for the zero direction of a line that holds everywhere
    # (padding, a coincident neighbour), which stays such a line
    length = np.sqrt(dot(m, m))
    length = np.where(length > 0.0, length, 1.0)
    unit = m / length[..., None]
    return unit * (offset / length)[..., None], -perp(unit)


BRAKE_SPEEDS = np.linspace(0.0, 1.0, 41)  # the speeds along the heading tried, as shares of v_max


def brake_along_heading(
    points: FloatArray, dirs: FloatArray, valid: BoolArray, heading: FloatArray, max_speed: float
) -> FloatArray:
    """For robots whose lines cannot all be met: the velocity s h along the heading h, 0 <= s <=
    max_speed, that violates the worst line least; of equally good speeds the slowest. A
    differential drive follows it at once (no turn), where a least-violating sideways command
    would first have to be turned to while the robot keeps moving."""
    h = pair(np.cos(heading), np.sin(heading))  # (G, 2)
    speeds = BRAKE_SPEEDS * max_speed
    # violation of line l at speed s: det(d, p) - s det(d, h), a line in s
    base = np.where(valid, det(dirs, points), -np.inf)[:, None, :]  # (G, 1, L)
    slope = np.where(valid, det(dirs, h[:, None, :]), 0.0)[:, None, :]
    worst = (base - speeds[None, :, None] * slope).max(axis=2, initial=-np.inf)  # (G, S)
    best = np.argmin(worst + 1e-12 * np.arange(len(speeds)), axis=1)  # ties: the slowest
    return h * speeds[best][:, None]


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
    brake_headings: FloatArray | None = None,
    keep_forward: bool = False,
) -> SafetyBatch:
    """Closest velocity to each command (B, 2) inside the valid lines (B, L) and |v| <= max_speed.
    Commands already inside pass. Where the lines cannot all be met: with ``brake_headings`` (B,),
    ``brake_along_heading``; without, the least-violating velocity (LP 3), the first ``n_hard``
    slots hard. ``keep_forward`` (with ``brake_headings``): a changed command also keeps
    v . h >= 0 where the other lines allow it, else it is their optimum (the line goes last: LP 2's
    result at a failed line is the optimum of the lines before it)."""
    speed = np.hypot(commands[:, 0], commands[:, 1])
    passes = (speed <= max_speed) & (violations(points, dirs, valid, commands) <= 0.0)
    out = commands.copy()
    feasible = np.ones(len(commands), bool)
    rows = np.flatnonzero(~passes)
    if rows.size:
        p, d, ok = points[rows], dirs[rows], valid[rows]
        if keep_forward and brake_headings is not None:
            h = pair(np.cos(brake_headings[rows]), np.sin(brake_headings[rows]))
            lp_p = np.concatenate([p, np.zeros((len(rows), 1, 2))], 1)
            lp_d = np.concatenate([d, -perp(h)[:, None, :]], 1)  # allowed side: perp(-perp(h)) = h
            lp_ok = np.concatenate([ok, np.ones((len(rows), 1), bool)], 1)
            result, fail = linear_program2(
                lp_p, lp_d, lp_ok, max_speed, commands[rows], False, eps=LP_EPSILON
            )
            fail = np.minimum(fail, ok.shape[1])  # only the forward line failed: the others hold
        else:
            result, fail = linear_program2(p, d, ok, max_speed, commands[rows], False, eps=LP_EPSILON)
        infeasible = fail < ok.shape[1]
        if infeasible.any() and brake_headings is not None:
            g = np.flatnonzero(infeasible)
            result[g] = brake_along_heading(p[g], d[g], ok[g], brake_headings[rows[g]], max_speed)
        elif infeasible.any():  # rare: skip the grouping when every row is feasible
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
