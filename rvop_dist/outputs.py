"""Where eval, render and scene show may write: never into a run or model folder, and a picture
only to a path with its own extension, replaced atomically.

Kept free of torch and of the config (``train/run_dir.py`` and ``scenes/draw.py`` import it), so
the markers of a run are listed here; its errors are ``OutputPathError``, a user error.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from rvop_dist.io import OutputPathError, atomic_write, check_output_folder

# ``train.run_dir.RUN_FILES`` (a test keeps them the same) and a checkpoint folder's own files.
RUN_FILES = ("config.yaml", "metrics.csv", "checkpoints", "tb")
CHECKPOINT_FILES = ("learner.pt", "manifest.json", "counters.json")
EVAL_FILES = ("partial.jsonl", "results.json", "results.md")  # eval writes config.yaml beside these


def _holds_run(folder: Path) -> bool:
    """A training run or a model (or one of its checkpoints). An evaluation's own folder holds a
    config.yaml too, beside its results: that is not a run."""
    if any((folder / name).exists() for name in (*RUN_FILES[1:], *CHECKPOINT_FILES)):
        return True
    return (folder / "config.yaml").exists() and not any((folder / name).exists() for name in EVAL_FILES)


def refuse_run_folder(folder: Path, what: str) -> None:
    """OutputPathError if ``folder`` or one of its two parents (``RUN/eval``, ``RUN/checkpoints/ckpt-X``)
    holds a run: eval's config.yaml once replaced a run's, so that it could not be resumed."""
    folder = Path(folder).absolute()
    for candidate in (folder, *list(folder.parents)[:2]):
        if candidate.is_dir() and _holds_run(candidate):
            raise OutputPathError(
                f"{what}: {candidate} holds a run or a model (config.yaml, checkpoints, metrics.csv); "
                "write results elsewhere"
            )


def check_picture_path(path: Path, suffixes: tuple[str, ...], what: str = "--out") -> None:
    """The path must end in one of ``suffixes`` (nothing is appended: ``img/s`` once replaced
    ``img/s.png``), be writable, and lie outside any run folder."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        names = f"{', '.join(suffixes[:-1])} or {suffixes[-1]}" if len(suffixes) > 1 else suffixes[0]
        raise OutputPathError(f"{what} {path}: use a {names} file name")
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a folder, expected a file name")
    check_output_folder(path.parent, f"{what} {path}:")  # an existing picture there is replaced
    refuse_run_folder(path.parent, f"{what} {path}")


def write_picture(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` into a temporary file with ``path``'s extension (writers pick the format
    by it), then move it onto ``path`` atomically: a failed write leaves no corrupt picture."""
    path = Path(path)

    def with_suffix(tmp: Path) -> None:
        named = tmp.with_name(tmp.name + path.suffix)
        try:
            write(named)
            os.replace(named, tmp)
        finally:
            named.unlink(missing_ok=True)

    atomic_write(path, with_suffix)
