"""The run folder: refuse to mix two runs, and check a resume completely before writing anything.

``launch`` into a folder that already holds a run refuses, naming ``--resume`` and a fresh
``--set run.run_dir=...``; nothing of the old run changes. ``--resume`` first checks the whole
plan: the saved config merged with the new ``--set``s has been validated by ``load_config``; here
the checkpoint to continue from must load and fit that config (network sizes, observation size,
replay capacity per shard), and missing replay snapshots are reported loudly. Only then is the
folder created and ``config.yaml`` written, so a failed ``--resume`` leaves the run as it was.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from rvop_dist.config import Config, UserError, dump_config
from rvop_dist.io import check_output_folder
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint
from rvop_dist.train.replay import read_snapshot_meta

log = logging.getLogger(__name__)

RUN_FILES = ("config.yaml", "metrics.csv", "checkpoints", "tb")  # any of these: the folder holds a run
ACTION_DIM = 2  # (v, omega) per robot


class RunDirError(UserError):
    """The run folder does not fit the launch: a run is already there, or there is none to resume."""


@dataclass(frozen=True)
class RunPlan:
    run_dir: Path
    resume: bool
    checkpoint: Path | None  # what a resume continues from; None: a fresh start


def holds_run(run_dir: Path) -> bool:
    return any((Path(run_dir) / name).exists() for name in RUN_FILES)


def check_run_dir(cfg: Config, *, resume: bool) -> RunPlan:
    """Everything about the run folder that can fail, checked without writing a file."""
    run_dir = Path(cfg.run.run_dir)
    check_output_folder(run_dir, "run.run_dir")
    if not resume:
        if holds_run(run_dir):
            raise RunDirError(
                f"{run_dir} already holds a run: continue it with --resume {run_dir}, or start a new one "
                f"in a fresh folder with --set run.run_dir={run_dir}-2"
            )
        return RunPlan(run_dir, False, None)
    if not (run_dir / "config.yaml").is_file():
        raise RunDirError(
            f"--resume {run_dir}: no run there (no config.yaml); start one with "
            f"launch --set run.run_dir={run_dir}"
        )
    folder = latest_checkpoint(run_dir)  # warns when it falls back past a damaged one
    if folder is None:
        log.warning("--resume: %s has no checkpoint yet; the run starts again from step 0", run_dir)
        return RunPlan(run_dir, True, None)
    state, counters = load_checkpoint(folder)
    if not isinstance(counters.get("counters"), dict):
        raise RunDirError(f"--resume: {folder / 'counters.json'} has no 'counters' mapping to continue from")
    _check_learner_fits(state, cfg, folder)
    _check_snapshots(cfg, folder)
    return RunPlan(run_dir, True, folder)


def start_run_dir(cfg: Config, *, resume: bool) -> RunPlan:
    """``check_run_dir``, then create the folder and write the resolved ``config.yaml``."""
    plan = check_run_dir(cfg, resume=resume)
    plan.run_dir.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, plan.run_dir / "config.yaml")
    return plan


def _check_learner_fits(state: dict, cfg: Config, folder: Path) -> None:
    saved = (state.get("obs_dim"), state.get("act_dim"), list(state.get("hidden_sizes") or []))
    wanted = (cfg.env.obs.obs_dim, ACTION_DIM, list(cfg.sac.network_sizes))
    if saved != wanted:
        raise RunDirError(
            f"--resume: {folder / 'learner.pt'} holds networks for (obs_dim, act_dim, hidden sizes) {saved}, "
            f"the config asks for {wanted}; drop the --set that changed sac.preset/sac.hidden_sizes/env.obs"
        )


def _check_snapshots(cfg: Config, folder: Path) -> None:
    """Snapshots that fit this replay config; a missing one is a loud warning (its shard starts empty)."""
    if not cfg.replay.snapshot:
        return
    capacity = cfg.replay.capacity // cfg.replay.num_shards
    missing = []
    for j in range(cfg.replay.num_shards):
        path = folder / f"replay-{j}.arrow"
        if not path.is_file():
            missing.append(path.name)
            continue
        meta = read_snapshot_meta(path)
        saved = (meta.get("capacity"), meta.get("obs_dim"), meta.get("act_dim"))
        if saved != (capacity, cfg.env.obs.obs_dim, ACTION_DIM):
            raise RunDirError(
                f"--resume: {path} holds a replay buffer of (capacity, obs_dim, act_dim) {saved}, the config "
                f"asks for {(capacity, cfg.env.obs.obs_dim, ACTION_DIM)} per shard; resume with the run's "
                "replay.capacity and replay.num_shards"
            )
    if missing:
        log.warning(
            "--resume: %s has no replay snapshot %s although replay.snapshot is true: %s continue(s) with an "
            "EMPTY replay buffer (the learner keeps its weights, but trains on new transitions only)",
            folder,
            ", ".join(missing),
            "those shards" if len(missing) > 1 else "that shard",
        )
