"""No large file in the tree, so that a clone stays small. Large artefacts (replay snapshots, kept
runs, start points) are remade by a command (experiments/README.md) and never committed. The
pre-commit hook ``check-added-large-files`` (.pre-commit-config.yaml) refuses them at commit time;
this test catches one that came in another way."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_KB = 5120  # 5 MB, the hook's limit
NOT_THE_TREE = {".git", ".venv", "runs", "rvop_dist.egg-info"}


def tracked_files() -> list[Path]:
    """``git ls-files``; in a copy without git, every file outside .git, .venv and runs/."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return [
            p for p in ROOT.rglob("*") if p.is_file() and not NOT_THE_TREE & set(p.relative_to(ROOT).parts)
        ]
    return [ROOT / name for name in out.decode().split("\0") if name]


def test_no_tracked_file_is_over_5_mb():
    files = tracked_files()
    assert len(files) > 100
    large = {
        str(p.relative_to(ROOT)): p.stat().st_size
        for p in files
        if p.is_file() and p.stat().st_size > MAX_KB * 1024
    }
    assert not large, f"over 5 MB (remake it by a command, do not commit it): {large}"


def test_the_commit_hook_has_the_same_limit():
    text = (ROOT / ".pre-commit-config.yaml").read_text()
    assert "id: check-added-large-files" in text and f"-size +{MAX_KB}k" in text
