"""The sections of what is learned and how fast: SAC (``sac``), the replay buffer (``replay``),
and the training budget, update schedule and curriculum (``train``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from rvop_dist.config.fields import FieldError, Section, setting

MAX_LAYERS = 16  # hidden layers of sac.hidden_sizes (the paper's network has 4)


@dataclass(frozen=True, slots=True)
class SACConfig(Section):
    """Soft Actor-Critic (docs/reference.md#network-and-sac), standard temperature loss on log alpha."""

    preset: Literal["cpu", "paper", "custom"] = setting(
        "cpu", "network sizes: cpu = 2 x 128, paper = 4 x 1024, custom = sac.hidden_sizes"
    )
    hidden_sizes: tuple[int, ...] = setting(
        (), f"hidden layer widths, only read for preset custom (at most {MAX_LAYERS} layers)", ge=1, le=4096
    )
    gamma: float = setting(0.99, "discount factor", ge=0, lt=1)
    tau: float = setting(
        0.005,
        "Polyak step of the target critics (the original's polyak 0.995 = 1 - tau, "
        "docs/reference.md#sac-update)",
        gt=0,
        le=1,
    )
    lr: float = setting(5e-4, "Adam learning rate of actor and critics", gt=0)
    alpha_lr: float = setting(5e-4, "Adam learning rate of the temperature", gt=0)
    initial_alpha: float = setting(1.0, "initial temperature alpha", gt=0)
    target_entropy: float | None = setting(None, "entropy target; null: -|A| = -2")
    batch_size: int = setting(256, "transitions per gradient step", ge=1)
    grad_clip: float | None = setting(
        None, "clip actor and critic gradients to this global L2 norm; null: off", gt=0
    )
    lr_schedule: Literal["constant", "linear"] = setting("constant", "learning-rate schedule")
    lr_final_fraction: float = setting(
        0.01, "the linear schedule ends at lr x this at train.total_env_steps", ge=0, le=1
    )
    max_nonfinite_in_a_row: int = setting(
        10, "stop the run after this many non-finite updates in a row", ge=1
    )
    critic_layer_norm: bool = setting(
        False, "LayerNorm between each Linear and ReLU of both critics (as in RLPD, DroQ)"
    )
    obs_norm: Literal["none", "running"] = setting(
        "none",
        "observation scaling: running = per-dimension mean/std of trained-on observations, "
        "kept in checkpoints and in the actor weights",
    )
    goal_features: bool = setting(
        False, "append the goal unit vector and tanh(goal distance) to the networks' input"
    )
    reward_scale: float = setting(1.0, "rewards are multiplied by this in the critic target", gt=0)
    policy_delay: int = setting(
        1, "update the actor and alpha on every k-th critic update (TD3's delay); 1: every update", ge=1
    )

    @property
    def network_sizes(self) -> tuple[int, ...]:
        return {"cpu": (128, 128), "paper": (1024,) * 4}.get(self.preset, self.hidden_sizes)

    def _check(self) -> None:
        if self.preset == "custom" and not self.hidden_sizes:
            raise FieldError(self, "hidden_sizes", "must be set when sac.preset is 'custom'")
        if len(self.hidden_sizes) > MAX_LAYERS:  # bounded before a network is built
            raise FieldError(self, "hidden_sizes", f"{len(self.hidden_sizes)} layers; at most {MAX_LAYERS}")


@dataclass(frozen=True, slots=True)
class ReplayConfig(Section):
    """Replay buffer shards and their snapshots. The shards' samples-per-insert rate limiter takes
    its ratio from the training schedule (sac.batch_size x train.updates_per_transition)."""

    capacity: int = setting(1_000_000, "transitions, summed over shards", ge=1)
    num_shards: int = setting(
        1, "replay shards of each learner (each one Ray actor in distributed mode)", ge=1
    )
    snapshot: bool = setting(True, "write an Arrow snapshot of every shard with every checkpoint")

    def _check(self) -> None:
        if self.capacity < self.num_shards:
            raise FieldError(
                self,
                "capacity",
                f"{self.capacity} is fewer than one row per shard (replay.num_shards = {self.num_shards})",
            )


@dataclass(frozen=True, slots=True)
class CurriculumPhase(Section):
    """Until ``until_env_steps`` (after warm-up), draw scenes with these probabilities."""

    until_env_steps: int = setting(help="this phase ends at this many env steps after warm-up", ge=0)
    scenes: dict[str, float] = setting(help="scene name -> relative probability", ge=0)

    def _check(self) -> None:
        if not self.scenes or sum(self.scenes.values()) <= 0:
            raise FieldError(self, "scenes", "needs at least one scene with a probability > 0")


@dataclass(frozen=True, slots=True)
class TrainConfig(Section):
    """The training budget and schedule: warm-up, update-to-data ratio, curriculum."""

    total_env_steps: int = setting(200_000, "control steps of one scene, summed over workers", ge=1)
    max_training_hours: float | None = setting(
        None,
        "also stop, with a final checkpoint, once the training loop has run this long (hours, summed "
        "over resumed segments: `time/wall_seconds`), so a budget holds across stops; null: by "
        "total_env_steps only",
        gt=0,
    )
    warmup_env_steps: int = setting(3_000, "uniform random actions before this many env steps", ge=0)
    update_after_env_steps: int = setting(600, "no gradient steps before this many env steps", ge=0)
    updates_per_transition: float = setting(0.25, "gradient steps per stored robot-transition (UTD)", ge=0)
    n_step: int = setting(
        1, "n-step returns: rewards summed over this many steps per stored row (cut at goal/time-out)", ge=1
    )
    curriculum: tuple[CurriculumPhase, ...] = setting((), "phases in order; empty: always env.scene")
    curriculum_gate: float = setting(
        0.0,
        "also leave a phase early once the mean robot success of its last curriculum_gate_episodes "
        "episodes reaches this; 0: by env steps only",
        ge=0,
        le=1,
    )
    curriculum_gate_episodes: int = setting(50, "episodes of the phase the gate averages over", ge=1)
    idle_eval_scenes: str = setting(
        "",
        "Ray: scenes the rollout workers evaluate while the update schedule holds them back "
        "(deterministic actor, evaluation protocol, held-out layouts), as `eval --scenes` takes "
        "them, e.g. training; empty: off",
    )
    idle_eval_layouts: int = setting(
        10, "held-out layouts per idle-evaluation scene; a round runs each of them once", ge=1
    )
    idle_eval_local: bool = setting(
        False,
        "local mode: run idle evaluation too, in the learner's process (it has no idle core, so "
        "this slows training; for stepping through it under pdb)",
    )

    def _check(self) -> None:
        ends = [p.until_env_steps for p in self.curriculum]
        if ends != sorted(ends):
            raise FieldError(self, "curriculum", f"phases must be in increasing until_env_steps, got {ends}")
