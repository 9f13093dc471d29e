"""The sections of where and how a run executes: its rollout workers (``rollout``), what the
learner and the actors reserve (``resources``), and its folder, seed, checkpoints and logs
(``run``)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from rvop_dist.config.fields import FieldError, Section, setting


@dataclass(frozen=True, slots=True)
class RolloutConfig(Section):
    """Rollout workers: how many, and how much each collects per call."""

    num_workers: int = setting(0, "Ray rollout actors; 0: local single-process mode (launch --local)", ge=0)
    steps_per_chunk: int = setting(50, "control steps per collect() call, per env of the worker", ge=1)
    envs_per_worker: int = setting(
        1,
        "scenes each rollout worker steps in lockstep, with one batched policy forward per round "
        "(a chunk is then steps_per_chunk x envs_per_worker env steps)",
        ge=1,
    )
    max_chunks_in_flight: int = setting(2, "collect() calls queued per worker in distributed mode", ge=1)


_DEVICE = re.compile(r"cpu|cuda(:\d+)?")


@dataclass(frozen=True, slots=True)
class ResourcesConfig(Section):
    """Where the learner runs and what every actor reserves on the cluster."""

    learner_device: str = setting("cpu", "cpu, cuda or cuda:N (a GPU learner)")
    learner_resources: dict[str, float] = setting(
        factory=dict,
        help="extra Ray resources of the learner (a learner group shares them), e.g. {learner: 1}",
        gt=0,
    )
    torch_threads: int = setting(1, "torch threads of the learner", ge=1)
    learners: int = setting(
        1,
        "Ray: learner processes that take each gradient step together (torch.distributed, one "
        "all-reduce per update), each on sac.batch_size / learners rows from its own replay shards",
        ge=1,
        le=64,
    )
    placement_timeout_s: float = setting(60.0, "longest wait for cluster resources (s)", gt=0)
    placement_wait: bool = setting(
        False,
        "too few CPUs/GPUs: false fails at once; true waits up to "
        "placement_timeout_s (asking the autoscaler for nodes)",
    )
    rollout_cpus: float = setting(
        1.0, "CPUs reserved per rollout actor (placement and capacity checks)", gt=0
    )
    replay_cpus: float = setting(0.0, "CPUs per replay shard; 0: shards share the learner bundle", ge=0)
    replay_in_learner: bool = setting(
        False,
        "Ray: the replay shards live in the learner's process (no shard actors, no sample round "
        "trips); they are lost with the learner, which resumes from its checkpoint",
    )

    def _check(self) -> None:
        if not _DEVICE.fullmatch(self.learner_device):
            raise FieldError(self, "learner_device", f"{self.learner_device!r} is not cpu, cuda or cuda:N")
        if self.replay_in_learner and self.replay_cpus > 0:
            raise FieldError(
                self,
                "replay_cpus",
                f"{self.replay_cpus} CPUs per shard, but replay_in_learner shards run in the "
                "learner's bundle: set replay_cpus to 0",
            )


@dataclass(frozen=True, slots=True)
class RunConfig(Section):
    """The run folder, seeding, checkpoints and logging."""

    # 32-bit, as every seed (scenes/validation.py SEED_LIMIT)
    seed: int = setting(0, "seeds networks, replay sampling and every worker's scenes", ge=0, lt=2**32)
    run_dir: str = setting("runs/default", "run folder: config.yaml, metrics.csv, tb/, checkpoints/")
    checkpoint_minutes: float = setting(10.0, "wall-clock minutes between checkpoints", gt=0)
    keep_weights: bool = setting(
        False,
        "also keep every checkpoint's learner state and counters (~2 MB each, no replay) in "
        "RUN_DIR/kept/, which clean-up never deletes: a learning curve evaluated after the run",
    )
    log_every_seconds: float = setting(10.0, "seconds between metric rows; 0: after every chunk", ge=0)
    progress: bool = setting(True, "show a progress bar")

    def _check(self) -> None:
        if not self.run_dir:
            raise FieldError(self, "run_dir", "must name a folder")
