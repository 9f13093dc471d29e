"""A new run that starts from a trained one (``rvop-dist launch --init-from MODEL``): fine-tuning.

The new run takes the source's learner state (actor, critics and their targets, the three Adam
optimisers, the temperature, the running observation statistics) and, with ``replay``, its replay
snapshots. It takes nothing else: its counters, rollout workers, scenes, curriculum and schedule
start from zero under its own config. The source is only read, never written. What was taken is
recorded in ``RUN_DIR/init.json`` and logged.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from rvop_dist.config import Config
from rvop_dist.io import atomic_write_text
from rvop_dist.train.checkpoint import (
    CheckpointError,
    check_weights_fit_config,
    checkpoint_hash,
    latest_checkpoint,
    load_checkpoint,
)

log = logging.getLogger(__name__)

INIT_RECORD = "init.json"
TAKEN = ("actor", "critics and targets", "optimisers", "temperature", "observation statistics")


def source_folder(source: Path) -> Path:
    """The checkpoint folder of ``source``: a run or model directory (its latest checkpoint) or a
    checkpoint folder itself."""
    source = Path(source)
    if (source / "checkpoints").is_dir():
        folder = latest_checkpoint(source)
        if folder is None:
            raise CheckpointError(f"--init-from {source}: no checkpoint under {source / 'checkpoints'}")
        return folder
    if (source / "learner.pt").is_file():
        return source
    raise CheckpointError(
        f"--init-from {source}: not a run, model or checkpoint folder (no checkpoints/ and no learner.pt)"
    )


def check_source(cfg: Config, source: Path) -> Path:
    """The source's checkpoint folder, once its network fits ``cfg`` (obs_dim, hidden sizes):
    ``launch`` checks before a run folder is made."""
    folder = source_folder(source)
    state, _ = load_checkpoint(folder)
    check_weights_fit_config(state, cfg, folder)
    return folder


def fresh_learner_state(state: dict[str, Any]) -> dict[str, Any]:
    """The source's learner state as the start of a new run: its counters at zero (the new run's
    updates count from 0, and a checkpoint's learner version must equal them), no held sampler rows,
    the learning-rate schedule where the new run stands."""
    loop = {k: v for k, v in state.get("loop", {}).items() if k not in ("sampler", "new_streams")}
    loop["progress"] = None
    return {**state, "version": 0, "nonfinite_skipped": 0, "nonfinite_in_a_row": 0, "loop": loop}


def init_learner(
    cfg: Config, parts: Any, source: Path, run_dir: Path, *, replay: bool = False
) -> dict[str, Any]:
    """Load the source's learner (and with ``replay`` its shards' snapshots) into this run's
    components before its first step; returns the record written to ``RUN_DIR/init.json``."""
    folder = source_folder(source)
    state, counters = load_checkpoint(folder)
    check_weights_fit_config(state, cfg, folder)  # obs_dim and hidden sizes, before anything loads
    parts.learner.load_state_dict(fresh_learner_state(state)).result()
    taken = list(TAKEN)
    if replay:
        snapshots = sorted(folder.glob("replay-*.arrow"))
        if len(snapshots) != len(parts.shards):
            raise CheckpointError(
                f"--init-replay: {folder} holds {len(snapshots)} replay snapshot(s), this run has "
                f"{len(parts.shards)} shard(s) (replay.num_shards x resources.learners)"
            )
        for j, shard in enumerate(parts.shards):
            shard.load_snapshot(str(folder / f"replay-{j}.arrow")).result()
        taken.append(f"replay ({len(snapshots)} snapshot(s))")
    _, sha, hashed = checkpoint_hash(folder)
    record = {
        "source": str(source),
        "checkpoint": str(folder),
        "sha256": sha,
        "hashed": hashed,
        "source_counters": {k: counters.get(k) for k in ("env_steps", "updates")},
        "took": taken,
        "not_taken": [
            "counters",
            "rollout workers",
            "scenes and curriculum",
            *([] if replay else ["replay"]),
        ],
    }
    atomic_write_text(Path(run_dir) / INIT_RECORD, json.dumps(record, indent=1) + "\n")
    log.info(
        "initialised from %s (%s updates there): took %s; counters, workers and scenes start afresh",
        folder,
        counters.get("updates"),
        ", ".join(taken),
    )
    return record
