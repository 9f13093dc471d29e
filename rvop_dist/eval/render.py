"""Top-down pictures of an evaluated episode (matplotlib Agg -> RGB frames -> imageio).

* ``.gif`` / ``.mp4``: an animation, one frame every ``every`` control steps (every 3rd at 25 Hz
  = 0.12 s, played in real time), robots as discs with a heading tick and a 3 s trail, goals as
  crosses, obstacles, a clock; a robot gets a thick red ring from its first collision on and
  turns hollow once parked at its goal.
  MP4 goes through imageio-ffmpeg.
* ``.png``: one summary picture of the whole episode: full trails, start and end discs, goals,
  a red marker where each robot first collided, and the episode's metrics in the title.

World frame, metres. The static part (obstacles, goals) is drawn once; each frame only updates
the robot artists, which keeps a 250-frame GIF of 30 robots to seconds of drawing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from matplotlib.collections import LineCollection, PatchCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from rvop_dist.eval.episodes import Trajectory  # noqa: E402
from rvop_dist.eval.metrics import episode_metrics  # noqa: E402
from rvop_dist.outputs import write_picture  # noqa: E402
from rvop_dist.scenes.draw import GOAL_COLOR, draw_obstacles  # noqa: E402

TRAIL_SECONDS = 3.0  # length of the trail behind each robot in the animation
COLLISION_COLOR = "#d62728"


def robot_colors(n: int) -> npt.NDArray[np.float64]:
    """(n, 4) RGBA, distinct hues so trails can be told apart (tab20 up to 20 robots)."""
    if n <= 20:
        return plt.get_cmap("tab20")(np.arange(n))  # integer indices pick the listed colours
    return plt.get_cmap("turbo")(np.linspace(0.0, 1.0, n))


def frame_steps(num_steps: int, every: int) -> npt.NDArray[np.int64]:
    """State indices drawn in the animation: 0, every, 2*every, ... and always the last state."""
    steps = np.arange(0, num_steps + 1, every)
    return steps if steps[-1] == num_steps else np.append(steps, num_steps)


def _axes(trajectory: Trajectory, title: str, *, width_px: int = 480):
    w, h = trajectory.layout.view
    fig_w = width_px / 100.0
    # At most 3 widths tall: a 2 x 1000 m view asked for a 480 000-pixel canvas (bad_alloc).
    fig, ax = plt.subplots(figsize=(fig_w, min(fig_w * h / w, 3.0 * fig_w) + 0.35), dpi=100)
    draw_obstacles(ax, trajectory.layout.obstacles)
    goals = trajectory.record.goals
    ax.scatter(goals[:, 0], goals[:, 1], marker="x", s=18, color=GOAL_COLOR, linewidths=1.0, zorder=3)
    ax.set_xlim(-w / 2.0, w / 2.0)
    ax.set_ylim(-h / 2.0, h / 2.0)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)
    ax.set_title(title, fontsize=8)
    fig.tight_layout(pad=0.3)
    return fig, ax


def _first_collision(collided: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """(N,) state index of each robot's first collision (collided[t-1] is state t), -1 if none."""
    if len(collided) == 0:  # no step yet (the PettingZoo adapter renders right after reset)
        return np.full(collided.shape[1], -1, dtype=np.int64)
    hit = collided.any(axis=0)
    return np.where(hit, collided.argmax(axis=0) + 1, -1)


def render_frames(
    trajectory: Trajectory,
    *,
    robot_radius: float,
    every: int = 3,
    title: str = "",
    width_px: int = 480,
    steps: Sequence[int] | None = None,
) -> list[npt.NDArray[np.uint8]]:
    """RGB frames (H, W, 3) uint8 of the episode, one per ``frame_steps`` (or per state index in
    ``steps``: the PettingZoo adapter draws only the latest state)."""
    rec = trajectory.record
    pos, heading, n = rec.positions, trajectory.headings, rec.num_robots
    colors = robot_colors(n)
    first_hit = _first_collision(rec.collided)
    parked = np.where(rec.reached_step >= 1, rec.reached_step, np.iinfo(np.int64).max)
    trail_len = max(1, int(round(TRAIL_SECONDS / rec.dt)))
    red = matplotlib.colors.to_rgba_array(COLLISION_COLOR)

    fig, ax = _axes(trajectory, title, width_px=width_px)
    # Blitting: the static picture (axes, ticks, obstacles, goals) is rendered once and restored
    # for every frame; only the robot artists are drawn again (text layout dominated otherwise).
    trails = LineCollection([], colors=colors, linewidths=1.0, alpha=0.6, zorder=3, animated=True)
    discs = PatchCollection([], linewidth=0.8, zorder=4, animated=True)
    ticks = LineCollection([], colors="black", linewidths=1.0, zorder=5, animated=True)
    clock = ax.text(0.01, 0.99, "", transform=ax.transAxes, va="top", fontsize=7, zorder=6, animated=True)
    dynamic = (trails, discs, ticks, clock)
    for artist in dynamic[:3]:
        ax.add_collection(artist)
    frames = []
    try:
        fig.canvas.draw()
        background = fig.canvas.copy_from_bbox(fig.bbox)
        for t in frame_steps(rec.num_steps, every) if steps is None else steps:
            p = pos[t]
            trails.set_segments([pos[max(0, t - trail_len) : t + 1, i] for i in range(n)])
            discs.set_paths([Circle(tuple(c), robot_radius) for c in p])
            hit = (first_hit >= 0) & (first_hit <= t)
            done = (parked <= t)[:, None]
            discs.set_facecolor(np.where(done, (1.0, 1.0, 1.0, 0.0), colors))
            edge = np.where(hit[:, None], red, (0.0, 0.0, 0.0, 1.0))
            discs.set_edgecolor(np.where(done & ~hit[:, None], colors, edge))
            discs.set_linewidth(np.where(hit, 2.0, 0.8))
            tip = p + robot_radius * np.stack([np.cos(heading[t]), np.sin(heading[t])], axis=1)
            ticks.set_segments(np.stack([p, tip], axis=1))
            arrived, collided = int((parked <= t).sum()), int(hit.sum())
            clock.set_text(f"t = {t * rec.dt:5.1f} s   arrived {arrived}/{n}   collided {collided}")
            fig.canvas.restore_region(background)
            for artist in dynamic:
                ax.draw_artist(artist)
            frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    finally:
        plt.close(fig)
    return frames


def render_summary(trajectory: Trajectory, path: str | Path, *, robot_radius: float, title: str = "") -> Path:
    """PNG of the whole episode: trails, start (hollow) and end discs, goals, first collisions."""
    rec = trajectory.record
    m = episode_metrics(rec, robot_radius)
    colors = robot_colors(rec.num_robots)
    summary = (
        f"success {np.mean(m['success']):.2f}  arrival {np.mean(m['arrived']):.2f}  "
        f"collided {np.mean(m['collided']):.2f}  steps {rec.num_steps}"
    )
    fig, ax = _axes(trajectory, f"{title}\n{summary}" if title else summary, width_px=720)
    try:
        ax.add_collection(
            LineCollection(
                [rec.positions[:, i] for i in range(rec.num_robots)], colors=colors, linewidths=1.0, zorder=3
            )
        )
        ax.add_collection(
            PatchCollection(
                [Circle(tuple(c), robot_radius) for c in rec.positions[0]],
                facecolor="none",
                edgecolor=colors,
                linestyle="--",
                zorder=4,
            )
        )
        ax.add_collection(
            PatchCollection(
                [Circle(tuple(c), robot_radius) for c in rec.positions[-1]],
                facecolor=colors,
                edgecolor="black",
                linewidth=0.5,
                zorder=4,
            )
        )
        first_hit = _first_collision(rec.collided)
        who = np.flatnonzero(first_hit >= 0)
        if who.size:
            where = rec.positions[first_hit[who], who]
            ax.scatter(
                where[:, 0],
                where[:, 1],
                marker="X",
                s=60,
                color=COLLISION_COLOR,
                edgecolors="black",
                linewidths=0.5,
                zorder=6,
                label="first collision",
            )
            ax.legend(loc="lower right", fontsize=7)
        path = Path(path)
        write_picture(path, lambda tmp: fig.savefig(tmp, dpi=100))
    finally:
        plt.close(fig)
    return path


def render_episode(
    trajectory: Trajectory, path: str | Path, *, robot_radius: float, every: int = 3, title: str = ""
) -> Path:
    """Write ``path`` by its suffix: .png summary, .gif or .mp4 animation. Returns the path."""
    import imageio.v2 as imageio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".png":
        return render_summary(trajectory, path, robot_radius=robot_radius, title=title)
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"--out {path}: use a .gif, .mp4 or .png file name")
    frames = render_frames(trajectory, robot_radius=robot_radius, every=every, title=title)
    fps = 1.0 / (every * trajectory.record.dt)  # real time
    if suffix == ".gif":
        write_picture(path, lambda tmp: imageio.mimwrite(tmp, frames, duration=1000.0 / fps, loop=0))  # ms
    else:
        # yuv420p needs even sizes; macro_block_size=1 keeps ours and lets ffmpeg pad nothing.
        even = [f[: f.shape[0] // 2 * 2, : f.shape[1] // 2 * 2] for f in frames]
        write_picture(
            path,
            lambda tmp: imageio.mimwrite(tmp, even, fps=fps, codec="libx264", macro_block_size=1, quality=7),
        )
    return path
