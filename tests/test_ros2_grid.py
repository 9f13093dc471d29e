"""Obstacles from an occupancy grid (rvop_dist/ros2/grid.py), against the cells themselves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rvop_dist.ros2.grid import obstacles_from_grid, occupied_rectangles


@settings(max_examples=60, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_the_rectangles_cover_exactly_the_occupied_cells(occupied):
    covered = np.zeros(occupied.shape, dtype=int)
    for r0, r1, c0, c1 in occupied_rectangles(occupied):
        assert 0 <= r0 < r1 <= occupied.shape[0] and 0 <= c0 < c1 <= occupied.shape[1]
        covered[r0:r1, c0:c1] += 1
    np.testing.assert_array_equal(covered, occupied.astype(int))  # every cell once, no free cell


def test_a_wall_is_one_rectangle_and_the_map_frame_is_applied():
    grid = np.zeros((6, 8), dtype=np.int8)
    grid[1:5, 2] = 100  # a vertical wall of 4 cells
    grid[0, 5:8] = 90  # a horizontal one of 3
    grid[3, 6] = -1  # unknown: no obstacle
    grid[5, 0] = 50  # below the occupied threshold
    assert occupied_rectangles(grid >= 65) == [(0, 1, 5, 8), (1, 5, 2, 3)]
    res, yaw = 0.05, math.pi / 2
    obstacles = obstacles_from_grid(grid.ravel(), 8, 6, res, (1.0, 2.0, yaw))
    assert len(obstacles.polygons) == 2
    wall = obstacles.polygons[1]  # cells rows 1-4, column 2: x in [0.10, 0.15], y in [0.05, 0.25] in the map
    local = np.array([[0.10, 0.05], [0.15, 0.05], [0.15, 0.25], [0.10, 0.25]])
    expected = np.column_stack([1.0 - local[:, 1], 2.0 + local[:, 0]])  # rotated a quarter turn
    np.testing.assert_allclose(wall, expected, atol=1e-12)
    edges = np.roll(wall, -1, axis=0) - wall
    assert all(np.cross(edges[k], edges[(k + 1) % 4]) > 0 for k in range(4))  # counter-clockwise


def test_a_grid_that_does_not_fit_its_size_is_refused():
    with pytest.raises(ValueError, match="5 cells for 2 x 3"):
        obstacles_from_grid([0] * 5, 2, 3, 0.05, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="resolution 0"):
        obstacles_from_grid([0] * 6, 2, 3, 0.0, (0.0, 0.0, 0.0))
