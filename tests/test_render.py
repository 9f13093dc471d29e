"""Episode rendering (GIF/MP4/PNG) and the training-curve plot."""

from __future__ import annotations

import sys
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from rvop_dist.cli import main
from rvop_dist.eval.episodes import Trajectory
from rvop_dist.eval.metrics import EpisodeRecord
from rvop_dist.eval.render import frame_steps, render_episode, render_frames
from rvop_dist.layout import Obstacles, SceneLayout
from rvop_dist.train.sinks import CsvWriter

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from plot_training import main as plot_main  # noqa: E402


def hand_trajectory(steps: int = 10, *, hit_at: int = 4) -> Trajectory:
    """Two robots driving right along y = +-1; robot 0 'collides' from state ``hit_at`` on."""
    t = np.arange(steps + 1)[:, None] * 0.1
    positions = np.stack(
        [np.concatenate([t - 2, np.full_like(t, 1.0)], 1), np.concatenate([t - 2, np.full_like(t, -1.0)], 1)],
        axis=1,
    )
    collided = np.zeros((steps, 2), bool)
    collided[hit_at - 1 :, 0] = True
    record = EpisodeRecord(
        positions=positions,
        velocities=np.zeros_like(positions),
        collided=collided,
        reached_step=np.array([-1, -1]),
        goals=np.array([[2.0, 1.0], [2.0, -1.0]]),
        dt=0.04,
        max_speed=1.0,
        time_limit_steps=steps,
    )
    layout = SceneLayout(
        name="hand",
        starts=positions[0],
        headings=np.zeros(2),
        goals=record.goals,
        obstacles=Obstacles(circles=np.array([[0.0, 0.0, 0.3]])),
        view=(6.0, 6.0),
    )
    return Trajectory(record=record, headings=np.zeros((steps + 1, 2)), layout=layout)


def red_pixels(frame: np.ndarray) -> int:
    """Pixels of the collision colour #d62728 (obstacles are #b22222, a darker red)."""
    return int(np.sum(np.all(np.abs(frame.astype(int) - [214, 39, 40]) < 12, axis=-1)))


def test_frame_steps_subsample_and_keep_the_last_state() -> None:
    np.testing.assert_array_equal(frame_steps(10, 3), [0, 3, 6, 9, 10])
    np.testing.assert_array_equal(frame_steps(9, 3), [0, 3, 6, 9])
    np.testing.assert_array_equal(frame_steps(0, 3), [0])


def test_frames_mark_a_robot_red_from_its_first_collision() -> None:
    frames = render_frames(hand_trajectory(hit_at=4), robot_radius=0.2, every=3, width_px=240)
    assert len(frames) == 5 and frames[0].dtype == np.uint8 and frames[0].shape[2] == 3
    assert len({f.shape for f in frames}) == 1
    counts = [red_pixels(f) for f in frames]  # states 0, 3, 6, 9, 10
    assert counts[0] == counts[1] == 0 and min(counts[2:]) > 20
    assert not np.array_equal(frames[0], frames[1])  # the robots moved


@pytest.mark.parametrize("suffix", [".gif", ".mp4", ".png"])
def test_render_episode_writes_readable_files(tmp_path: Path, suffix: str) -> None:
    path = render_episode(hand_trajectory(steps=12), tmp_path / f"demo{suffix}", robot_radius=0.2, every=3)
    assert path.is_file() and path.stat().st_size > 1000
    if suffix == ".png":
        assert imageio.imread(path).ndim == 3
    elif suffix == ".gif":
        assert len(imageio.mimread(path)) == len(frame_steps(12, 3))
    else:
        reader = imageio.get_reader(path)
        assert sum(1 for _ in reader) == len(frame_steps(12, 3))
        reader.close()


def test_render_rejects_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="gif"):
        render_episode(hand_trajectory(), tmp_path / "demo.avi", robot_radius=0.2)


def test_render_cli_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "orca.gif"
    assert (
        main(
            [
                "render",
                "--policy",
                "orca",
                "--scene",
                "circle:N=4,r=2",
                "--seed",
                "1",
                "--every",
                "5",
                "--set",
                "env.episode_seconds=1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert capsys.readouterr().out.strip() == str(out)
    frames = imageio.mimread(out)
    assert len(frames) == len(frame_steps(25, 5))  # 1 s at 25 Hz, nobody arrives that fast
    png = tmp_path / "orca.png"
    assert (
        main(
            [
                "render",
                "--policy",
                "orca",
                "--scene",
                "circle:N=4,r=2",
                "--seed",
                "1",
                "--set",
                "env.episode_seconds=1",
                "--out",
                str(png),
            ]
        )
        == 0
    )
    assert imageio.imread(png).shape[2] in (3, 4)


def test_plot_training_from_metrics_csv(tmp_path: Path) -> None:
    writer = CsvWriter(tmp_path / "metrics.csv")
    for step in range(0, 1000, 100):
        writer.write(
            step,
            {
                "charts/episode_return": -50 + step / 20,
                "charts/success_rate": step / 1000,
                "losses/critic": 1.0 / (1 + step),
                "alpha": 0.5,
                "time/robot_steps_per_s": 900.0,
            },
        )
    writer.close()
    assert plot_main([str(tmp_path)]) == 0
    assert imageio.imread(tmp_path / "training.png").shape[0] > 200
    assert plot_main([str(tmp_path / "missing")]) == 2
