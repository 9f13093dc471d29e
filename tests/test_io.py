"""Atomic writes: the previous copy survives a failed write; new files get the usual mode."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from rvop_dist.io import atomic_write, atomic_write_text


def test_a_failed_write_keeps_the_previous_copy_and_leaves_no_temp_file(tmp_path: Path) -> None:
    path = tmp_path / "results.json"
    atomic_write_text(path, "good")

    def crash(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic_write(path, crash)
    assert path.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_written_files_get_the_mode_open_would_give(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        (tmp_path / "b.txt").write_text("x")
    finally:
        os.umask(mask)
    assert (
        stat.S_IMODE((tmp_path / "a.txt").stat().st_mode)
        == stat.S_IMODE((tmp_path / "b.txt").stat().st_mode)
        == 0o644
    )
