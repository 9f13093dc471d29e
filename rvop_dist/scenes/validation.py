"""Checks that a :class:`SceneLayout` is physically sensible before anyone simulates it.

One function, :func:`validate_layout`, is used by the scene generators (which resample with
:func:`draw_valid` when a draw fails) and by the scene-file loader (which reports the first
problem to the user). Every
message names the offending item, e.g. ``"robot 3: start overlaps robot 1 (distance 0.31 m <
0.40 m)"``. Pure numpy geometry in the world frame, metres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rvop_dist.layout import FloatArray, Obstacles, SceneLayout

_EPS = 1e-9  # m; below this a length counts as zero
MAX_ATTEMPTS = 20  # draws of one generated scene before its last error is raised
# per scene: MuJoCo cannot allocate the data of a 2,000-robot scene here (1,600 build in 14 s),
# so the bound sits well below, and a scene file of 10,000 robots fails at once, not 250 s later
MAX_ROBOTS = 1_000
MAX_OBSTACLES = 1_000_000  # per scene (a 10 MB scene file holds about 150 000)
_PAIR_BLOCK = 4_000_000  # distances per block of the pairwise check: memory stays ~100 MB at any N


class SceneError(ValueError):
    """A scene layout (generated or read from a file) is invalid; the message names the item."""


# Every seed is 32-bit: an evaluation episode's seed keeps its base seed's low 32 bits
# (``protocol.episode_seed``), so a larger seed would silently repeat a smaller one's layouts.
SEED_LIMIT = 2**32


def check_seed(flag: str, seed: int) -> None:
    """A seed option in [0, 2^32), or one line naming it."""
    if not 0 <= seed < SEED_LIMIT:
        raise SceneError(f"{flag} {seed}: must be in [0, 2^32) (seeds are 32-bit)")


# --------------------------------------------------------------------------- geometry


def segment_distances(points: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from each of ``points`` (M, 2) to each segment a_k→b_k (a, b: (K, 2)). Returns (M, K)."""
    ab = b - a  # (K, 2)
    rel = points[:, None, :] - a[None, :, :]  # (M, K, 2)
    t = np.clip(np.einsum("mkd,kd->mk", rel, ab) / np.maximum(np.sum(ab * ab, axis=1), _EPS**2), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab, axis=-1)


def polygon_signed_distance(points: FloatArray, vertices: FloatArray) -> FloatArray:
    """Signed distance from ``points`` (M, 2) to a convex CCW polygon (k, 2): negative inside. (M,)."""
    nxt = np.roll(vertices, -1, axis=0)
    edges = nxt - vertices  # (k, 2)
    rel = points[:, None, :] - vertices[None, :, :]  # (M, k, 2)
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    inside = np.all(cross >= 0.0, axis=1)  # left of every CCW edge
    nearest = segment_distances(points, vertices, nxt).min(axis=1)
    return np.where(inside, -nearest, nearest)


def obstacle_clearances(points: FloatArray, obstacles: Obstacles) -> list[tuple[str, int, FloatArray]]:
    """Signed surface distance of ``points`` (M, 2) to every obstacle.

    Returns ``[(kind, index, distance (M,)), ...]`` with kind in {"cylinder", "polygon", "wall"};
    distance is negative inside a cylinder or polygon and never negative for a wall.
    """
    out: list[tuple[str, int, FloatArray]] = []
    for i, (cx, cy, r) in enumerate(obstacles.circles):
        out.append(("cylinder", i, np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r))
    for i, verts in enumerate(obstacles.polygons):
        out.append(("polygon", i, polygon_signed_distance(points, verts)))
    walls = np.asarray(obstacles.walls, dtype=np.float64).reshape(-1, 4)
    wall_dist = segment_distances(points, walls[:, :2], walls[:, 2:])  # (M, Nw)
    out += [("wall", i, wall_dist[:, i]) for i in range(len(walls))]
    return out


# --------------------------------------------------------------------------- checks


def _check_shape(what: str, arr: object, shape: tuple[int | None, ...]) -> FloatArray:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise SceneError(f"{what}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise SceneError(f"{what}: contains NaN or infinite values")
    return a


def check_polygon(label: str, vertices: object) -> FloatArray:
    """Raise :class:`SceneError` unless ``vertices`` is a strictly convex CCW polygon (k ≥ 3, 2).

    ``label`` names the polygon in the message, e.g. ``"obstacle polygon 0"``.
    """
    v = _check_shape(f"{label}: vertices", vertices, (None, 2))
    if len(v) < 3:
        raise SceneError(f"{label}: needs at least 3 vertices, got {len(v)}")
    e1 = np.roll(v, -1, axis=0) - v  # edge i: v_i -> v_{i+1}
    if np.any(np.linalg.norm(e1, axis=1) < _EPS):
        raise SceneError(f"{label}: has repeated consecutive vertices")
    e2 = np.roll(e1, -1, axis=0)  # edge i+1
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    turn = np.arctan2(cross, np.sum(e1 * e2, axis=1))
    scale = float(np.max(np.linalg.norm(e1, axis=1))) ** 2
    if np.all(cross < 0.0):
        raise SceneError(f"{label}: vertices are clockwise; list them counter-clockwise")
    bad = np.flatnonzero(cross <= 1e-12 * scale)
    # All left turns but a total turn of 4π or more is a self-intersecting star, also not convex.
    if len(bad) or abs(float(turn.sum()) - 2.0 * np.pi) > 1e-6:
        where = f" at vertex {(int(bad[0]) + 1) % len(v)}" if len(bad) else " (self-intersecting)"
        raise SceneError(f"{label}: not strictly convex and counter-clockwise{where}")
    return v


def check_obstacles(obstacles: Obstacles) -> None:
    """The obstacles' own rules (positive radii, convex counter-clockwise polygons, walls of some
    length), raised as ``SceneError`` naming the obstacle; also ``RobotPolicy``'s map check."""
    circles = _check_shape("obstacle cylinders", obstacles.circles, (None, 3))
    for i in np.flatnonzero(circles[:, 2] <= 0.0):
        raise SceneError(f"obstacle cylinder {i}: radius must be positive, got {circles[i, 2]:g}")
    for k, verts in enumerate(obstacles.polygons):
        check_polygon(f"obstacle polygon {k}", verts)
    walls = _check_shape("obstacle walls", obstacles.walls, (None, 4))
    for i in np.flatnonzero(np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1]) < _EPS):
        raise SceneError(f"obstacle wall {i}: has zero length")


def _check_pairwise(points: FloatArray, min_dist: float, label: str) -> None:
    """Raise if two of ``points`` (N, 2) are closer than ``min_dist``, naming the later robot.

    ``label`` formats the clash, e.g. ``"start overlaps robot {i}"``.
    """
    n = len(points)
    best, i, j = np.inf, 0, 0
    rows = max(1, _PAIR_BLOCK // max(n, 1))
    for start in range(0, n - 1, rows):  # blocks of rows: an N x N matrix would not fit at large N
        d = np.linalg.norm(points[start : start + rows, None, :] - points[None, :, :], axis=-1)
        d[np.arange(n)[None, :] <= np.arange(start, start + len(d))[:, None]] = np.inf  # pairs i < j
        k = int(np.argmin(d))
        if d.flat[k] < best:
            best, i, j = float(d.flat[k]), start + k // n, k % n
    if best < min_dist:
        clash = label.format(i=i)
        raise SceneError(f"robot {j}: {clash} (distance {best:.2f} m < {min_dist:.2f} m)")


def _check_points_vs_obstacles(points: FloatArray, what: str, obstacles: Obstacles, radius: float) -> None:
    for kind, idx, dist in obstacle_clearances(points, obstacles):
        hits = np.flatnonzero(dist <= radius)
        if len(hits) == 0:
            continue
        r = int(hits[0])
        p = f"({points[r, 0]:.2f}, {points[r, 1]:.2f})"
        if dist[r] < 0.0 or (kind == "wall" and dist[r] < _EPS):
            raise SceneError(f"robot {r}: {what} {p} is inside obstacle {kind} {idx}")
        raise SceneError(
            f"robot {r}: {what} {p} touches obstacle {kind} {idx} "
            f"(clearance {dist[r]:.2f} m <= robot radius {radius:.2f} m)"
        )


def validate_layout(layout: SceneLayout, robot_radius: float) -> None:
    """Raise :class:`SceneError` naming the first problem found in ``layout``; return None if valid.

    Checks: array shapes and NaN/inf; cylinder radius > 0; polygons strictly convex and CCW
    (clockwise input is rejected, not silently fixed); walls of non-zero length; no two starts
    (or two goals) closer than 2·robot_radius; no start or goal inside an obstacle or within
    robot_radius of its surface (i.e. inside or touching the obstacle inflated by the robot).
    """
    if not (np.isfinite(robot_radius) and robot_radius > 0.0):
        raise SceneError(f"robot radius must be positive, got {robot_radius}")
    starts = _check_shape("robot starts", layout.starts, (None, 2))
    n = len(starts)
    if n == 0:
        raise SceneError(f"scene {layout.name!r}: has no robots")
    if n > MAX_ROBOTS:
        raise SceneError(f"scene {layout.name!r}: {n} robots, more than the {MAX_ROBOTS} a scene may hold")
    obstacles = len(layout.obstacles.circles) + len(layout.obstacles.polygons) + len(layout.obstacles.walls)
    if obstacles > MAX_OBSTACLES:
        raise SceneError(
            f"scene {layout.name!r}: {obstacles} obstacles, more than the {MAX_OBSTACLES} a scene may hold"
        )
    goals = _check_shape("robot goals", layout.goals, (n, 2))
    _check_shape("robot headings", layout.headings, (n,))
    check_obstacles(layout.obstacles)
    _check_pairwise(starts, 2.0 * robot_radius, "start overlaps robot {i}")
    _check_pairwise(goals, 2.0 * robot_radius, "goal overlaps the goal of robot {i}")
    _check_points_vs_obstacles(starts, "start", layout.obstacles, robot_radius)
    _check_points_vs_obstacles(goals, "goal", layout.obstacles, robot_radius)


def draw_valid(draw: Callable[[], SceneLayout], robot_radius: float) -> SceneLayout:
    """Call ``draw()`` until the layout validates (at most ``MAX_ATTEMPTS``); re-raise the last error."""
    for attempt in range(MAX_ATTEMPTS):
        layout = draw()
        try:
            validate_layout(layout, robot_radius)
            return layout
        except SceneError as err:
            if attempt == MAX_ATTEMPTS - 1:
                message = f"scene {layout.name!r}: no valid draw in {MAX_ATTEMPTS} tries: {err}"
                raise SceneError(message) from err
    raise AssertionError("unreachable")
