"""Scene layouts: where robots start, where they go, and the static obstacles.

Pure numpy geometry in the world frame (metres, radians); no MuJoCo. A layout is what
scene generators and scene files produce and what the simulator, observation and
evaluation consume.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

OBSTACLE_HEIGHT = 0.5  # m, every static obstacle (as in the original)


@dataclass(frozen=True)
class Obstacles:
    """Static obstacles, world frame.

    circles:  (Nc, 3) rows ``[cx, cy, r]``.
    polygons: tuple of (k_i, 2) arrays, vertices of a convex polygon in counter-clockwise order.
    walls:    (Nw, 4) rows ``[x1, y1, x2, y2]``, zero-thickness segments.
    """

    circles: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    polygons: tuple[FloatArray, ...] = ()
    walls: FloatArray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def count(self) -> int:
        return len(self.circles) + len(self.polygons) + len(self.walls)


@dataclass(frozen=True)
class SceneLayout:
    """One episode's layout. ``starts``/``goals`` (N, 2), ``headings`` (N,) in radians."""

    name: str
    starts: FloatArray
    headings: FloatArray
    goals: FloatArray
    obstacles: Obstacles = field(default_factory=Obstacles)
    view: tuple[float, float] = (12.0, 12.0)  # drawing extent (w, h) in metres

    @property
    def num_robots(self) -> int:
        return len(self.starts)
