"""Placement primitives of the RL-RVOp scene generator (the original ``envCreator.py``).

Each primitive draws from an explicit ``np.random.Generator`` (no global RNG) and returns
world-frame positions in metres, or adds obstacles to an :class:`ObstacleBuilder`. "Sampling
slots" always means without replacement. The scene table in ``generators.py`` combines them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from rvop_dist.layout import FloatArray, Obstacles

SMALL_CIRCUMRADIUS = 0.25  # m, small polygon obstacles (``obs_r`` in the original)
SMALL_CYLINDER_RADIUS = 0.125  # m, = SMALL_CIRCUMRADIUS / 2
SMALL_ANGLE_SLOTS = 16  # small polygon vertices are drawn from 16 equally spaced angles
CORRIDOR_HALF_WIDTH = 4.0  # m, corridor walls at y = ±4 (gate and bigObs scenes)
WALL_LENGTH = 40.0  # m, every corridor wall spans x in [-20, 20]


@dataclass
class ObstacleBuilder:
    """Mutable accumulator of obstacles; :meth:`build` freezes it into :class:`Obstacles`."""

    circles: list[tuple[float, float, float]] = field(default_factory=list)
    polygons: list[FloatArray] = field(default_factory=list)
    walls: list[tuple[float, float, float, float]] = field(default_factory=list)

    def cylinder(self, center: FloatArray, radius: float) -> None:
        self.circles.append((float(center[0]), float(center[1]), float(radius)))

    def polygon(self, center: npt.ArrayLike, radius: float, angles: npt.ArrayLike) -> None:
        """Polygon with vertices ``center + radius·(cos a, sin a)``; ``angles`` ascending (→ CCW)."""
        angles = np.asarray(angles, dtype=np.float64)
        verts = np.asarray(center, dtype=np.float64) + radius * np.stack([np.cos(angles), np.sin(angles)], 1)
        self.polygons.append(verts)

    def wall(self, x1: float, y1: float, x2: float, y2: float) -> None:
        self.walls.append((float(x1), float(y1), float(x2), float(y2)))

    def build(self) -> Obstacles:
        return Obstacles(
            circles=np.asarray(self.circles, dtype=np.float64).reshape(-1, 3),
            polygons=tuple(self.polygons),
            walls=np.asarray(self.walls, dtype=np.float64).reshape(-1, 4),
        )


# --------------------------------------------------------------------------- small obstacles


def small_obstacles(obs: ObstacleBuilder, rng: np.random.Generator, centers: FloatArray, *, t: bool) -> None:
    """One small obstacle at each of ``centers`` (M, 2).

    50 % cylinder of radius 0.125; otherwise a polygon of circumradius 0.25 whose vertices are
    3 distinct angles (or, in "t" mode, 4 with probability 1/2) of 16 equally spaced ones, sorted
    ascending so the polygon is CCW (as in the original generator).
    """
    for c in np.asarray(centers, dtype=np.float64).reshape(-1, 2):
        if rng.random() < 0.5:
            obs.cylinder(c, SMALL_CYLINDER_RADIUS)
            continue
        k = 4 if (t and rng.random() < 0.5) else 3
        slots = np.sort(rng.choice(SMALL_ANGLE_SLOTS, size=k, replace=False))
        obs.polygon(c, SMALL_CIRCUMRADIUS, slots * (2.0 * np.pi / SMALL_ANGLE_SLOTS))


# --------------------------------------------------------------------------- rings and columns


def random_headings(rng: np.random.Generator, n: int) -> FloatArray:
    """Uniform headings in [0, 2π), (n,)."""
    return rng.random(n) * (2.0 * np.pi)


def ring_points(radius: float, angles: npt.ArrayLike) -> FloatArray:
    """Points ``radius·(cos a, sin a)`` for ``angles`` (n,). Returns (n, 2)."""
    angles = np.asarray(angles, dtype=np.float64)
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def ring_slots(rng: np.random.Generator, n: int, *, radius: float, slots: int) -> FloatArray:
    """``n`` of ``slots`` equally spaced points on a circle, plus one random global rotation. (n, 2)."""
    picked = rng.choice(slots, size=n, replace=False)
    return ring_points(radius, picked * (2.0 * np.pi / slots) + rng.random() * 2.0 * np.pi)


def evenly_on_ring(rng: np.random.Generator | None, n: int, *, radius: float) -> FloatArray:
    """``n`` evenly spaced points on a circle; randomly rotated if ``rng`` is given. (n, 2)."""
    offset = 0.0 if rng is None else rng.random() * 2.0 * np.pi
    return ring_points(radius, np.arange(n) * (2.0 * np.pi / n) + offset)


def circle_robot(rng: np.random.Generator, n: int, size: str) -> FloatArray:
    """'l': n of 60 slots (6°) on radius 5 m; 's': n of 36 slots (10°) on radius 3.3 m."""
    return (
        ring_slots(rng, n, radius=5.0, slots=60) if size == "l" else ring_slots(rng, n, radius=3.3, slots=36)
    )


def circle_obstacle_centers(rng: np.random.Generator, n: int, size: str) -> FloatArray:
    """'l': n of 15 slots (24°) on radius 2.5 m; 's': n of 6 slots (60°) on radius 1.0 m."""
    return (
        ring_slots(rng, n, radius=2.5, slots=15) if size == "l" else ring_slots(rng, n, radius=1.0, slots=6)
    )


def two_columns(rng: np.random.Generator, n: int, *, x: float, step: float, k_range: range) -> FloatArray:
    """⌊n/2⌋ points at −x and ⌈n/2⌉ at +x, y = step·(k + U/8), k drawn per side from ``k_range``."""
    sides = []
    for sign, count in ((-1.0, n // 2), (1.0, n - n // 2)):
        k = rng.choice(np.asarray(k_range), size=count, replace=False)
        y = step * (k + rng.random(count) / 8.0)
        sides.append(np.stack([np.full(count, sign * x), y], axis=1))
    return np.concatenate(sides, axis=0)


def line_robot(rng: np.random.Generator, n: int, size: str) -> FloatArray:
    """'l': x = ±5, y step 0.5, k in −10…9; 's': x = ±2.5, k in −5…4."""
    if size == "l":
        return two_columns(rng, n, x=5.0, step=0.5, k_range=range(-10, 10))
    return two_columns(rng, n, x=2.5, step=0.5, k_range=range(-5, 5))


def line_obstacle_centers(rng: np.random.Generator, n: int, size: str) -> FloatArray:
    """'l': x = ±3.75, y step 0.75, k in −10…9; 's': x = ±1.5, k in −5…4."""
    if size == "l":
        return two_columns(rng, n, x=3.75, step=0.75, k_range=range(-10, 10))
    return two_columns(rng, n, x=1.5, step=0.75, k_range=range(-5, 5))


def gate_robot(rng: np.random.Generator, n: int) -> FloatArray:
    """x = ±7.5, y = 0.5·(k + U/8), k in −7…6 (14 slots per side, so n ≤ 28)."""
    return two_columns(rng, n, x=7.5, step=0.5, k_range=range(-7, 7))


def jittered_column(rng: np.random.Generator, *, x: float, step: float, count: int) -> FloatArray:
    """``count`` points at x, centred on y = 0: y = step·(k − count/2 + 1/2 + U/8), k = 0…count−1."""
    k = np.arange(count)
    y = step * (k - count / 2.0 + 0.5 + rng.random(count) / 8.0)
    return np.stack([np.full(count, float(x)), y], axis=1)


# --------------------------------------------------------------------------- corridors


def corridor_walls(obs: ObstacleBuilder, half_width: float = CORRIDOR_HALF_WIDTH) -> None:
    """Two 40 m walls at y = ±half_width (x from −20 to 20)."""
    half = WALL_LENGTH / 2.0
    obs.wall(-half, -half_width, half, -half_width)
    obs.wall(-half, half_width, half, half_width)


def gate_obstacle(obs: ObstacleBuilder, rng: np.random.Generator, gate_ratio: float, *, t: bool) -> None:
    """Corridor y = ±4 with barriers of length 8·g hanging from the walls.

    Not t: one barrier at x = 0 on the top or the bottom wall (random). t: two barriers at
    x = ±2.25, one on each wall (which one is left is random).
    """
    corridor_walls(obs)
    w, length = CORRIDOR_HALF_WIDTH, 2.0 * CORRIDOR_HALF_WIDTH * gate_ratio
    if not t:
        s = 1.0 if rng.random() < 0.5 else -1.0
        obs.wall(0.0, s * w, 0.0, s * (w - length))
        return
    x = 2.25 if rng.random() < 0.5 else -2.25
    obs.wall(x, w, x, w - length)
    obs.wall(-x, -w, -x, -(w - length))


def big_obstacle(
    obs: ObstacleBuilder, rng: np.random.Generator, gate_ratio: float, *, t: bool, mode: int
) -> None:
    """Corridor y = ±4 plus large obstacles of circumradius r_b = (2/3)·8·g (the original's ``bigObs``).

    not t, mode 0: two wall-touching triangles, point-symmetric about the origin, at
    (±2.5, 4 − 8g/3) (random sign); not t, mode 1: a triangle at the origin from 3 of 5 equally
    spaced angles plus a random offset; t, mode 0: a cylinder of radius 0.75·r_b at the origin;
    t, mode 1: a quadrilateral from 4 of 6 equally spaced angles plus a random offset.
    """
    corridor_walls(obs)
    width = 2.0 * CORRIDOR_HALF_WIDTH
    r_b = gate_ratio * width * 2.0 / 3.0
    origin = np.zeros(2)
    if t and mode == 0:
        obs.cylinder(origin, 0.75 * r_b)
    elif mode == 0:
        x = 2.5 if rng.random() < 0.5 else -2.5
        y = CORRIDOR_HALF_WIDTH - gate_ratio * width / 3.0
        obs.polygon(np.array([x, y]), r_b, np.deg2rad([-90.0, 30.0, 150.0]))
        obs.polygon(np.array([-x, -y]), r_b, np.deg2rad([-150.0, -30.0, 90.0]))
    else:
        k, slots = (4, 6) if t else (3, 5)
        picked = np.sort(rng.choice(slots, size=k, replace=False))
        obs.polygon(origin, r_b, (picked + rng.random()) * (2.0 * np.pi / slots))
