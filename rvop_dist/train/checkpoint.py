"""Checkpoints: learner state, counters, resolved config and replay snapshots.

Layout: ``RUN_DIR/checkpoints/ckpt-<updates>/`` holding ``learner.pt`` (tensors and plain
containers only, loaded with ``torch.load(weights_only=True)``), ``counters.json`` and
``replay-<shard>.arrow``. A checkpoint is written into a temporary folder and renamed into place,
then ``LATEST`` is rewritten atomically, so a crash mid-write leaves the previous one usable.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Callable

import torch

from rvop_dist.io import atomic_write, atomic_write_text

KEEP = 2


def save_checkpoint(
    run_dir: Path,
    *,
    learner_state: dict[str, Any],
    counters: dict[str, Any],
    write_replay: Callable[[Path], None] | None = None,
) -> Path:
    """Write a complete checkpoint; ``write_replay(folder)`` writes the shard snapshots there."""
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    name = f"ckpt-{int(counters.get('updates', 0)):010d}-{int(counters.get('env_steps', 0)):010d}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    atomic_write(tmp / "learner.pt", lambda p: torch.save(learner_state, p))
    atomic_write_text(tmp / "counters.json", json.dumps(counters, indent=2))
    if write_replay is not None:
        write_replay(tmp)
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    atomic_write_text(root / "LATEST", name)
    for old in sorted(p for p in root.glob("ckpt-*") if p.is_dir())[:-KEEP]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(run_dir: Path) -> Path | None:
    root = Path(run_dir) / "checkpoints"
    marker = root / "LATEST"
    if marker.is_file():
        path = root / marker.read_text().strip()
        if (path / "learner.pt").is_file():
            return path
    candidates = sorted(p for p in root.glob("ckpt-*") if (p / "learner.pt").is_file()) if root.is_dir() else []
    return candidates[-1] if candidates else None


def load_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(learner_state, counters). Never unpickles: weights_only=True."""
    path = Path(path)
    if (path / "checkpoints").is_dir():  # a run directory was given
        found = latest_checkpoint(path)
        if found is None:
            raise FileNotFoundError(f"{path}: no checkpoint found under {path / 'checkpoints'}")
        path = found
    if not (path / "learner.pt").is_file():
        raise FileNotFoundError(f"{path}: not a checkpoint folder (expected learner.pt inside)")
    state = torch.load(path / "learner.pt", map_location="cpu", weights_only=True)
    counters = json.loads((path / "counters.json").read_text())
    return state, counters
