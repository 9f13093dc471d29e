"""Top-down drawings of scene layouts with matplotlib (Agg backend, no display needed).

``draw_layout`` writes one PNG of a layout (atomically; ``show_scene`` is ``scene show``);
``draw_obstacles`` and ``draw_robots`` draw onto an existing axes so an episode renderer can
reuse them frame by frame. World frame, metres; the view extent is centred on the origin.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: rollout machines and CI have no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.collections import LineCollection, PatchCollection  # noqa: E402
from matplotlib.patches import Circle, Patch, Polygon  # noqa: E402

from rvop_dist.layout import FloatArray, Obstacles, SceneLayout  # noqa: E402

OBSTACLE_COLOR = "#b22222"  # red, as in the original renders
ROBOT_COLOR = "#1f77b4"
MAX_INCHES = 24.0  # the longest side of a scene picture (2880 pixels at 120 dpi)
GOAL_COLOR = "#2ca02c"


def draw_obstacles(ax: Axes, obstacles: Obstacles, *, color: str = OBSTACLE_COLOR) -> None:
    """Cylinders and polygons as filled shapes, walls as thick lines, onto ``ax``."""
    patches: list[Patch] = [Circle((x, y), r) for x, y, r in obstacles.circles]
    patches += [Polygon(np.asarray(v), closed=True) for v in obstacles.polygons]
    if patches:
        ax.add_collection(
            PatchCollection(patches, facecolor=color, edgecolor="black", linewidth=0.5, zorder=2)
        )
    if len(obstacles.walls):
        segments = list(np.asarray(obstacles.walls).reshape(-1, 2, 2))  # LineCollection takes a sequence
        ax.add_collection(LineCollection(segments, colors=color, linewidths=3.0, capstyle="butt", zorder=2))


def draw_robots(
    ax: Axes,
    positions: FloatArray,
    headings: FloatArray,
    *,
    robot_radius: float = 0.2,
    goals: FloatArray | None = None,
    labels: bool = True,
) -> None:
    """Robots (N, 2) as discs with a heading line and their id; optional goals (N, 2) as crosses
    joined to their robot by a dashed line."""
    positions = np.asarray(positions, dtype=np.float64)
    headings = np.asarray(headings, dtype=np.float64)
    if goals is not None:
        goals = np.asarray(goals, dtype=np.float64)
        ax.add_collection(
            LineCollection(
                list(np.stack([positions, goals], axis=1)),
                colors=GOAL_COLOR,
                linestyles="--",
                linewidths=0.7,
                alpha=0.7,
                zorder=1,
            )
        )
        ax.scatter(goals[:, 0], goals[:, 1], marker="x", s=30, color=GOAL_COLOR, zorder=6)
    discs = [Circle((x, y), robot_radius) for x, y in positions]
    ax.add_collection(
        PatchCollection(discs, facecolor=ROBOT_COLOR, edgecolor="black", linewidth=0.5, alpha=0.85, zorder=4)
    )
    tips = positions + robot_radius * np.stack([np.cos(headings), np.sin(headings)], axis=1)
    ax.add_collection(
        LineCollection(list(np.stack([positions, tips], axis=1)), colors="white", linewidths=1.2, zorder=5)
    )
    if labels:
        for i, (x, y) in enumerate(positions):
            ax.annotate(
                str(i),
                (x, y),
                xytext=(0, 6),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=6,
                zorder=6,
            )


def draw_layout(
    layout: SceneLayout,
    path: str | Path,
    *,
    robot_radius: float = 0.2,
    title: str | None = None,
) -> None:
    """Write a top-down PNG of ``layout`` to ``path`` (parent folders are created; an existing
    picture there is replaced atomically). OutputPathError for another extension or a run folder."""
    from rvop_dist.outputs import check_picture_path, write_picture

    check_picture_path(Path(path), (".png",))
    w, h = layout.view
    # Half an inch per metre, at most MAX_INCHES a side: 2 km once asked for a 120 000-pixel canvas.
    size = (min(max(4.0, 0.5 * w), MAX_INCHES), min(max(4.0, 0.5 * h), MAX_INCHES))
    fig, ax = plt.subplots(figsize=size)
    try:
        draw_obstacles(ax, layout.obstacles)
        draw_robots(ax, layout.starts, layout.headings, robot_radius=robot_radius, goals=layout.goals)
        ax.set_xlim(-w / 2.0, w / 2.0)
        ax.set_ylim(-h / 2.0, h / 2.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, linewidth=0.3, alpha=0.5)
        ax.set_title(title if title is not None else f"{layout.name}: {layout.num_robots} robots")
        write_picture(Path(path), lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight"))
    finally:
        plt.close(fig)


def show_scene(name: str, seed: int, out: Path | None) -> Path:
    """``rvop-dist scene show``: every check (seed, the picture path, the scene's size) before the
    layout is built, then the PNG. Returns the path written."""
    from rvop_dist.outputs import check_picture_path
    from rvop_dist.scenes.generators import make_layout
    from rvop_dist.scenes.validation import SceneError, check_seed

    check_seed("--seed", seed)
    out = out or Path(f"scene-{Path(name).stem.replace(':', '_')}-{seed}.png")
    check_picture_path(out, (".png",))
    try:
        layout = make_layout(name, seed)
    except SceneError:
        raise
    except ValueError as err:  # an unknown scene or family parameter
        raise SceneError(f"scene {name!r}: {err}") from None
    draw_layout(layout, out, title=f"{name} (seed {seed})")
    return out
