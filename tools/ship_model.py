"""Ship a trained checkpoint as a small, self-contained model folder (``models/<name>/``).

    python tools/ship_model.py runs/ship --out models/rvop-sac-cpu            # the run's latest
    python tools/ship_model.py runs/ship/checkpoints/ckpt-0000900000-0001200000 --out models/rvop-sac-cpu

The folder is laid out like a run directory, so everything that takes ``--checkpoint RUN_DIR``
(``rvop-dist eval``, ``render``, ``export``) takes it as is:

* ``config.yaml``: the run's resolved config (what the checkpoint was trained with);
* ``checkpoints/ckpt-*/``: ``learner.pt``, ``counters.json`` and a fresh ``manifest.json``,
  written with ``save_checkpoint`` (atomically), without the replay snapshot (tens of MB) and
  the rollout workers' and driver's state (a shipped model evaluates and exports; a run cannot
  ``--resume`` from it);
* ``metrics.csv``: the run's curves for the panels of ``tools/plot_training.py``, the held-out
  rounds (``eval/``) and the ``time/`` counters (the full file holds every loss; this keeps what a
  reader plots);
* ``training.png``: those curves.

The training log (``TRAINING.md``) is written by hand, segment by segment; this tool leaves it alone.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from plot_training import PANELS, plot_training  # noqa: E402

from rvop_dist.eval.policies import run_config_path  # noqa: E402
from rvop_dist.io import atomic_write  # noqa: E402
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint  # noqa: E402
from rvop_dist.train.sinks import read_metric_rows, write_metric_rows  # noqa: E402

KEPT_PREFIXES = ("time/", "curriculum/", "eval/")  # eval/: the held-out rounds, per scene too
KEPT_NAMES = {name for _, names, _ in PANELS for name in names}


def checkpoint_folder(path: Path) -> tuple[Path, Path]:
    """(checkpoint folder, run directory) for a run directory or one of its checkpoint folders."""
    config = run_config_path(path)
    if config is None:
        raise SystemExit(
            f"{path}: no run config.yaml (expected a run directory or RUN_DIR/checkpoints/ckpt-*)"
        )
    if (path / "learner.pt").is_file():
        return path, config.parent
    folder = latest_checkpoint(path)
    if folder is None:
        raise SystemExit(f"{path}: no checkpoint under {path / 'checkpoints'}")
    return folder, path


def compact_metrics(source: Path, target: Path) -> int:
    """Copy the rows of the plotted series and the counters; returns the number of rows kept."""
    kept = 0

    def write(tmp: Path) -> None:
        nonlocal kept
        rows = read_metric_rows(source)
        kept = write_metric_rows(
            tmp, (r for r in rows if r.name in KEPT_NAMES or r.name.startswith(KEPT_PREFIXES))
        )

    atomic_write(target, write)
    return kept


def ship(source: Path, out: Path) -> Path:
    folder, run_dir = checkpoint_folder(source)
    state, counters = load_checkpoint(folder)  # checks the manifest; never unpickles
    if out.exists() and (out / "checkpoints").is_dir():
        shutil.rmtree(out / "checkpoints")  # replace the shipped checkpoint, keep TRAINING.md
    out.mkdir(parents=True, exist_ok=True)
    shipped = save_checkpoint(out, learner_state=state, counters=counters)
    atomic_write(out / "config.yaml", lambda tmp: shutil.copyfile(run_dir / "config.yaml", tmp))
    if (run_dir / "metrics.csv").is_file():
        rows = compact_metrics(run_dir / "metrics.csv", out / "metrics.csv")
        plot_training(out, out / "training.png")
        print(f"{out / 'metrics.csv'}: {rows} rows; {out / 'training.png'}")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"shipped {folder} as {shipped} ({size / 1e6:.1f} MB in {out})")
    return shipped


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "source", type=Path, help="run directory (its latest checkpoint) or a checkpoint folder"
    )
    parser.add_argument("--out", type=Path, required=True, help="model folder, e.g. models/rvop-sac-cpu")
    args = parser.parse_args(argv)
    ship(args.source, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
