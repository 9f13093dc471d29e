"""Training curves of a run: ``python tools/plot_training.py RUN_DIR [--out PNG]``.

Reads ``RUN_DIR/metrics.csv`` (long format ``step,wall_time,name,value``, written by the
driver's CsvWriter; see ``rvop_dist.train.sinks.read_metrics_csv``) and draws one panel per group:
episode return, success/arrival, collisions, held-out evaluation rounds (``train.idle_eval_scenes``),
the SAC losses, the temperature alpha and the throughput, against environment steps. Missing
series leave their panel empty with a note, so a short or CPU-only run still gives a picture.
Writes ``RUN_DIR/training.png`` by default.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvop_dist.io import atomic_write  # noqa: E402
from rvop_dist.train.sinks import read_metrics_csv  # noqa: E402

# panel title -> (series names, y label)
PANELS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("episode return", ("charts/episode_return",), "return"),
    ("success", ("charts/success_rate", "charts/arrival_rate"), "rate"),
    ("collisions", ("charts/collision_rate",), "rate"),
    # train.idle_eval_scenes: one point per round, evaluation protocol, held-out layouts
    ("held-out evaluation", ("eval/robot_success", "eval/robot_collision_rate"), "rate"),
    ("critic loss", ("losses/critic",), "loss"),
    ("actor / alpha loss", ("losses/actor", "losses/alpha"), "loss"),
    ("temperature", ("alpha",), "alpha"),
    ("throughput", ("time/robot_steps_per_s", "time/worker_robot_steps_per_s"), "robot steps / s"),
    ("updates", ("time/updates_per_s",), "updates / s"),
    ("curriculum", ("curriculum/phase",), "phase"),
)


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` points (same length; the first points average less)."""
    if window <= 1 or len(values) < 2:
        return values
    cumsum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(0, idx - window)
    return (cumsum[idx] - cumsum[lo]) / (idx - lo)


def plot_training(run_dir: Path, out: Path | None = None, *, window: int = 5) -> Path:
    """Draw the panels for ``run_dir`` and return the PNG path."""
    csv_path = Path(run_dir) / "metrics.csv"
    if not csv_path.is_file():
        raise FileNotFoundError(f"{csv_path}: no metrics.csv in the run directory")
    series = read_metrics_csv(csv_path)
    cols = 4
    rows = -(-len(PANELS) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.0 * rows), constrained_layout=True)
    for ax, (title, names, ylabel) in zip(axes.flat, PANELS, strict=False):  # spare axes hidden below
        drawn = False
        for name in names:
            points = series.get(name)
            if not points:
                continue
            steps, values = np.array(points, dtype=float).T
            order = np.argsort(steps, kind="stable")
            steps, values = steps[order], values[order]
            finite = np.isfinite(values)
            (line,) = ax.plot(steps[finite], smooth(values[finite], window), label=name)
            ax.plot(steps[finite], values[finite], color=line.get_color(), alpha=0.25, linewidth=0.8)
            drawn = True
        if drawn:
            ax.legend(fontsize=6)
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes, color="grey")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("env steps", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, linewidth=0.3, alpha=0.5)
    for ax in list(axes.flat)[len(PANELS) :]:
        ax.set_visible(False)
    fig.suptitle(str(run_dir), fontsize=9)
    out = Path(out) if out is not None else Path(run_dir) / "training.png"
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="PNG path (default RUN_DIR/training.png)")
    parser.add_argument("--window", type=int, default=5, help="moving-average window in logged points")
    args = parser.parse_args(argv)
    try:
        print(plot_training(args.run_dir, args.out, window=args.window))
    except FileNotFoundError as err:
        print(f"plot_training: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
