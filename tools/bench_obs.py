"""Benchmark compute_rvop + build_observation (median ms per call, one control step).

Scenes resemble the test scenes (docs/reference.md#the-15-scenes): N robots evenly on a circle
(radius 5 m, 10 m for N = 30), small obstacles (alternating cylinders r = 0.125 and triangles of
circumradius 0.25) on rings of radius 1, 2.5, 5 and 8 m, and a corridor (walls y = +-4, two
wall-attached triangles of circumradius 1.33). "crowded" packs the same robots into the centre
(the free points of a 0.5 m grid nearest to the origin, clear of the obstacles), the worst case
for robot-robot pairs.

    .venv/bin/python tools/bench_obs.py [--repeats 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rvop_dist.config import ObsConfig
from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import static_contours
from rvop_dist.obs.observation import build_observation
from rvop_dist.obs.rvop import compute_rvop

ROBOT_RADIUS = 0.2


def triangle(centre: np.ndarray, radius: float, angles_deg: tuple[float, ...]) -> np.ndarray:
    a = np.deg2rad(np.asarray(angles_deg))
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def small_obstacles(count: int) -> Obstacles:
    """``count`` small obstacles on rings (8: 6 on r = 2.5 + 2 on r = 1; 35: 20/10/5 on r = 8/5/2.5)."""
    rings = {0: [], 8: [(6, 2.5), (2, 1.0)], 35: [(20, 8.0), (10, 5.0), (5, 2.5)]}[count]
    circles, polygons = [], []
    k = 0
    for num, radius in rings:
        for j in range(num):
            angle = 2 * np.pi * (j + 0.5) / num
            centre = radius * np.array([np.cos(angle), np.sin(angle)])
            if k % 2 == 0:
                circles.append([centre[0], centre[1], 0.125])
            else:
                polygons.append(triangle(centre, 0.25, (0.0, 135.0, 225.0)))
            k += 1
    return Obstacles(circles=np.array(circles).reshape(-1, 3), polygons=tuple(polygons))


def corridor() -> Obstacles:
    walls = np.array([[-20.0, 4.0, 20.0, 4.0], [-20.0, -4.0, 20.0, -4.0]])
    r_big = 1.33
    top = triangle(np.array([2.5, 4 - 8 / 12]), r_big, (-90.0, 30.0, 150.0))
    bottom = triangle(np.array([-2.5, -4 + 8 / 12]), r_big, (-150.0, -30.0, 90.0))
    return Obstacles(polygons=(top, bottom), walls=walls)


def robot_positions(n: int, crowded: bool, in_corridor: bool, obstacles: Obstacles) -> np.ndarray:
    """Start layout, or (crowded) the n free points of a 0.5 m grid nearest to the centre."""
    if crowded:
        grid = 0.5 * np.stack(np.meshgrid(np.arange(-12, 13), np.arange(-12, 13)), axis=-1).reshape(-1, 2)
        bounds = static_contours(obstacles, ROBOT_RADIUS).bounds
        gap = (
            np.hypot(grid[:, None, 0] - bounds[None, :, 0], grid[:, None, 1] - bounds[None, :, 1])
            - bounds[:, 2]
        )
        free = grid[np.all(gap > 0.05, axis=1)] if len(bounds) else grid
        if in_corridor:  # bounding discs of the walls cover everything: keep inside the corridor
            free = grid[(np.abs(grid[:, 1]) < 3.5) & np.all(gap[:, :2] > 0.05, axis=1)]
        return free[np.argsort(np.hypot(free[:, 0], free[:, 1]), kind="stable")[:n]]
    if in_corridor:
        half = (n + 1) // 2
        ys = np.linspace(-3.0, 3.0, half)
        left = np.stack([np.full(half, -7.5), ys], axis=1)
        return np.concatenate([left, left * [-1, 1]])[:n]
    radius = 10.0 if n >= 30 else 5.0
    angle = 2 * np.pi * np.arange(n) / n
    return radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)


def time_case(
    n: int, obstacles: Obstacles, positions: np.ndarray, repeats: int
) -> tuple[float, float, float]:
    """(median ms, min ms, mean number of observed entities per robot)."""
    rng = np.random.default_rng(0)
    cfg = ObsConfig()
    static = static_contours(obstacles, ROBOT_RADIUS)
    velocities = rng.uniform(-1, 1, (n, 2))
    headings = rng.uniform(-np.pi, np.pi, n)
    yaw = rng.uniform(-1, 1, n)
    goals = -positions
    times, counts = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        result = compute_rvop(
            positions, velocities, static, robot_radius=ROBOT_RADIUS, sensing_range=cfg.sensing_range
        )
        build_observation(
            result,
            positions=positions,
            headings=headings,
            velocities=velocities,
            yaw_rates=yaw,
            goals=goals,
            cfg=cfg,
        )
        times.append(time.perf_counter() - start)
        counts.append(result.observed.sum(1).mean())
    return 1e3 * float(np.median(times)), 1e3 * float(np.min(times)), float(np.mean(counts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    cases = [("0 obstacles", lambda: Obstacles(), False)]
    cases += [
        ("8 small", lambda: small_obstacles(8), False),
        ("35 small", lambda: small_obstacles(35), False),
    ]
    cases += [("corridor", corridor, True)]
    print(
        f"{'robots':>6} {'obstacles':>12} {'layout':>8} {'median ms':>10} {'min ms':>8} "
        f"{'observed/robot':>15}"
    )
    for n in (4, 14, 30):
        for name, make, in_corridor in cases:
            for crowded in (False, True):
                obstacles = make()
                positions = robot_positions(n, crowded, in_corridor, obstacles)
                ms, best, seen = time_case(n, obstacles, positions, args.repeats)
                layout = "crowded" if crowded else "start"
                print(f"{n:>6} {name:>12} {layout:>8} {ms:>10.3f} {best:>8.3f} {seen:>15.1f}")


if __name__ == "__main__":
    main()
