"""Audit checkpoint consistency on a real run: at every checkpoint, the learner's version against
the counted updates, and the replay snapshots' rows against the counted rows.

On Ray the order of events is asynchronous, so a run is not bit-identical to another; what a
checkpoint must still be is consistent: the driver drains the work in flight before it writes
one (``train/driver.py``). This runs ``launch`` (Ray with ``--workers N``, or ``--local``) for
``--seconds`` with a checkpoint every ``--every`` seconds and checks each one as it is written;
``--kill-worker`` kills rollout actor 0 once half-way (it restarts on a new random stream).

    .venv/bin/python experiments/audit_checkpoints.py --workers 2 --seconds 120 --out runs/audit.json
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvop_dist.config import load_config  # noqa: E402
from rvop_dist.io import atomic_write_text  # noqa: E402
from rvop_dist.train import driver  # noqa: E402
from rvop_dist.train.checkpoint import load_checkpoint  # noqa: E402
from rvop_dist.train.replay import read_snapshot_meta  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workers", type=int, default=2, help="Ray rollout actors (0: local mode)")
    parser.add_argument("--shards", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=120.0, help="training time, then a stop")
    parser.add_argument("--every", type=float, default=10.0, help="seconds between checkpoints")
    parser.add_argument("--config", action="append", default=[str(ROOT / "configs" / "debug.yaml")])
    parser.add_argument("--kill-worker", action="store_true", help="kill rollout actor 0 once, half-way")
    parser.add_argument("--run-dir", default="runs/audit-checkpoints")
    parser.add_argument("--out", type=Path, default=None, help="JSON of the audit")
    args = parser.parse_args()

    cfg = load_config(
        [Path(p) for p in args.config],
        [
            f"run.run_dir={args.run_dir}",
            f"rollout.num_workers={args.workers}",
            f"replay.num_shards={args.shards}",
            "train.total_env_steps=100000000",
            f"run.checkpoint_minutes={args.every / 60}",
            "run.log_every_seconds=5",
        ],
    )
    rows: list[dict] = []

    def audit(path: Path) -> None:
        """Called by the driver with each checkpoint folder once it is written."""
        state, counters = load_checkpoint(path)
        snapshot_rows = sum(
            read_snapshot_meta(path / f"replay-{j}.arrow")["inserted_total"] for j in range(args.shards)
        )
        row = {
            "checkpoint": path.name,
            "learner_version": int(state["version"]),
            "counted_updates": int(counters["updates"]),
            "snapshot_rows": int(snapshot_rows),
            "counted_rows": int(counters["robot_transitions"]),
            "worker_restarts": int(counters["driver"]["worker_restarts"]),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)

    stop = threading.Event()
    if args.workers > 0:
        from rvop_dist.distributed.ray_backend import RayBackend

        class Recording(RayBackend):
            """Keeps the rollout handles, so the clock can kill actor 0."""

            workers: list = []

            def rollout_worker(self, *a, **k):  # type: ignore[no-untyped-def]
                handle = super().rollout_worker(*a, **k)
                self.workers.append(handle)
                return handle

        backend: Any = Recording(cfg.resources, num_workers=args.workers, num_shards=args.shards)
    else:
        from rvop_dist.train.backend import LocalBackend

        backend = LocalBackend()
    started = time.monotonic()

    def clock() -> None:
        killed = False
        while not stop.wait(1.0):
            elapsed = time.monotonic() - started
            if args.kill_worker and not killed and elapsed > args.seconds / 2 and args.workers > 0:
                backend.kill(backend.workers[0].actor)
                killed = True
                print("killed rollout actor 0", flush=True)
            if elapsed > args.seconds:
                stop.set()

    threading.Thread(target=clock, daemon=True).start()
    try:
        driver.run(cfg, backend, stop=stop, on_checkpoint=audit)
    finally:
        backend.shutdown()
    exact = sum(
        r["learner_version"] == r["counted_updates"] and r["snapshot_rows"] == r["counted_rows"] for r in rows
    )
    print(
        f"{exact} of {len(rows)} checkpoints consistent "
        "(learner version == counted updates, snapshot rows == counted rows)"
    )
    if args.out:
        atomic_write_text(
            args.out, json.dumps({"args": vars(args) | {"out": str(args.out)}, "checkpoints": rows}, indent=2)
        )
    return 0 if exact == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
