"""Keep a run's latest checkpoint, replay included, as a compact copy, and put it back.

A session's ``runs/`` did not outlive the session, so the runs that later sessions continued (the
shared start points of L4, the 4 h retrain) were committed as kept copies and restored from them.
Such copies no longer enter the tree (no file over 5 MB does); the ones used are in the history
(experiments/README.md), and this restores them.

    python experiments/keep_run.py runs/l4_start/seed1 --out runs/l4-start-kept/seed1 --replay-rows 200000
    python experiments/keep_run.py --restore models/l4-start/seed1 runs/l4_start/seed1

The kept copy is a run folder (``config.yaml``, ``scene_files.json``, ``metrics.csv``, one
checkpoint with ``learner.pt``, ``workers.pt`` and ``counters.json`` byte for byte, and the
run's ``kept/`` learner states when ``run.keep_weights`` wrote them) whose replay
snapshots are rewritten zstd-compressed, trimmed to their newest ``--replay-rows`` rows when given
(a full 1 M-row replay of 164-wide observations is 1.3 GB), and cut into parts of at most
``--part-mb``. ``KEPT.json`` records the source, what was trimmed
and each part's SHA-256. ``--restore`` joins the parts, checks them and the checkpoint's manifest,
and writes a run folder that ``rvop-dist launch --resume`` (or ``run_dir.fork_run``) continues.
A trimmed replay is not the run's replay: the counters, sampling stream and limiter state carry
over, the oldest rows do not. Compare only runs that continue the same kept copy.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from pathlib import Path

from rvop_dist.io import atomic_write, atomic_write_text
from rvop_dist.train.checkpoint import checkpoint_problem, latest_checkpoint, rewrite_manifest, sha256
from rvop_dist.train.replay import ReplayBuffer, read_snapshot_meta

RUN_FILES = ("config.yaml", "scene_files.json", "metrics.csv")
CHECKPOINT_FILES = ("learner.pt", "workers.pt", "counters.json")
RECORD = "KEPT.json"
REPO = Path(__file__).resolve().parents[1]


def _shown(path: Path) -> str:
    """``path`` as the record shows it: relative to the repository when inside it, so that the
    committed hint works in any checkout (an absolute /work/... path names one machine's)."""
    resolved = path.resolve()
    return str(resolved.relative_to(REPO)) if resolved.is_relative_to(REPO) else str(resolved)


def split(path: Path, part_bytes: int) -> list[Path]:
    """Cut ``path`` into ``path.part-000``, ... of at most ``part_bytes`` each; removes ``path``."""
    parts = []
    with open(path, "rb") as fh:
        while chunk := fh.read(part_bytes):
            part = path.with_name(f"{path.name}.part-{len(parts):03d}")
            atomic_write(part, lambda tmp, data=chunk: tmp.write_bytes(data))
            parts.append(part)
    path.unlink()
    return parts


def keep(run_dir: Path, out: Path, replay_rows: int | None, part_mb: float) -> dict:
    folder = latest_checkpoint(run_dir)
    if folder is None:
        raise SystemExit(f"{run_dir}: no checkpoint to keep")
    if out.exists():
        raise SystemExit(f"--out {out} exists: keep into a fresh folder (or delete it)")
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    target = tmp / "checkpoints" / folder.name
    target.mkdir(parents=True)
    for name in RUN_FILES:
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, tmp / name)
    for name in (*CHECKPOINT_FILES, "manifest.json"):
        if (folder / name).is_file():
            shutil.copy2(folder / name, target / name)
    replays = []
    for snapshot in sorted(folder.glob("replay-*.arrow")):
        meta = read_snapshot_meta(snapshot)
        buffer = ReplayBuffer(meta["capacity"], meta["obs_dim"], meta["act_dim"])
        extra = buffer.load_snapshot(snapshot)  # the shard's limiter state: kept as it was
        rows = len(buffer)
        if replay_rows is not None:
            buffer.keep_newest(replay_rows)
        kept = target / snapshot.name
        buffer.save_snapshot(kept, extra=extra, compression="zstd")
        replays.append(
            {"file": snapshot.name, "rows": rows, "kept_rows": len(buffer), "bytes": kept.stat().st_size}
        )
        del buffer
    rewrite_manifest(target)  # the copied manifest's sequence, describing the kept snapshots
    for entry in replays:
        pieces = split(target / entry["file"], int(part_mb * 2**20))
        entry["parts"] = {p.name: sha256(p) for p in pieces}
    atomic_write_text(tmp / "checkpoints" / "LATEST", folder.name)
    if (run_dir / "kept").is_dir():  # run.keep_weights: every checkpoint's learner state, ~2 MB each
        shutil.copytree(run_dir / "kept", tmp / "kept", ignore=shutil.ignore_patterns(".*"))
    record = {
        "source": _shown(run_dir),
        "checkpoint": folder.name,
        "kept_weights": sorted(p.name for p in (tmp / "kept").glob("ckpt-*")),
        "replay": replays,
        "trimmed": replay_rows is not None and any(e["kept_rows"] < e["rows"] for e in replays),
        "restore": f"python experiments/keep_run.py --restore {_shown(out)} RUN_DIR",
    }
    atomic_write_text(tmp / RECORD, json.dumps(record, indent=1))
    tmp.rename(out)
    return record


def restore(kept: Path, run_dir: Path) -> Path:
    record_path = kept / RECORD
    if not record_path.is_file():
        raise SystemExit(f"{kept}: no {RECORD} (not a folder written by experiments/keep_run.py)")
    if run_dir.exists():
        raise SystemExit(f"{run_dir} exists: restore into a fresh folder")
    record = json.loads(record_path.read_text())
    tmp = run_dir.with_name(f".{run_dir.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(kept, tmp, ignore=shutil.ignore_patterns("*.part-*", RECORD))
    target = tmp / "checkpoints" / record["checkpoint"]
    for entry in record["replay"]:
        with open(target / entry["file"], "wb") as joined:
            for name, digest in entry["parts"].items():
                part = kept / "checkpoints" / record["checkpoint"] / name
                data = part.read_bytes() if part.is_file() else b""
                if hashlib.sha256(data).hexdigest() != digest:
                    shutil.rmtree(tmp)
                    raise SystemExit(
                        f"{part} is missing or damaged (its SHA-256 is not the one in {record_path})"
                    )
                joined.write(data)
    problem = checkpoint_problem(target)
    if problem is not None:
        shutil.rmtree(tmp)
        raise SystemExit(f"restored checkpoint is not intact: {problem}")
    tmp.rename(run_dir)
    return run_dir / "checkpoints" / record["checkpoint"]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, nargs="?", help="the run to keep (its latest checkpoint)")
    p.add_argument("--out", type=Path, help="the kept copy's folder (new)")
    p.add_argument(
        "--replay-rows", type=int, default=None, help="keep only the newest N replay rows per shard"
    )
    p.add_argument("--part-mb", type=float, default=40.0, help="largest file of the kept copy, MiB")
    p.add_argument("--restore", nargs=2, type=Path, metavar=("KEPT", "RUN_DIR"), help="put a kept copy back")
    args = p.parse_args(argv)
    if args.restore:
        folder = restore(*args.restore)
        print(f"restored {folder}", flush=True)
        return
    if args.run_dir is None or args.out is None:
        p.error("give RUN_DIR and --out (or --restore KEPT RUN_DIR)")
    if args.replay_rows is not None and args.replay_rows < 0:
        p.error(f"--replay-rows must be >= 0, got {args.replay_rows}")
    record = keep(args.run_dir, args.out, args.replay_rows, args.part_mb)
    for entry in record["replay"]:
        print(
            f"{entry['file']}: {entry['kept_rows']} of {entry['rows']} rows, "
            f"{entry['bytes'] / 2**20:.1f} MiB zstd in {len(entry['parts'])} part(s)",
            flush=True,
        )
    print(f"kept {record['checkpoint']} in {args.out}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
