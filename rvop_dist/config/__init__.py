"""One typed configuration tree.

Defaults live only here, in frozen dataclasses. Every field carries its help text and, where
one applies, its valid range (``setting(default, help, ge=..., gt=...)``); ``rvop-dist config
show`` prints the resolved tree with both. YAML files (``configs/*.yaml``) and ``--set a.b=c``
overrides are merged on top and then loaded strictly: an unknown key raises ``ConfigError``
naming the key and suggesting the closest valid one, a value out of range or not finite raises
``ConfigError`` naming the dotted key (``sac.batch_size: must be >= 1, got 0``). Scene names and
the learner device are checked at load time too, so a bad setting fails before a run folder,
a checkpoint or a result is written. Components receive their own section, never the root.

Spec references ("spec §N") point to ``shared/spec/rlrvop-spec.md``.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from rvop_dist.strict_yaml import StrictLoader
from rvop_dist.suggest import did_you_mean


class UserError(ValueError):
    """Bad input from the user (a setting, a file, a command-line argument, a run folder).

    The command line prints the message as one line and exits with status 2; the message names
    what was wrong and what was expected.
    """


class ConfigError(UserError):
    """A configuration file, override or command-line setting is invalid; the message names the key."""


class _FieldError(ConfigError):
    """A field of one section is out of range; ``from_dict`` prefixes the dotted path of the section."""

    def __init__(self, section: Any, key: str, problem: str) -> None:
        self.key, self.problem = key, problem
        super().__init__(f"{_section_path(type(section))}{key}: {problem}")


def setting(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    factory: Any = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> Any:
    """A config field with its help text and valid range (bounds apply to each item of a tuple or
    dict). Every float must be finite; ``None`` is allowed where the type says ``| None``."""
    metadata = {"help": help, "ge": ge, "gt": gt, "le": le, "lt": lt}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


class _Section:
    """Base of every config section: checks each field's range at construction."""

    __slots__ = ()

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            _check_field(self, f)
        self._check()

    def _check(self) -> None:
        """Checks across fields of one section (override where needed)."""


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True, slots=True)
class RobotConfig(_Section):
    """The wheeled differential-drive robot (spec §1.1). One radius for everything."""

    radius: float = setting(0.20, "shell radius (m): physics, observation, reward and evaluation", gt=0)
    wheel_radius: float = setting(0.04, "wheel radius (m)", gt=0)
    wheel_separation: float = setting(0.28, "track width L (m)", gt=0)
    max_speed: float = setting(1.0, "v_max (m/s), = max wheel speed 25 rad/s x 0.04 m", gt=0)
    servo_kv: float = setting(0.05, "MuJoCo velocity-servo gain", gt=0)
    wheel_damping: float = setting(
        0.3, "hinge damping; steady wheel speed = ctrl * kv / (kv + damping)", ge=0
    )
    added_mass: float = setting(
        0.0, "kg point mass 0.05 m above the origin (robustness sweep, spec §7.5)", ge=0
    )

    @property
    def max_wheel_speed(self) -> float:
        return self.max_speed / self.wheel_radius

    @property
    def servo_gain(self) -> float:
        """Control gain G that cancels the damping loss of the servo (7 with the defaults)."""
        return (self.servo_kv + self.wheel_damping) / self.servo_kv


@dataclass(frozen=True, slots=True)
class PhysicsConfig(_Section):
    """MuJoCo settings (spec §1.1: Euler at 2 ms is what the original ran)."""

    timestep: float = setting(0.002, "physics step (s)", gt=0)
    integrator: Literal["euler", "implicitfast", "implicit", "rk4"] = setting("euler", "MuJoCo integrator")
    caster: Literal["ball", "fixed"] = setting(
        "ball", "ball casters, or fixed: welded frictionless ones (cheaper)"
    )


@dataclass(frozen=True, slots=True)
class ControlConfig(_Section):
    """Velocity command -> wheel servo targets (spec §2.2-2.3)."""

    hz: float = setting(25.0, "control rate (Hz): one action per robot per control step", gt=0)
    heading_tau: float = setting(0.5, "tau (s): commanded turn rate = heading error / tau", gt=0)
    wheel_formula: Literal["thesis", "original_code"] = setting(
        "thesis", "thesis: Omega = omega*L/(2R); original_code: omega/(2*L*R), the code that ran"
    )
    action_delay_steps: int = setting(0, "commands take effect this many control steps late", ge=0)


@dataclass(frozen=True, slots=True)
class ObsConfig(_Section):
    """RVOp observation (spec §3): the robot's own state plus up to ``max_entities`` neighbours."""

    max_entities: int = setting(16, "O_max: neighbours (robots and obstacles) in one observation", ge=1)
    sensing_range: float = setting(3.0, "d_max (m): entities farther away are not observed", gt=0)
    apex: Literal["rvo", "vo"] = setting("rvo", "cone apex: rvo = (v_A + v_B)/2, vo = v_B")
    safety_margin: float = setting(
        0.0,
        "m added to the robot radius in the observed geometry and the reward: the policy sees every "
        "entity this much larger and is penalised as if it touched at this gap (physics, contacts and "
        "evaluation keep the true radius)",
        ge=0,
    )

    @property
    def self_dim(self) -> int:
        return 4

    @property
    def entity_dim(self) -> int:
        return 11  # presence flag + O_sur (10)

    @property
    def obs_dim(self) -> int:
        return self.self_dim + self.max_entities * self.entity_dim


@dataclass(frozen=True, slots=True)
class RewardConfig(_Section):
    """Dense velocity-centric reward (spec §4). Letters are the spec's symbols."""

    time: float = setting(-1.0, "t_b: reward per control step (a time penalty)")
    goal: float = setting(2.0, "a: weight of the progress towards the goal")
    obstacle_collision_velocity: float = setting(1.0, "b: weight of the speed into an obstacle on contact")
    obstacle_collision: float = setting(10.0, "c: penalty for an obstacle collision")
    robot_collision_velocity: float = setting(1.0, "d: weight of the speed into a robot on contact")
    robot_collision: float = setting(20.0, "f: penalty for a robot collision")
    obstacle_proximity: float = setting(1.0, "g: weight of the obstacle proximity penalty")
    obstacle_proximity_decay: float = setting(
        0.5, "eta: obstacle proximity length scale, in robot radii", gt=0
    )
    robot_proximity: float = setting(0.5, "h: weight of the robot proximity penalty")
    robot_proximity_decay: float = setting(0.75, "mu: robot proximity length scale, in robot radii", gt=0)
    reach_bonus: float = setting(30.0, "r_reach: bonus for reaching the goal")
    reach_distance: float = setting(
        0.075, "d_reach (m): the goal counts as reached within this distance", gt=0
    )
    collision_tolerance: float = setting(
        0.04,
        "gap (m): an obstacle nearer than this (|v_n|), or a robot whose shell gap is below it, turns on "
        "the collision terms",
        ge=0,
    )
    per_second: bool = setting(
        False,
        "rate-invariant units: every per-step term is scaled by the control period / 0.1 s, so a "
        "second of driving earns the same at any control rate (the constants keep their 10 Hz "
        "meaning); false: per control step, the original's",
    )
    contact_penalty: float | None = setting(
        None,
        "a contact as a one-off event: this penalty once, on the step a robot's physical contact "
        "begins, instead of the per-step collision terms (b, c, d, f); null: the original's terms",
        ge=0,
    )
    mixing: bool = setting(False, "mix neighbours' rewards in (spec §4.3, fixed and normalised form only)")
    mixing_self_weight: float = setting(15.0, "weight of the robot's own reward in the mix", ge=0)
    mixing_max_neighbours: int = setting(5, "neighbours mixed in at most", ge=1)
    mixing_distance_weight: float = setting(5.0, "how fast a neighbour's weight falls with distance", ge=0)


@dataclass(frozen=True, slots=True)
class EnvConfig(_Section):
    """A multi-robot scene, its physics and the observation/reward built on it."""

    scene: str = setting(
        "2-2", "a scene name (`rvop-dist scenes`), a family `circle:N=8,r=3` or a scene YAML path"
    )
    episode_seconds: float = setting(30.0, "episode time limit (s)", gt=0)
    gate_ratio: float | None = setting(
        None, "barrier length / corridor width; null: the scene's own", gt=0, lt=1
    )
    contact_ends_robot: bool = setting(
        False,
        "training objective: a physical contact ends the robot as evaluation counts it (done, no "
        "reach bonus, its last transition terminal; it stays in the scene as an obstacle)",
    )
    robot: RobotConfig = setting(factory=RobotConfig)
    physics: PhysicsConfig = setting(factory=PhysicsConfig)
    control: ControlConfig = setting(factory=ControlConfig)
    obs: ObsConfig = setting(factory=ObsConfig)
    reward: RewardConfig = setting(factory=RewardConfig)

    @property
    def max_steps(self) -> int:
        return int(round(self.episode_seconds * self.control.hz))

    def _check(self) -> None:
        if not self.scene:
            raise _FieldError(self, "scene", "must name a scene")
        if self.max_steps < 1:
            raise _FieldError(
                self,
                "episode_seconds",
                f"{self.episode_seconds} s is less than one control step at {self.control.hz} Hz",
            )
        if self.physics.timestep > 1.0 / self.control.hz:
            raise _FieldError(
                self,
                "physics.timestep",
                f"{self.physics.timestep} s is longer than one control step (1/{self.control.hz} Hz)",
            )
        _, problem = control_steps(self.control.hz, self.physics.timestep)
        if problem:
            raise _FieldError(self, "control.hz", problem)


def control_steps(hz: float, timestep: float) -> tuple[int, str | None]:
    """(physics steps per control step, None), or (0, why) when 1/hz is not a whole number of
    physics steps: rounding would run another rate than the one asked for (400 Hz on a 2 ms step
    ran at 500 Hz, 30 Hz at 29.4 Hz), so the nearest rates that the step realises are named."""
    steps = 1.0 / (hz * timestep)
    whole = round(steps)
    if whole >= 1 and abs(steps - whole) <= 1e-6 * steps:  # float noise only (25 Hz: 20.000000000000004)
        return int(whole), None
    nearest = [k for k in (math.floor(steps), math.ceil(steps)) if k >= 1]
    rates = " or ".join(f"{1.0 / (k * timestep):.10g} Hz" for k in dict.fromkeys(nearest))
    return 0, (
        f"{hz:g} Hz is not a whole number of {timestep:g} s physics steps ({steps:.4g} per control step); "
        f"the nearest rates it realises are {rates} (or choose another env.physics.timestep)"
    )


@dataclass(frozen=True, slots=True)
class SACConfig(_Section):
    """Soft Actor-Critic (spec §5), standard temperature loss on log alpha."""

    preset: Literal["cpu", "paper", "custom"] = setting(
        "cpu", "network sizes: cpu = 2 x 128, paper = 4 x 1024, custom = sac.hidden_sizes"
    )
    hidden_sizes: tuple[int, ...] = setting((), "hidden layer widths, only read for preset custom", ge=1)
    gamma: float = setting(0.99, "discount factor", ge=0, lt=1)
    tau: float = setting(
        0.005, "Polyak step of the target critics (spec's polyak 0.995 = 1 - tau)", gt=0, le=1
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
            raise _FieldError(self, "hidden_sizes", "must be set when sac.preset is 'custom'")


@dataclass(frozen=True, slots=True)
class ReplayConfig(_Section):
    """Replay buffer shards, their samples-per-insert rate limiter and their snapshots."""

    capacity: int = setting(1_000_000, "transitions, summed over shards", ge=1)
    num_shards: int = setting(1, "replay shards (each one Ray actor in distributed mode)", ge=1)
    samples_per_insert: float | None = setting(
        None,
        "sampled rows per inserted row (Reverb's rate limiter); null: sac.batch_size x "
        "train.updates_per_transition, i.e. exactly the training schedule",
        gt=0,
    )
    snapshot: bool = setting(True, "write an Arrow snapshot of every shard with every checkpoint")

    def _check(self) -> None:
        if self.capacity < self.num_shards:
            raise _FieldError(
                self,
                "capacity",
                f"{self.capacity} is fewer than one row per shard (replay.num_shards = {self.num_shards})",
            )


@dataclass(frozen=True, slots=True)
class CurriculumPhase(_Section):
    """Until ``until_env_steps`` (after warm-up), draw scenes with these probabilities."""

    until_env_steps: int = setting(help="this phase ends at this many env steps after warm-up", ge=0)
    scenes: dict[str, float] = setting(help="scene name -> relative probability", ge=0)

    def _check(self) -> None:
        if not self.scenes or sum(self.scenes.values()) <= 0:
            raise _FieldError(self, "scenes", "needs at least one scene with a probability > 0")


@dataclass(frozen=True, slots=True)
class TrainConfig(_Section):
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
            raise _FieldError(self, "curriculum", f"phases must be in increasing until_env_steps, got {ends}")


@dataclass(frozen=True, slots=True)
class RolloutConfig(_Section):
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
class ResourcesConfig(_Section):
    """Where the learner runs and what every actor reserves on the cluster."""

    learner_device: str = setting("cpu", "cpu, cuda or cuda:N (a GPU learner)")
    learner_resources: dict[str, float] = setting(
        factory=dict, help="extra Ray resources of the learner, e.g. {learner: 1}", gt=0
    )
    torch_threads: int = setting(1, "torch threads of the learner", ge=1)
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
            raise _FieldError(self, "learner_device", f"{self.learner_device!r} is not cpu, cuda or cuda:N")
        if self.replay_in_learner and self.replay_cpus > 0:
            raise _FieldError(
                self,
                "replay_cpus",
                f"{self.replay_cpus} CPUs per shard, but replay_in_learner shards run in the "
                "learner's bundle: set replay_cpus to 0",
            )


@dataclass(frozen=True, slots=True)
class RunConfig(_Section):
    """The run folder, seeding, checkpoints and logging."""

    seed: int = setting(0, "seeds networks, replay sampling and every worker's scenes", ge=0)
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
            raise _FieldError(self, "run_dir", "must name a folder")


@dataclass(frozen=True, slots=True)
class SafetyFilterConfig(_Section):
    """The safety filter (issue 25, ``rvop_dist.safety``) that ``eval``/``render --safety-filter``
    and an exported policy's ``RobotPolicy(safety=...)`` put between the policy and the wheels.
    ``rvop_dist.safety.SafetyConfig.of(section)`` turns it into the filter's settings; the
    defaults are the filter's own (tests/test_config.py keeps them equal). ``in_training`` puts
    it in the rollout workers too (``train/rollout.py``)."""

    margin: float = setting(0.03, "gap (m) kept to other robots and obstacles beyond the seen radius", ge=0)
    horizon: float = setting(1.0, "tau (s): no robot contact within this time at constant velocities", gt=0)
    obstacle_horizon: float | None = setting(None, "tau (s) against static obstacles; null: horizon", gt=0)
    dynamics: Literal["lag", "holonomic"] = setting(
        "lag",
        "lag: the lines constrain where the robot will be (its velocity converges to the command with "
        "forward_lag along its heading, turn_lag across it); holonomic: the commanded velocity, as if "
        "the robot took it at once",
    )
    forward_lag: float = setting(0.12, "time constant (s) of the velocity along the heading", ge=0)
    turn_lag: float = setting(0.6, "time constant (s) of the velocity across the heading (a turn)", ge=0)
    in_training: bool = setting(
        False,
        "training: the rollout workers filter every action (warm-up included) before the env "
        "steps, and replay stores the executed, filtered action; idle evaluation stays raw",
    )


@dataclass(frozen=True, slots=True)
class Config(_Section):
    """The whole tree; ``rvop-dist config show`` prints it resolved, with this help."""

    env: EnvConfig = setting(factory=EnvConfig)
    sac: SACConfig = setting(factory=SACConfig)
    replay: ReplayConfig = setting(factory=ReplayConfig)
    train: TrainConfig = setting(factory=TrainConfig)
    rollout: RolloutConfig = setting(factory=RolloutConfig)
    resources: ResourcesConfig = setting(factory=ResourcesConfig)
    run: RunConfig = setting(factory=RunConfig)
    safety: SafetyFilterConfig = setting(factory=SafetyFilterConfig)


# --------------------------------------------------------------------------- checks


_BOUNDS = (
    ("ge", ">=", operator.ge),
    ("gt", ">", operator.gt),
    ("le", "<=", operator.le),
    ("lt", "<", operator.lt),
)


def _check_field(section: Any, f: dataclasses.Field) -> None:
    """Finite, and within the field's bounds (each item of a tuple or dict value)."""
    value = getattr(section, f.name)
    several = isinstance(value, (tuple, dict))
    items = list(value.values()) if isinstance(value, dict) else list(value) if several else [value]
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            continue
        got = f"got {item!r} in {value!r}" if several else f"got {item!r}"
        if not math.isfinite(item):
            raise _FieldError(section, f.name, f"must be a finite number, {got}")
        for key, word, holds in _BOUNDS:
            limit = f.metadata.get(key)
            if limit is not None and not holds(item, limit):
                raise _FieldError(
                    section, f.name, f"must{' each' if several else ''} be {word} {limit:g}, {got}"
                )


def _range_text(f: dataclasses.Field) -> str:
    return ", ".join(
        f"{word} {f.metadata[key]:g}" for key, word, _ in _BOUNDS if f.metadata.get(key) is not None
    )


_PATHS: dict[type, str] = {}


def _section_path(cls: type) -> str:
    """``"env.robot."`` for RobotConfig: the dotted prefix of a section's keys in the tree."""
    if not _PATHS:

        def walk(tp: type, prefix: str) -> None:
            _PATHS.setdefault(tp, prefix)
            for name, hint in typing.get_type_hints(tp).items():
                args = typing.get_args(hint) if typing.get_origin(hint) is tuple else (hint,)
                if args and isinstance(args[0], type) and dataclasses.is_dataclass(args[0]):
                    walk(args[0], f"{prefix}{name}{'[]' if args[0] is not hint else ''}.")

        walk(Config, "")
    return _PATHS.get(cls, f"{cls.__name__}.")


def _check_local_device(cfg: Config) -> None:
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


def _check_scenes(cfg: Config) -> None:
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


# --------------------------------------------------------------------------- YAML


def load_yaml(text: str, source: str) -> Any:
    """Parse YAML ``text`` strictly; errors raise ``ConfigError`` starting with ``source``."""
    try:
        return yaml.load(text, Loader=StrictLoader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(err).split())}") from None


# --------------------------------------------------------------------------- loading


def load_config(paths: Sequence[str | Path] = (), overrides: Sequence[str] = ()) -> Config:
    """Defaults, then each YAML file in order, then ``a.b=c`` overrides (values parsed as YAML).

    Everything is checked here: keys, types, ranges, the scenes named and (in local mode) the
    learner device, so nothing is written for a config that cannot run.
    """
    merged: dict[str, Any] = {}
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file not found: {path}")
        data = load_yaml(path.read_text(), str(path)) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
        _deep_merge(merged, data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE, e.g. sac.lr=1e-4")
        node = merged
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {part} is not a section")
        node[parts[-1]] = load_yaml(raw, f"override {item!r}")
    cfg = from_dict(Config, merged)
    _check_scenes(cfg)
    _check_local_device(cfg)
    return cfg


def _deep_merge(base: dict, update: Mapping) -> None:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value)
        else:
            base[key] = value


def from_dict(cls: type, data: Any, where: str = "") -> Any:
    """Build dataclass ``cls`` from plain data, rejecting unknown keys, wrong types and bad ranges."""
    return _convert(cls, data, where)


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    label = where or "config"
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(f"{label}: expected a mapping, got {value!r}")
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        for key in value:
            if key not in names:
                hint = did_you_mean(str(key), names) or f"; valid keys: {', '.join(names)}"
                raise ConfigError(f"unknown key {_join(where, key)!r}{hint}")
        kwargs = {k: _convert(hints[k], v, _join(where, k)) for k, v in value.items()}
        try:
            return tp(**kwargs)
        except _FieldError as err:  # name the key by its dotted path in this tree
            raise ConfigError(f"{_join(where, err.key)}: {err.problem}") from None
        except TypeError as err:  # a required field is missing
            raise ConfigError(f"{label}: {err}") from err
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{label}: unexpected {value!r}")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            hint = did_you_mean(str(value), choices)
            raise ConfigError(f"{label}: {value!r} is not one of {list(choices)}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{label}: expected a list, got {value!r}")
        (item_tp, _) = typing.get_args(tp)
        return tuple(_convert(item_tp, v, f"{label}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{label}: expected a mapping, got {value!r}")
        key_tp, val_tp = typing.get_args(tp)
        return {
            _convert(key_tp, k, label): _convert(val_tp, v, _join(where, str(k))) for k, v in value.items()
        }
    if tp is float:
        if isinstance(value, str):  # e.g. "1e-4" written in quotes
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{label}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{label}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{label}: unsupported config type {tp!r}")


def _join(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)


def to_dict(cfg: Any) -> Any:
    """Plain data (tuples as lists) for YAML/JSON."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def dump_config(cfg: Config, path: str | Path) -> None:
    """Write the resolved config atomically."""
    from rvop_dist.io import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(to_dict(cfg), sort_keys=False))


def describe(cfg: Any, indent: int = 0) -> str:
    """The resolved tree as YAML, each key followed by a comment with its help and range.

    The output loads back as a config file (``rvop-dist config show > my.yaml``).
    """
    lines = []
    if indent == 0 and cfg.__doc__:
        lines.append(f"# {_first_line(cfg.__doc__)}")
    pad = "  " * indent
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            lines.append(f"{pad}{f.name}:  # {_first_line(type(value).__doc__ or '')}")
            lines.append(describe(value, indent + 1))
            continue
        note = f.metadata.get("help", "")
        bounds = _range_text(f)
        if bounds:
            note += f" [{bounds}{' each' if isinstance(value, (tuple, dict)) else ''}]"
        choices = _choices(type(cfg), f.name)
        if choices:
            note += f" [one of: {', '.join(map(str, choices))}]"
        text = yaml.safe_dump(to_dict(value), default_flow_style=True, width=10**9, sort_keys=False).strip()
        text = text.removesuffix("...").strip()
        lines.append(f"{pad}{f.name}: {text}" + (f"  # {note}" if note else ""))
    return "\n".join(lines)


def _first_line(doc: str) -> str:
    return " ".join(doc.strip().split("\n\n")[0].split())


def _choices(cls: type, name: str) -> tuple:
    hint = typing.get_type_hints(cls)[name]
    return typing.get_args(hint) if typing.get_origin(hint) is Literal else ()
