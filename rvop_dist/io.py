"""Atomic file writes: a temporary file in the same folder, fsync, then rename.

A crash or a stop mid-write leaves the previous good copy in place.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)`` (its return value is ignored) and move the result onto ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the mode open() would
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_output_folder(path: Path, what: str) -> None:
    """Fail now, not after the work, if ``path`` cannot be a folder: it or a parent is a file.

    ``what`` names the option in the message (e.g. ``"--out"``). Raises ``OutputPathError``.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path}: is a file, not a folder")
    _check_parents(path, what)


def check_output_file(path: Path, what: str) -> None:
    """Fail now if ``path`` cannot be written as a file: it is a folder, or a parent is a file."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a folder, expected a file name")
    _check_parents(path, what)


def _check_parents(path: Path, what: str) -> None:
    """The nearest existing folder on the way to ``path`` must be a writable folder."""
    for existing in (Path(path).absolute(), *Path(path).absolute().parents):
        if existing.exists():
            if not existing.is_dir():
                raise OutputPathError(
                    f"{what} {path}: {existing} is a file, so nothing can be written below it"
                )
            if not os.access(existing, os.W_OK | os.X_OK):
                raise OutputPathError(f"{what} {path}: {existing} is not writable")
            return


class OutputPathError(ValueError):
    """An output path cannot be written (a file where a folder is needed, or the reverse)."""
