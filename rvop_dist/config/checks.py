"""The checks that look outside one setting: the replay holds a batch, a learner group splits the
batch and the shards evenly, every scene the config names exists and yields a valid layout, and
a local CUDA learner has a CUDA device. They run at
load time so that a bad setting fails before a run folder, a checkpoint or a result is written."""

from __future__ import annotations

from rvop_dist.config.errors import ConfigError
from rvop_dist.config.learning_sections import TrainConfig
from rvop_dist.config.tree import Config


def check_replay_holds_a_batch(cfg: Config) -> None:
    """Each replay shard (replay.capacity over every shard of the run) holds at least one batch:
    below that, the learner samples the same few rows again and again."""
    shards = cfg.total_shards
    per_shard = cfg.replay.capacity // shards
    if per_shard < cfg.sac.batch_size:
        raise ConfigError(
            f"replay.capacity: {cfg.replay.capacity} rows over {shards} shard(s) is "
            f"{per_shard} per shard, below sac.batch_size {cfg.sac.batch_size}; expected at least "
            f"{cfg.sac.batch_size * shards}"
        )


def check_learner_group(cfg: Config) -> None:
    """``resources.learners`` N > 1: every learner samples sac.batch_size / N rows from its own
    replay.num_shards shard actors, and the group needs Ray (one process each)."""
    n = cfg.resources.learners
    if n == 1:
        return
    if cfg.rollout.num_workers == 0:
        raise ConfigError(
            f"resources.learners: {n} learners need Ray, one process each; local mode runs one "
            "(launch with --workers N, or set resources.learners to 1)"
        )
    if cfg.resources.replay_in_learner:
        raise ConfigError(
            f"resources.learners: {n}, but resources.replay_in_learner hosts the shards in one "
            "learner; a group samples shard actors (set replay_in_learner to false)"
        )
    rows = cfg.sac.batch_size
    if rows % cfg.total_shards:  # each learner's share, batch / N, splits over its own shards
        raise ConfigError(
            f"sac.batch_size: {rows} rows do not split evenly between {n} learners with "
            f"{cfg.replay.num_shards} shard(s) each; expected a multiple of {cfg.total_shards}"
        )


def check_local_device(cfg: Config) -> None:
    """A CUDA learner in local mode runs in this process: this machine needs CUDA. (On Ray the
    placement check finds a GPU node instead.)"""
    device = cfg.resources.learner_device
    if device == "cpu" or cfg.rollout.num_workers > 0:
        return
    import torch

    if not torch.cuda.is_available():
        raise ConfigError(
            f"resources.learner_device: {device!r}, but torch finds no CUDA device on this "
            "machine (use cpu, or a Ray cluster with a GPU node)"
        )
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        raise ConfigError(
            f"resources.learner_device: {device!r}, but this machine has "
            f"{torch.cuda.device_count()} CUDA device(s)"
        )


def idle_eval_scenes(train: TrainConfig) -> list[str]:
    """The scene names of ``train.idle_eval_scenes`` (groups resolved), [] when it is off."""
    from rvop_dist.scenes.registry import resolve_scenes

    if not train.idle_eval_scenes.strip():
        return []
    try:
        return resolve_scenes(train.idle_eval_scenes)
    except ValueError as err:
        raise ConfigError(f"train.idle_eval_scenes: {err}") from None


def check_scenes(cfg: Config) -> None:
    """Every scene the run will draw exists and yields a valid layout (so a typo fails now)."""
    from rvop_dist.scenes.generators import make_layout

    named = [("env.scene", cfg.env.scene)]
    named += [
        (f"train.curriculum[{i}].scenes", s) for i, p in enumerate(cfg.train.curriculum) for s in p.scenes
    ]
    named += [("train.idle_eval_scenes", s) for s in idle_eval_scenes(cfg.train)]
    for key, scene in named:
        try:
            make_layout(scene, 0, gate_ratio=cfg.env.gate_ratio, robot_radius=cfg.env.robot.radius)
        except ValueError as err:  # SceneError is a ValueError too
            raise ConfigError(f"{key}: {err}") from None
