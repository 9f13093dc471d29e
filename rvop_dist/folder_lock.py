"""One writer per folder: a lock file holding the process id and host of the writer. A second
writer is refused naming the holder; the lock of a process that is gone (same host) is taken
over with a warning. ``launch`` locks its run folder (``run.lock``), ``eval`` its ``--out``
(``eval.lock``)."""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from pathlib import Path

from rvop_dist.config import UserError

log = logging.getLogger(__name__)


class FolderInUseError(UserError):
    """Another live process writes into the folder."""


def _host() -> str:
    return socket.gethostname()


def _read(path: Path) -> dict | None:
    """The lock's holder; None: no lock; {}: unreadable (being written, or damaged)."""
    try:
        holder = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}


def lock_holder(path: Path) -> str | None:
    """Who holds the lock file ``path``, if a live process does ("process 123 on host h since ...")."""
    holder = _read(path)
    if holder is None:
        return None
    if not holder:  # being written this instant, or damaged: no way to tell whose, so it counts
        return f"a process whose {path.name} cannot be read (being written, or damaged)"
    pid, host = holder.get("pid"), holder.get("host")
    who = f"process {pid} on {host} since {holder.get('since', '?')}"
    if host != _host() or not isinstance(pid, int):
        return who  # another machine sharing the folder: no way to tell, so it counts as live
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:  # alive, another user's
        return who
    return who


def refuse_if_locked(path: Path, why: str) -> None:
    """``why``: what one writer at a time means here, for the message."""
    who = lock_holder(path)
    if who is not None:
        raise FolderInUseError(
            f"{path.parent} is in use by {who}: {why}; wait for it to end or stop it "
            f"(if that process is gone, delete {path})"
        )


def take_lock(path: Path, why: str) -> None:
    """Create the lock file ``path`` for this process (atomically: O_EXCL), or refuse."""
    me = json.dumps({"pid": os.getpid(), "host": _host(), "since": time.strftime("%Y-%m-%d %H:%M:%S")})
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            refuse_if_locked(path, why)
            stale = _read(path) or {}
            log.warning(
                "%s: taking over the lock of process %s on %s, which is gone",
                path.parent,
                stale.get("pid"),
                stale.get("host"),
            )
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(me)
        return
    raise FolderInUseError(f"{path.parent}: could not take {path} (another process keeps taking it)")


def release_lock(path: Path) -> None:
    """Remove the lock file ``path`` if this process holds it."""
    holder = _read(path)
    if holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == _host():
        path.unlink(missing_ok=True)
