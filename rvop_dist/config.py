"""One typed configuration tree.

Defaults live only here, in frozen dataclasses. YAML files (``configs/*.yaml``) and
``--set a.b=c`` overrides are merged on top and then loaded strictly: an unknown key raises
``ConfigError`` naming the key and suggesting the closest valid one. Components receive their
own section, never the root.

Spec references ("spec §N") point to ``shared/spec/rlrvop-spec.md``.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import yaml


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message names the key."""


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True, slots=True)
class RobotConfig:
    """The wheeled differential-drive robot (spec §1.1). One radius for everything."""

    radius: float = 0.20  # shell radius: physics, observation, reward and evaluation
    wheel_radius: float = 0.04
    wheel_separation: float = 0.28  # track width L
    max_speed: float = 1.0  # v_max, m/s (= max wheel speed 25 rad/s x 0.04 m)
    servo_kv: float = 0.05  # MuJoCo velocity-servo gain
    wheel_damping: float = 0.3  # hinge damping; steady wheel speed = ctrl * kv / (kv + damping)
    added_mass: float = 0.0  # kg point mass 0.05 m above the origin (robustness sweep, spec §7.5)

    @property
    def max_wheel_speed(self) -> float:
        return self.max_speed / self.wheel_radius

    @property
    def servo_gain(self) -> float:
        """Control gain G that cancels the damping loss of the servo (7 with the defaults)."""
        return (self.servo_kv + self.wheel_damping) / self.servo_kv

    def __post_init__(self) -> None:
        _check_positive(self, "radius", "wheel_radius", "wheel_separation", "max_speed", "servo_kv")
        if self.added_mass < 0:
            raise ConfigError(f"robot.added_mass must be >= 0, got {self.added_mass}")


@dataclass(frozen=True, slots=True)
class PhysicsConfig:
    """MuJoCo settings (spec §1.1: Euler at 2 ms is what the original ran)."""

    timestep: float = 0.002
    integrator: Literal["euler", "implicitfast", "implicit", "rk4"] = "euler"
    caster: Literal["ball", "fixed"] = "ball"  # fixed: welded frictionless casters (cheaper)

    def __post_init__(self) -> None:
        _check_positive(self, "timestep")


@dataclass(frozen=True, slots=True)
class ControlConfig:
    """Velocity command -> wheel servo targets (spec §2.2-2.3)."""

    hz: float = 25.0
    heading_tau: float = 0.5  # tau: commanded turn rate = heading error / tau
    # thesis: Omega = omega*L/(2R) (default); original_code: omega/(2*L*R), the code that ran
    wheel_formula: Literal["thesis", "original_code"] = "thesis"
    action_delay_steps: int = 0  # commands take effect k control steps late

    def __post_init__(self) -> None:
        _check_positive(self, "hz", "heading_tau")
        if self.action_delay_steps < 0:
            raise ConfigError("control.action_delay_steps must be >= 0")


@dataclass(frozen=True, slots=True)
class ObsConfig:
    """RVOp observation (spec §3)."""

    max_entities: int = 16  # O_max
    sensing_range: float = 3.0  # d_max
    apex: Literal["rvo", "vo"] = "rvo"  # rvo: (v_A + v_B)/2 ; vo: v_B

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
class RewardConfig:
    """Dense velocity-centric reward (spec §4). Letters are the spec's symbols."""

    time: float = -1.0  # t_b
    goal: float = 2.0  # a
    obstacle_collision_velocity: float = 1.0  # b
    obstacle_collision: float = 10.0  # c
    robot_collision_velocity: float = 1.0  # d
    robot_collision: float = 20.0  # f
    obstacle_proximity: float = 1.0  # g
    obstacle_proximity_decay: float = 0.5  # eta (length scale eta * R)
    robot_proximity: float = 0.5  # h
    robot_proximity_decay: float = 0.75  # mu (length scale mu * R)
    reach_bonus: float = 30.0  # r_reach
    reach_distance: float = 0.075  # d_reach
    collision_tolerance: float = 0.04  # |v_n| below this counts for the collision terms
    # neighbour mixing (spec §4.3), fixed and normalised form only
    mixing: bool = False
    mixing_self_weight: float = 15.0
    mixing_max_neighbours: int = 5
    mixing_distance_weight: float = 5.0


@dataclass(frozen=True, slots=True)
class EnvConfig:
    """A multi-robot scene, its physics and the observation/reward built on it."""

    scene: str = "2-2"  # a scene name (``rvop-dist scenes``) or a path to a scene YAML
    episode_seconds: float = 30.0
    gate_ratio: float | None = None  # None: the scene's own (1/3 train, 1/4 evaluation)
    robot: RobotConfig = field(default_factory=RobotConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    obs: ObsConfig = field(default_factory=ObsConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    @property
    def max_steps(self) -> int:
        return int(round(self.episode_seconds * self.control.hz))


@dataclass(frozen=True, slots=True)
class SACConfig:
    """Soft Actor-Critic (spec §5), standard temperature loss on log alpha."""

    preset: Literal["cpu", "paper", "custom"] = "cpu"
    hidden_sizes: tuple[int, ...] = ()  # only read for preset "custom"
    gamma: float = 0.99
    tau: float = 0.005  # Polyak step (spec's polyak 0.995 = 1 - tau)
    lr: float = 5e-4
    alpha_lr: float = 5e-4
    initial_alpha: float = 1.0
    target_entropy: float | None = None  # None: -|A|
    batch_size: int = 256
    grad_clip: float | None = None
    lr_schedule: Literal["constant", "linear"] = "constant"
    lr_final_fraction: float = 0.01  # linear schedule ends at lr * this at train.total_env_steps
    max_nonfinite_in_a_row: int = 10
    critic_layer_norm: bool = False  # LayerNorm between each Linear and ReLU of both critics (RLPD, DroQ)
    obs_norm: Literal["none", "running"] = "none"  # running: per-dim mean/std of trained-on obs, in checkpoints
    goal_features: bool = False  # append goal unit vector + tanh(distance) to the networks' input
    reward_scale: float = 1.0  # rewards are multiplied by this in the critic target (Q scale vs entropy)
    demo_path: str | None = None  # Arrow demo buffer (python -m rvop_dist.train.demos); None: no demos
    demo_fraction: float = 0.5  # share of every batch drawn from the demos (RLPD's 50/50)
    bc_weight: float = 0.0  # + this x NLL of the demo rows' actions in the actor loss (keeps RL near the teacher)
    bc_pretrain_updates: int = 0  # behaviour-cloning steps of the actor (critics fitted alongside) before RL

    @property
    def network_sizes(self) -> tuple[int, ...]:
        return {"cpu": (128, 128), "paper": (1024,) * 4}.get(self.preset, self.hidden_sizes)

    def __post_init__(self) -> None:
        if self.preset == "custom" and not self.hidden_sizes:
            raise ConfigError("sac.hidden_sizes must be set when sac.preset is 'custom'")
        _check_positive(self, "lr", "alpha_lr", "initial_alpha", "batch_size", "tau")


@dataclass(frozen=True, slots=True)
class ReplayConfig:
    capacity: int = 1_000_000  # transitions, summed over shards
    num_shards: int = 1
    # samples-per-insert rate limiter (Reverb): sampled rows per inserted row, with slack.
    # None: sac.batch_size x train.updates_per_transition, i.e. exactly the training schedule.
    samples_per_insert: float | None = None
    rate_tolerance: float = 0.5  # allowed relative deviation before blocking one side
    snapshot: bool = True  # write an Arrow snapshot with every checkpoint

    def __post_init__(self) -> None:
        _check_positive(self, "capacity", "num_shards")
        if self.samples_per_insert is not None and self.samples_per_insert <= 0:
            raise ConfigError("replay.samples_per_insert must be > 0 (or null to derive it)")


@dataclass(frozen=True, slots=True)
class CurriculumPhase:
    """Until ``until_env_steps`` (after warm-up), draw scenes with these probabilities."""

    until_env_steps: int
    scenes: dict[str, float]


@dataclass(frozen=True, slots=True)
class TrainConfig:
    total_env_steps: int = 200_000  # control steps of one scene, summed over workers
    warmup_env_steps: int = 3_000  # uniform random actions before this
    update_after_env_steps: int = 600
    updates_per_transition: float = 0.25  # gradient steps per stored robot-transition (UTD)
    curriculum: tuple[CurriculumPhase, ...] = ()  # empty: always env.scene


@dataclass(frozen=True, slots=True)
class RolloutConfig:
    num_workers: int = 0  # 0: local single-process mode
    envs_per_worker: int = 1
    steps_per_chunk: int = 50  # control steps per collect() call
    max_chunks_in_flight: int = 2
    weight_sync_every_chunks: int = 1


@dataclass(frozen=True, slots=True)
class ResourcesConfig:
    learner_device: str = "cpu"  # "cuda" for a GPU learner
    learner_resources: dict[str, float] = field(default_factory=dict)  # e.g. {"learner": 1}
    torch_threads: int = 1
    placement_timeout_s: float = 60.0
    # too few CPUs/GPUs: False fails at once; True waits up to placement_timeout_s (logging a
    # notice, asking the autoscaler for nodes) before failing
    placement_wait: bool = False
    rollout_cpus: float = 1.0  # CPUs reserved per rollout actor (placement and capacity checks)
    replay_cpus: float = 0.0  # per replay shard; 0: shards share the learner bundle (mostly idle NumPy)


@dataclass(frozen=True, slots=True)
class RunConfig:
    seed: int = 0
    run_dir: str = "runs/default"
    checkpoint_minutes: float = 10.0
    log_every_seconds: float = 10.0
    progress: bool = True


@dataclass(frozen=True, slots=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    resources: ResourcesConfig = field(default_factory=ResourcesConfig)
    run: RunConfig = field(default_factory=RunConfig)


def _check_positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ConfigError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


# --------------------------------------------------------------------------- loading


def load_config(paths: Sequence[str | Path] = (), overrides: Sequence[str] = ()) -> Config:
    """Defaults, then each YAML file in order, then ``a.b=c`` overrides (values parsed as YAML)."""
    merged: dict[str, Any] = {}
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file not found: {path}")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise ConfigError(f"{path}: not valid YAML: {err}") from err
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
        node[parts[-1]] = yaml.safe_load(raw)
    return from_dict(Config, merged)


def _deep_merge(base: dict, update: Mapping) -> None:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value)
        else:
            base[key] = value


def from_dict(cls: type, data: Any, where: str = "") -> Any:
    """Build dataclass ``cls`` from plain data, rejecting unknown keys and wrong types."""
    return _convert(cls, data, where)


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    label = where or "config"
    if dataclasses.is_dataclass(tp):
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(f"{label}: expected a mapping, got {value!r}")
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        for key in value:
            if key not in names:
                guess = difflib.get_close_matches(str(key), names, n=1)
                hint = f"; did you mean {guess[0]!r}?" if guess else f"; valid keys: {', '.join(names)}"
                raise ConfigError(f"unknown key {_join(where, key)!r}{hint}")
        kwargs = {k: _convert(hints[k], v, _join(where, k)) for k, v in value.items()}
        try:
            return tp(**kwargs)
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
            guess = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
            hint = f"; did you mean {guess[0]!r}?" if guess else ""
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
        return {_convert(key_tp, k, label): _convert(val_tp, v, _join(where, str(k))) for k, v in value.items()}
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" as a string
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
