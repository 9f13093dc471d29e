"""Static obstacles from an occupancy grid (``nav_msgs/OccupancyGrid``, what a ROS 2 map server
publishes on ``/map``): the occupied cells merged into as few axis-aligned rectangles as a greedy
row-by-row merge finds, each a convex polygon in the world frame.

Few, large obstacles matter here: the policy observes its nearest ``O_max`` entities, so a wall
given as one rectangle leaves the other slots for robots, where a wall of single cells would fill
them all. Pure numpy (no rclpy): the node passes the message's fields.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rvop_dist.layout import Obstacles

OCCUPIED_AT = 65  # occupancy (0-100) from which a cell is an obstacle: map_server's occupied_thresh 0.65
MAX_RECTANGLES = 20_000  # beyond this the map is refused: the filter checks every obstacle every step


def occupied_rectangles(occupied: npt.NDArray[np.bool_]) -> list[tuple[int, int, int, int]]:
    """(row0, row1, col0, col1), half-open, covering exactly the True cells of ``occupied``
    (rows, cols): each row's runs, and a run continued by the same run in the next row grows
    its rectangle (so a vertical wall is one rectangle, not one per row)."""
    done: list[tuple[int, int, int, int]] = []
    open_: dict[tuple[int, int], int] = {}  # (col0, col1) -> the row its rectangle started
    for r, row in enumerate(occupied):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(np.int8), [0]])))
        runs = set(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))
        for run in [run for run in open_ if run not in runs]:
            done.append((open_.pop(run), r, *run))
        for run in runs:
            open_.setdefault(run, r)
    done += [(start, len(occupied), *run) for run, start in open_.items()]
    return sorted(done)


def obstacles_from_grid(
    data: npt.ArrayLike,
    width: int,
    height: int,
    resolution: float,
    origin: tuple[float, float, float],
    *,
    occupied_at: int = OCCUPIED_AT,
) -> Obstacles:
    """The obstacles of a row-major occupancy grid (``data``: width x height values, -1 unknown,
    0-100 occupancy), ``resolution`` m per cell, ``origin`` (x, y, yaw) of cell (0, 0)'s corner.
    Unknown cells are not obstacles (nothing is known there to avoid)."""
    grid = np.asarray(data, dtype=np.int16)
    if grid.size != width * height:
        raise ValueError(f"occupancy grid: {grid.size} cells for {width} x {height}")
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"occupancy grid: resolution {resolution}, expected a finite number > 0")
    rects = occupied_rectangles(grid.reshape(height, width) >= occupied_at)
    if len(rects) > MAX_RECTANGLES:
        raise ValueError(
            f"occupancy grid: {len(rects)} obstacle rectangles, more than {MAX_RECTANGLES}; "
            "use a coarser map or a scene file"
        )
    x0, y0, yaw = origin
    c, s = math.cos(yaw), math.sin(yaw)
    polygons = []
    for r0, r1, c0, c1 in rects:
        # counter-clockwise in the grid frame (x along columns, y along rows), then into the world
        corners = np.array([[c0, r0], [c1, r0], [c1, r1], [c0, r1]], dtype=np.float64) * resolution
        polygons.append(
            np.column_stack(
                [x0 + c * corners[:, 0] - s * corners[:, 1], y0 + s * corners[:, 0] + c * corners[:, 1]]
            )
        )
    return Obstacles(polygons=tuple(polygons))
