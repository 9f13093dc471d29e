"""Checkpoints: learner state, counters, resolved config and replay snapshots.

Layout: ``RUN_DIR/checkpoints/ckpt-<updates>-<env_steps>/`` holding ``learner.pt`` (tensors and
plain containers only, loaded with ``torch.load(weights_only=True)``), ``workers.pt`` (each
rollout worker's random stream and episode in progress, the same kind of file), ``counters.json``
(counters and the driver's state), ``replay-<shard>.arrow`` and ``manifest.json`` (the size of
every file, the SHA-256 of ``learner.pt``, ``workers.pt`` and ``counters.json``). A checkpoint
is written into a temporary folder and renamed into place, then ``LATEST`` is rewritten
atomically, so a crash mid-write leaves the previous one usable. The manifest's ``sequence``
numbers checkpoints in write order (names sort by counters, which another run in the same
folder would not continue; copies keep the number, unlike file times). Clean-up keeps the
checkpoint just written and the newest intact one before it, so ``LATEST`` always names a
folder that exists (with ``keep_weights``, each checkpoint's ``learner.pt`` and ``counters.json``
also stay in ``RUN_DIR/kept/<name>/``, hard links where the file system allows). A write that a
crash interrupted leaves a hidden ``.ckpt-*.tmp`` (removed by ``recover_checkpoints``) and,
when it was replacing a checkpoint of the same name, possibly that one as ``.ckpt-*.old``: it
counts as a checkpoint and is put back.

``latest_checkpoint`` returns the newest intact checkpoint (normally ``LATEST``'s); when the newest
is missing or damaged it warns and returns the one written before it. A damaged file raises
:class:`CheckpointError` naming it; torch's own message (which suggests unpickling) is never shown.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from rvop_dist.config import UserError
from rvop_dist.io import atomic_write, atomic_write_text
from rvop_dist.train.tensor_tree import to_numpy, to_tensors

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
_HASHED = ("learner.pt", "workers.pt", "counters.json")  # replay snapshots carry their own column checksums
_warned: set[str] = set()


class CheckpointError(UserError):
    """A checkpoint is missing, damaged or does not fit the config; the message names the file."""


def save_checkpoint(
    run_dir: Path,
    *,
    learner_state: dict[str, Any],
    counters: dict[str, Any] | Callable[[], dict[str, Any]],
    workers: list[dict[str, Any]] | None = None,
    write_replay: Callable[[Path], None] | None = None,
    keep_weights: bool = False,
) -> Path:
    """Write a complete checkpoint; ``write_replay(folder)`` writes the shard snapshots there.
    ``counters``: a dict, or a function asked for it once the snapshots are written (they may
    change the count of lost rows). ``workers``: each rollout worker's ``state_dict()`` (numpy
    arrays and plain values). ``keep_weights``: also keep its learner state and counters in
    ``RUN_DIR/kept/`` for good."""
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".ckpt-{os.getpid()}.tmp"  # the name follows the counters, known at the end
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    atomic_write(tmp / "learner.pt", lambda p: torch.save(learner_state, p))
    if workers is not None:
        atomic_write(tmp / "workers.pt", lambda p: torch.save(to_tensors(workers), p))
    if write_replay is not None:
        write_replay(tmp)
    counters = counters() if callable(counters) else counters
    atomic_write_text(tmp / "counters.json", json.dumps(counters, indent=2))
    name = f"ckpt-{int(counters.get('updates', 0)):010d}-{int(counters.get('env_steps', 0)):010d}"
    sequence = max((_written(p)[0] for p in root.glob("ckpt-*") if p.is_dir()), default=0) + 1
    atomic_write_text(tmp / MANIFEST, json.dumps({"sequence": sequence, **_manifest(tmp)}, indent=2))
    final = root / name
    aside = root / f".{name}.old"
    if final.exists():  # same counters as an existing one (e.g. a resume stopped at once): replace it
        shutil.rmtree(aside, ignore_errors=True)
        final.rename(aside)
    tmp.rename(final)
    atomic_write_text(root / "LATEST", name)
    shutil.rmtree(aside, ignore_errors=True)
    if keep_weights:
        _keep_weights(final, Path(run_dir) / "kept")
    _clean_up(root, final)
    return final


def _keep_weights(checkpoint: Path, kept: Path) -> None:
    """Put ``checkpoint``'s learner state and counters in ``kept/<name>/``, a folder that
    ``load_checkpoint`` and ``tools/bench_learning.py --checkpoints`` read. Hard links cost no
    space (the checkpoint's own folder is deleted by clean-up later, the kept names stay); a
    file system without them gets copies. Built aside and renamed, like a checkpoint."""
    tmp = kept / f".{checkpoint.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in ("learner.pt", "counters.json"):
        try:
            os.link(checkpoint / name, tmp / name)
        except OSError:
            shutil.copy2(checkpoint / name, tmp / name)
    sequence = _written(checkpoint)[0]
    atomic_write_text(tmp / MANIFEST, json.dumps({"sequence": sequence, **_manifest(tmp)}, indent=2))
    final = kept / checkpoint.name
    shutil.rmtree(final, ignore_errors=True)  # the same counters again (a resume stopped at once)
    tmp.rename(final)


def rewrite_manifest(folder: Path) -> None:
    """Describe ``folder``'s files anew, keeping its write-order ``sequence``: for a checkpoint
    whose replay snapshot was deliberately replaced (a trimmed copy, ``experiments/keep_run.py``)."""
    sequence = _written(Path(folder))[0]
    atomic_write_text(
        Path(folder) / MANIFEST, json.dumps({"sequence": sequence, **_manifest(Path(folder))}, indent=2)
    )


def _manifest(folder: Path) -> dict[str, Any]:
    files = {}
    for path in sorted(
        p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".") and p.name != MANIFEST
    ):
        entry: dict[str, Any] = {"bytes": path.stat().st_size}
        if path.name in _HASHED:
            entry["sha256"] = sha256(path)
        files[path.name] = entry
    return {"files": files}


def sha256(path: Path) -> str:
    """A file's SHA-256, read in 1 MiB pieces (replay snapshots are large)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def _written(folder: Path) -> tuple[int, str]:
    """Write order: the manifest's sequence number (0 for checkpoints without one), then the name."""
    try:
        sequence = int(json.loads((folder / MANIFEST).read_text())["sequence"])
    except (OSError, ValueError, KeyError, TypeError):
        sequence = 0
    return sequence, folder.name


def _checkpoints(root: Path) -> list[Path]:
    """Checkpoint folders, newest written first: a ``.ckpt-*.old`` whose replacement never
    arrived counts (a crash between the two renames of ``save_checkpoint``), temporaries do not."""
    folders = [p for p in root.glob("ckpt-*") if p.is_dir()]
    folders += [p for p in root.glob(".ckpt-*.old") if p.is_dir() and not (root / p.name[1:-4]).exists()]
    return sorted(folders, key=_written, reverse=True)


def recover_checkpoints(run_dir: Path) -> None:
    """Tidy what a crash mid-write left (the caller holds the run folder's lock): put a surviving
    ``.ckpt-*.old`` back under its name, and remove unfinished ``.ckpt-*.tmp`` folders."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return
    for old in sorted(root.glob(".ckpt-*.old")):
        final = root / old.name[1:-4]
        if final.exists():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.rename(final)
            log.warning("checkpoint %s was left aside by an interrupted write; it is back as %s", old, final)
    for tmp in sorted(root.glob(".ckpt-*.tmp")):
        shutil.rmtree(tmp, ignore_errors=True)
        log.warning("removed %s, a checkpoint whose write was interrupted", tmp)


def _clean_up(root: Path, final: Path) -> None:
    """Keep ``final`` and the newest intact checkpoint written before it; delete older ones."""
    previous = [p for p in _checkpoints(root) if p != final]
    intact = next((p for p in previous if checkpoint_problem(p) is None), None)
    if intact is None:
        return
    for old in previous:
        if _written(old) < _written(intact):
            shutil.rmtree(old, ignore_errors=True)


def checkpoint_problem(folder: Path) -> str | None:
    """Why ``folder`` is not a usable checkpoint (one line naming the file), or None if it is.

    Checks presence, the manifest's sizes and hashes, and that counters.json is the JSON a
    checkpoint writes; it does not unpickle anything.
    """
    folder = Path(folder)
    if not (folder / "learner.pt").is_file():
        return f"{folder / 'learner.pt'} is missing"
    manifest_path = folder / MANIFEST
    if manifest_path.is_file():  # checkpoints written before manifests existed are checked on load
        try:
            files = json.loads(manifest_path.read_text())["files"]
        except (ValueError, KeyError, TypeError):
            return f"{manifest_path} is damaged (not the JSON a checkpoint writes)"
        for name, entry in files.items():
            path = folder / name
            if not path.is_file():
                return f"{path} is missing"
            size = path.stat().st_size
            if size != entry.get("bytes"):
                return (
                    f"{path} is damaged (truncated or grown: {size} bytes, written with {entry.get('bytes')})"
                )
            if "sha256" in entry and sha256(path) != entry["sha256"]:
                return f"{path} is damaged (its contents changed after it was written)"
    try:
        _read_counters(folder / "counters.json")
    except CheckpointError as err:
        return str(err)
    return None


def _warn_once(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        log.warning("%s", message)


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint to continue ``run_dir`` from; None if it has none.

    ``LATEST``'s folder when intact; otherwise, with a warning, the newest intact checkpoint written
    before it. Raises :class:`CheckpointError` if checkpoints exist but none is intact.
    """
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return None
    marker = root / "LATEST"
    marked = marker.read_text().strip() if marker.is_file() else None
    problems: list[str] = []
    for folder in _checkpoints(root):
        problem = checkpoint_problem(folder)
        if problem is None:
            if problems:
                _warn_once(f"{problems[0]}; continuing from the previous checkpoint {folder} instead")
            elif marked and not (root / marked).is_dir():
                _warn_once(f"{marker} names {marked}, which does not exist; using {folder} instead")
            return folder
        problems.append(problem)
    if problems:
        raise CheckpointError(
            f"no intact checkpoint in {root}: {problems[0]}"
            + (f" (and {len(problems) - 1} older ones are damaged too)" if len(problems) > 1 else "")
        )
    return None


def check_weights_fit_config(
    state: dict[str, Any], cfg: Any, where: str | Path, *, sizes: bool = True
) -> None:
    """The learner state's network (obs_dim, hidden sizes) is the one ``cfg`` describes
    (``cfg.env.obs.obs_dim``, ``cfg.sac.network_sizes``): a learner.pt from another run beside
    this config.yaml is an error naming both, before it is evaluated or exported. ``sizes``
    False: only the observation (``cfg`` is the defaults, which say nothing of the network)."""
    have = (int(state["obs_dim"]), tuple(int(h) for h in state["hidden_sizes"]))
    want = (cfg.env.obs.obs_dim, tuple(cfg.sac.network_sizes) if sizes else have[1])
    if have != want:
        raise CheckpointError(
            f"{where}: the weights take obs_dim {have[0]} with hidden sizes {list(have[1])}, the "
            f"config gives obs_dim {want[0]} (env.obs) and hidden sizes {list(want[1])} (sac): "
            "weights from another run, or --config not the run's training config"
        )


def load_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(learner_state, counters) of a checkpoint folder, or of a run directory's latest checkpoint.

    Never unpickles: ``weights_only=True``. A damaged file raises :class:`CheckpointError` naming it.
    """
    path = Path(path)
    if (path / "checkpoints").is_dir():  # a run directory was given
        found = latest_checkpoint(path)
        if found is None:
            raise CheckpointError(f"{path}: no checkpoint found under {path / 'checkpoints'}")
        path = found
    elif not (path / "learner.pt").is_file():
        raise CheckpointError(
            f"{path}: not a checkpoint folder (expected learner.pt inside) "
            "nor a run directory (expected checkpoints/ inside)"
        )
    else:
        problem = checkpoint_problem(path)
        if problem is not None:
            raise CheckpointError(problem)
    return _load_learner(path / "learner.pt"), _read_counters(path / "counters.json")


# What every reader of learner.pt uses (resume, eval, export); another program's torch file lacks them.
LEARNER_KEYS = ("format", "obs_dim", "act_dim", "hidden_sizes", "actor")


def _load_learner(file: Path) -> dict[str, Any]:
    state = _load_torch(file)
    if not isinstance(state, dict):
        raise CheckpointError(f"{file} is not a learner state (a {type(state).__name__}, not a dict)")
    missing = [key for key in LEARNER_KEYS if key not in state]
    if missing:
        raise CheckpointError(
            f"{file} is not an rvop-dist learner state: missing keys {', '.join(map(repr, missing))} "
            f"(it holds {', '.join(map(repr, list(state)[:6])) or 'nothing'})"
        )
    return state


def _load_torch(file: Path) -> Any:
    try:
        state = torch.load(file, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:  # torch's message suggests weights_only=False: never do that
        if "Unsupported global" in str(err):
            raise CheckpointError(
                f"{file} holds objects other than tensors and plain containers; it is not "
                "loaded, since unpickling it could run arbitrary code"
            ) from None
        raise CheckpointError(f"{file} is damaged or not a checkpoint (not a torch tensor archive)") from None
    except Exception as err:  # noqa: BLE001 - truncated zip, random bytes, ...: torch's errors vary by version
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        if "weights_only" in reason or "pickle" in reason.lower():
            reason = "not a torch tensor archive"
        raise CheckpointError(f"{file} is damaged or not a checkpoint ({reason})") from None
    return state


def _read_counters(file: Path) -> dict[str, Any]:
    try:
        counters = json.loads(file.read_text())
    except OSError as err:
        raise CheckpointError(f"{file}: cannot read ({err.strerror})") from None
    except ValueError as err:
        raise CheckpointError(f"{file} is damaged (not valid JSON: {err})") from None
    if not isinstance(counters, dict):
        raise CheckpointError(f"{file} is damaged (expected a JSON mapping of counters)")
    return counters


def load_workers(folder: Path) -> list[dict[str, Any]] | None:
    """The rollout workers' states of a checkpoint folder; None for checkpoints without them."""
    file = Path(folder) / "workers.pt"
    if not file.is_file():
        return None
    state = _load_torch(file)
    if not isinstance(state, list):
        raise CheckpointError(f"{file} is not a list of rollout worker states")
    return to_numpy(state)


def checkpoint_hash(path: Path) -> tuple[str, str, str]:
    """(resolved folder, SHA-256, the file hashed) of a checkpoint folder or a run directory's
    latest: its manifest.json, or without one (written before manifests, or lost) its learner.pt."""
    folder = path
    if (folder / "checkpoints").is_dir():
        found = latest_checkpoint(folder)
        if found is None:
            raise CheckpointError(f"{folder}: no checkpoint found under {folder / 'checkpoints'}")
        folder = found
    named = folder / MANIFEST if (folder / MANIFEST).is_file() else folder / "learner.pt"
    return str(folder.resolve()), hashlib.sha256(named.read_bytes()).hexdigest(), named.name


def audit_checkpoint(folder: Path) -> dict[str, Any]:
    """Whether a checkpoint's parts agree with its counters, as every checkpoint must, even on Ray
    and after faults: the learner's version equals the counted updates, and the replay snapshots
    hold the counted rows less those a restarted shard lost (``replay_rows_lost``)."""
    from rvop_dist.train.replay import SnapshotError, read_snapshot_meta  # replay is the heavy part

    state, counters = load_checkpoint(folder)
    try:
        snapshot_rows = sum(
            int(read_snapshot_meta(p)["inserted_total"]) for p in sorted(folder.glob("replay-*.arrow"))
        )
    except SnapshotError as err:
        raise CheckpointError(str(err)) from None
    row: dict[str, Any] = {
        "checkpoint": folder.name,
        "learner_version": int(state["version"]),
        "updates": int(counters["updates"]),
        "snapshot_rows": snapshot_rows,
        "robot_transitions": int(counters["robot_transitions"]),
        "replay_rows_lost": int(counters.get("replay_rows_lost", 0)),
        "env_steps": int(counters["env_steps"]),
        "wall_seconds": float(counters["wall_seconds"]),
    }
    problems = []
    if row["learner_version"] != row["updates"]:
        problems.append(f"learner version {row['learner_version']} != {row['updates']} counted updates")
    if row["snapshot_rows"] != row["robot_transitions"] - row["replay_rows_lost"]:
        problems.append(
            f"snapshots hold {row['snapshot_rows']} rows, counted {row['robot_transitions']} "
            f"less {row['replay_rows_lost']} lost"
        )
    return row | {"consistent": not problems, "problem": "; ".join(problems)}
