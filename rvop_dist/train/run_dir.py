"""The run folder: refuse to mix two runs, and check a resume completely before writing anything.

``launch`` into a folder that already holds a run refuses, naming ``--resume`` and a fresh
``--set run.run_dir=...``; nothing of the old run changes. ``--resume`` first checks the whole
plan: the saved config merged with the new ``--set``s has been validated by ``load_config``; here
the checkpoint to continue from must load and fit that config (network sizes, observation size,
replay capacity per shard), and missing replay snapshots are reported loudly. Only then is the
folder created and ``config.yaml`` written, so a failed ``--resume`` leaves the run as it was.

One writer per run folder: ``run.lock`` holds the process id and host of the run training there.
A second ``launch`` or ``--resume`` on a live run is refused naming the holder; the lock of a
process that is gone (on this host) is taken over with a warning. Scene files the run trains on
are hashed at launch (``scene_files.json``); a resume against a changed file is refused unless
asked for (``accept_changed_scenes``). A finished run is not resumed without a larger
``train.total_env_steps``, and a replay buffer larger than this machine's memory is refused
before anything is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from rvop_dist.config import Config, UserError, dump_config, idle_eval_scenes, load_config
from rvop_dist.folder_lock import refuse_if_locked, release_lock, take_lock
from rvop_dist.io import atomic_write_text, check_output_folder
from rvop_dist.train.checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    recover_checkpoints,
    rewrite_manifest,
)
from rvop_dist.train.memory import network_bytes, replay_bytes, replay_row_bytes
from rvop_dist.train.replay import read_snapshot_meta
from rvop_dist.train.schedule import updates_due

log = logging.getLogger(__name__)

RUN_FILES = ("config.yaml", "metrics.csv", "checkpoints", "tb")  # any of these: the folder holds a run
ACTION_DIM = 2  # (v, omega) per robot
LOCK = "run.lock"
ONE_RUN = "one run at a time trains in a folder"
SCENE_HASHES = "scene_files.json"


class RunDirError(UserError):
    """The run folder does not fit the launch: a run is already there, or there is none to resume."""


@dataclass(frozen=True)
class RunPlan:
    run_dir: Path
    resume: bool
    checkpoint: Path | None  # what a resume continues from; None: a fresh start

    def release(self) -> None:
        """Give up the run folder's lock (if this process holds it)."""
        release_lock(self.run_dir / LOCK)


def holds_run(run_dir: Path) -> bool:
    return any((Path(run_dir) / name).exists() for name in RUN_FILES)


# what a resumed run writes into: found read-only only at the final checkpoint, the segment is lost
WRITTEN_FOLDERS, WRITTEN_FILES = ("checkpoints", "kept", "tb"), ("metrics.csv", "config.yaml")


def _check_writable(run_dir: Path) -> None:
    for name in WRITTEN_FOLDERS:
        path = run_dir / name
        if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
            raise RunDirError(
                f"--resume {run_dir}: {path} is not writable (the run writes there); fix its permissions"
            )
    for name in WRITTEN_FILES:
        path = run_dir / name
        if path.exists() and not os.access(path, os.W_OK):
            raise RunDirError(
                f"--resume {run_dir}: {path} is not writable (the run writes it); fix its permissions"
            )


def check_run_dir(cfg: Config, *, resume: bool, accept_changed_scenes: bool = False) -> RunPlan:
    """Everything about the run folder that can fail, checked without writing a file."""
    run_dir = Path(cfg.run.run_dir)
    check_output_folder(run_dir, "run.run_dir")
    _check_memory(cfg)
    refuse_if_locked(run_dir / LOCK, ONE_RUN)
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
    _check_writable(run_dir)
    folder = latest_checkpoint(run_dir)  # warns when it falls back past a damaged one
    if folder is None:
        log.warning("--resume: %s has no checkpoint yet; the run starts again from step 0", run_dir)
        return RunPlan(run_dir, True, None)
    state, counters = load_checkpoint(folder)
    if not isinstance(counters.get("counters"), dict):
        raise RunDirError(f"--resume: {folder / 'counters.json'} has no 'counters' mapping to continue from")
    hours = cfg.train.max_training_hours
    trained_s = float(counters["counters"].get("wall_seconds", 0.0))
    if hours is not None and trained_s >= hours * 3600:
        raise RunDirError(
            f"--resume {run_dir}: the run is finished ({trained_s / 3600:.2f} h of training, "
            f"train.max_training_hours is {hours:g}); to train on, resume with a larger budget, e.g. "
            f"--set train.max_training_hours={2 * hours:g}"
        )
    if _finished(cfg, counters["counters"]):
        done = int(counters["counters"]["env_steps"])
        raise RunDirError(
            f"--resume {run_dir}: the run is finished ({done} env steps, train.total_env_steps is "
            f"{cfg.train.total_env_steps}); to train on, resume with a larger budget, e.g. "
            f"--set train.total_env_steps={2 * done}"
        )
    _check_learner_fits(state, cfg, folder)
    _check_learner_structure(state, cfg, folder, run_dir)
    _check_snapshots(cfg, folder)
    if not accept_changed_scenes:
        _check_scene_files(cfg, run_dir)
    return RunPlan(run_dir, True, folder)


def _finished(cfg: Config, counters: dict) -> bool:
    """Every env step collected and every update the schedule owes for them done."""
    c = {k: counters.get(k, 0) for k in ("env_steps", "robot_transitions", "updates")}
    owed = updates_due(
        cfg.train,
        env_steps=int(c["env_steps"]),
        transitions=int(c["robot_transitions"]),
        updates_done=int(c["updates"]),
        origin=tuple(counters.get("schedule_origin", (0, 0))),
    )
    return int(c["env_steps"]) >= cfg.train.total_env_steps and owed <= 0


def start_run_dir(cfg: Config, *, resume: bool, accept_changed_scenes: bool = False) -> RunPlan:
    """``check_run_dir``, then take the folder's lock, tidy an interrupted checkpoint write (on a
    resume), and write the resolved ``config.yaml`` and the scene files' hashes. The caller
    releases the lock (``RunPlan.release``)."""
    plan = check_run_dir(cfg, resume=resume, accept_changed_scenes=accept_changed_scenes)
    if plan.checkpoint is not None:
        _check_exact_resume(plan.checkpoint)
    plan.run_dir.mkdir(parents=True, exist_ok=True)
    take_lock(plan.run_dir / LOCK, ONE_RUN)
    try:
        if resume:
            recover_checkpoints(plan.run_dir)
        dump_config(cfg, plan.run_dir / "config.yaml")
        atomic_write_text(plan.run_dir / SCENE_HASHES, json.dumps(scene_file_hashes(cfg), indent=2))
    except BaseException:
        plan.release()
        raise
    return plan


# --------------------------------------------------------------------------- what a resume must fit


def scene_file_hashes(cfg: Config) -> dict[str, str]:
    """SHA-256 of every scene file the run draws from (env.scene, the curriculum, idle evaluation)."""
    names = [
        cfg.env.scene,
        *(s for p in cfg.train.curriculum for s in p.scenes),
        *idle_eval_scenes(cfg.train),
    ]
    files = sorted({n for n in names if n.endswith((".yaml", ".yml")) and Path(n).is_file()})
    return {name: hashlib.sha256(Path(name).read_bytes()).hexdigest() for name in files}


def _check_scene_files(cfg: Config, run_dir: Path) -> None:
    path = run_dir / SCENE_HASHES
    if not path.is_file():  # runs from before the hashes were kept
        return
    try:
        saved = json.loads(path.read_text())
    except ValueError:
        raise RunDirError(f"--resume: {path} is damaged (not the JSON a launch writes)") from None
    now = scene_file_hashes(cfg)
    changed = sorted(name for name, digest in saved.items() if now.get(name) != digest)
    if changed:
        raise RunDirError(
            f"--resume {run_dir}: scene file {changed[0]} changed since the run was launched "
            f"({len(changed)} changed); restore it, or resume with --accept-changed-scenes to train on "
            "the new version"
        )


def _check_exact_resume(folder: Path) -> None:
    """A run continues only from a checkpoint that a run wrote: with the rollout workers' state
    (``workers.pt``) and the driver's (``counters.json``), so that it goes on exactly as if never
    stopped. A shipped model's checkpoint (``tools/ship_model.py``), and one from before exact
    resume, hold only the learner and the counters: they evaluate and export, but are refused here,
    before anything is written."""
    missing = [] if (folder / "workers.pt").is_file() else ["workers.pt"]
    counters = json.loads((folder / "counters.json").read_text())  # load_checkpoint has read it once
    if not isinstance(counters.get("driver"), dict):
        missing.append("driver state in counters.json")
    if missing:
        raise RunDirError(
            f"--resume: {folder} holds no {' and no '.join(missing)}: a checkpoint from before exact "
            "resume or a shipped model, which evaluates and exports but cannot be continued; start a "
            "new run instead"
        )


def _check_memory(cfg: Config) -> None:
    """Refuse a replay buffer and networks that cannot fit in this machine's memory, before
    anything is built (``memory.py``: the estimate, checked against what is allocated)."""
    row, replay = replay_row_bytes(cfg), replay_bytes(cfg)
    networks = network_bytes(cfg) * cfg.resources.learners
    try:
        have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return
    if replay + networks > have:
        raise RunDirError(
            f"replay.capacity {cfg.replay.capacity} at env.obs.max_entities {cfg.env.obs.max_entities}: "
            f"the replay buffer needs {replay / 2**30:.1f} GiB ({row} bytes a row) and the networks "
            f"{networks / 2**30:.1f} GiB, this machine has {have / 2**30:.1f} GiB; lower "
            "replay.capacity (or env.obs.max_entities, sac.hidden_sizes)"
        )


def _check_learner_fits(state: dict, cfg: Config, folder: Path) -> None:
    saved = (state.get("obs_dim"), state.get("act_dim"), list(state.get("hidden_sizes") or []))
    wanted = (cfg.env.obs.obs_dim, ACTION_DIM, list(cfg.sac.network_sizes))
    if saved != wanted:
        raise RunDirError(
            f"--resume: {folder / 'learner.pt'} holds networks for (obs_dim, act_dim, hidden sizes) {saved}, "
            f"the config asks for {wanted}; resume with the run's own sac.preset, sac.hidden_sizes and "
            "env.obs settings (drop the --set or --config that changed them)"
        )


def _check_learner_structure(state: dict, cfg: Config, folder: Path, run_dir: Path) -> None:
    """The saved weights are the ones the config's networks have, name for name and shape for
    shape: a setting that changes a network's layers (``sac.critic_layer_norm``,
    ``sac.goal_features``) would otherwise fail deep in ``load_state_dict`` with a traceback."""
    from rvop_dist.sac.learner import SACLearner  # torch: only once a resume gets this far

    built = SACLearner(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=ACTION_DIM, seed=0).state_dict()
    for net in ("actor", "critic"):
        saved = {k: tuple(v.shape) for k, v in dict(state.get(net) or {}).items()}
        wanted = {k: tuple(v.shape) for k, v in built[net].items()}
        if saved == wanted:
            continue
        differ = sorted(set(saved) ^ set(wanted)) or sorted(k for k in saved if saved[k] != wanted[k])
        changed = _changed_sac_settings(cfg, run_dir)
        raise RunDirError(
            f"--resume: {folder / 'learner.pt'}: its {net} has another structure than the config "
            f"builds ({len(differ)} weights differ, e.g. {differ[0]}); resume with the run's own "
            + (f"settings: {', '.join(changed)} changed" if changed else "sac settings")
        )


def _changed_sac_settings(cfg: Config, run_dir: Path) -> list[str]:
    """The sac.* settings the resume changes against the run's saved config.yaml."""
    try:
        saved = load_config([run_dir / "config.yaml"], []).sac
    except UserError:
        return []
    return [
        f"sac.{f.name} ({getattr(saved, f.name)!r} -> {getattr(cfg.sac, f.name)!r})"
        for f in dataclasses.fields(cfg.sac)
        if getattr(saved, f.name) != getattr(cfg.sac, f.name)
    ]


def _check_snapshots(cfg: Config, folder: Path) -> None:
    """Snapshots that fit this replay config; a missing one is a loud warning (its shard starts empty)."""
    if not cfg.replay.snapshot:
        return
    capacity = cfg.replay.capacity // cfg.total_shards
    missing = []
    for j in range(cfg.total_shards):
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
                "replay.capacity, replay.num_shards and resources.learners"
            )
    if missing:
        log.warning(
            "--resume: %s has no replay snapshot %s although replay.snapshot is true: %s continue(s) with an "
            "EMPTY replay buffer (the learner keeps its weights, but trains on new transitions only)",
            folder,
            ", ".join(missing),
            "those shards" if len(missing) > 1 else "that shard",
        )


# --------------------------------------------------------------------------- a new run from another's state


FORK = "fork.json"  # what a forked run came from, and whether it asked for new random streams


def fork_run(source: Path, run_dir: Path, *, new_streams: int | None = None, replay: bool = True) -> Path:
    """Start a new run folder ``run_dir`` from ``source``'s latest checkpoint: its ``config.yaml``,
    scene hashes, ``metrics.csv`` and that one checkpoint (learner, counters, workers, replay
    snapshots), so that ``launch --resume RUN_DIR`` (with any ``--config``/``--set`` on top)
    continues from exactly that state, counters included, while ``source`` stays as it was. Many
    runs (the arms of a comparison) can share one start this way. Returns the copied checkpoint.

    ``new_streams`` (an integer): the first resume from the copied checkpoint replaces every random
    stream it restores (the rollout workers', the learner's policy noise, each replay shard's
    sampling) with streams drawn from that integer, so forks of one start with different
    integers are independent repeats of the same experiment (seeds of an arm without a start point
    each). Later checkpoints of the fork hold its own streams: resuming from them continues
    exactly, as any resume does. Recorded in ``fork.json``.

    ``replay=False`` leaves the replay snapshots behind: the fork refills its buffer from empty, so
    a run that changes the reward learns only from rows rewarded its own way (the learner, its
    critic included, is still the source's)."""
    import shutil

    source, run_dir = Path(source), Path(run_dir)
    if holds_run(run_dir):
        raise RunDirError(f"{run_dir} already holds a run: fork into a fresh folder")
    if not (source / "config.yaml").is_file():
        raise RunDirError(f"{source}: no run there (no config.yaml) to fork from")
    folder = latest_checkpoint(source)
    if folder is None:
        raise RunDirError(f"{source}: no checkpoint to fork from")
    target = run_dir / "checkpoints" / folder.name
    shutil.copytree(folder, target, ignore=None if replay else shutil.ignore_patterns("replay-*.arrow"))
    if not replay:
        rewrite_manifest(target)  # the copy holds fewer files than the manifest it came with listed
    for name in ("config.yaml", SCENE_HASHES, "metrics.csv"):
        if (source / name).is_file():
            shutil.copy2(source / name, run_dir / name)
    record = {"source": str(source), "checkpoint": folder.name, "new_streams": new_streams, "replay": replay}
    atomic_write_text(run_dir / FORK, json.dumps(record, indent=1))
    atomic_write_text(run_dir / "checkpoints" / "LATEST", folder.name)
    return target


def fork_new_streams(run_dir: Path, checkpoint: Path) -> int | None:
    """The ``new_streams`` integer to apply when resuming ``run_dir`` from ``checkpoint``: set only
    for a fork asking for new streams, resuming from the checkpoint it was forked from."""
    try:
        record = json.loads((Path(run_dir) / FORK).read_text())
    except FileNotFoundError:
        return None
    if record.get("new_streams") is None or record.get("checkpoint") != Path(checkpoint).name:
        return None
    return int(record["new_streams"])
