"""Evaluation policies: ORCA (non-learning baseline) and a trained actor from a checkpoint.

Both implement ``Policy`` (``rvop_dist.eval_episode``): ``act(env, obs) -> (N, 2)`` body-frame
velocity commands in [-1, 1] (the env scales them by v_max). ``obs`` is the latest observation
returned by ``env.reset`` / ``env.step`` (the env does not keep it, and recomputing it would
cost a second RVOp pass); the ORCA policy ignores it and reads the physical state from
``env.sim`` instead; it declares so with ``needs_observation = False``, and the evaluation
builds its env with ``observe=False`` (no RVOp observation, no reward: same episodes, less work
per control step).

``PolicySpec`` is the picklable recipe that evaluation worker processes turn into a policy, so
no torch module or MuJoCo object ever crosses a process boundary.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from rvop_dist.config import Config, EnvConfig, UserError, dump_config, load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval.orca import OrcaPlanner
from rvop_dist.eval_episode import ActorPolicy, Policy, needs_observation
from rvop_dist.obs.observation import rotate_to_body
from rvop_dist.protocol import protocol_overrides
from rvop_dist.safety import SafetyConfig
from rvop_dist.safety_env import SafetyCounts, add_counts, filter_and_count
from rvop_dist.sim.control import clip_norm

# m added to the robot radius: the original's 0.20 + 0.03 (docs/reference.md#the-orca-baseline)
ORIGINAL_ORCA_MARGIN = 0.03
# the default of ``--policy orca``: best mean robot success over the 15 scenes (docs/orca_margin)
ORCA_MARGIN = 0.1


class OrcaPolicy:
    """ORCA-on-MuJoCo baseline (docs/reference.md#the-orca-baseline): per control step, measured
    positions and velocities go into ORCA; the preferred velocity is the raw goal vector (world
    frame, not normalised, so ORCA's speed cap decides); the ORCA velocity is rotated into the body
    frame and sent through the same velocity -> wheel controller as the learned policy. Robots that
    reached their goal are parked obstacles (inactive in ORCA)."""

    needs_observation = False

    def __init__(self, env_cfg: EnvConfig, *, margin: float = ORCA_MARGIN) -> None:
        self.max_speed = env_cfg.robot.max_speed
        self.planner = OrcaPlanner(
            radius=env_cfg.robot.radius + margin,
            max_speed=self.max_speed,
            neighbor_dist=3.0,
            max_neighbors=16,
            time_horizon=2.0,
            time_horizon_obst=2.0,
            time_step=1.0 / env_cfg.control.hz,
        )

    def reset(self, env: MultiRobotEnv) -> None:
        assert env.layout is not None
        self.planner.set_obstacles(env.layout.obstacles)

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        sim = env.sim
        positions = sim.positions
        preferred = env.goals - positions
        world = self.planner.compute_velocities(positions, sim.velocities, preferred, ~env.reached)
        body = rotate_to_body(world, sim.headings) / self.max_speed
        return np.clip(body, -1.0, 1.0).astype(np.float32)


class GoalPolicy:
    """Every robot's preferred velocity as its command: the vector to its goal, capped at v_max
    (what ``OrcaPolicy`` gives ORCA as the preferred velocity). Alone it drives straight through
    the others; through the safety filter (``--policy goal --safety-filter``) it is ORCA's rule,
    the velocity nearest the preferred one inside reciprocal half-planes, on the filter's lines:
    the dynamics-aware baseline beside ``OrcaPolicy``'s holonomic ORCA."""

    needs_observation = False

    def __init__(self, env_cfg: EnvConfig) -> None:
        self.max_speed = env_cfg.robot.max_speed

    def reset(self, env: MultiRobotEnv) -> None:
        pass

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        sim = env.sim
        world = clip_norm(env.goals - sim.positions, self.max_speed)
        return rotate_to_body(world, sim.headings) / self.max_speed


class CheckpointPolicy(ActorPolicy):
    """The deterministic actor of a saved ``SACLearner`` state."""

    def __init__(self, learner_state: dict) -> None:
        import torch  # lazy: the ORCA path and its worker processes never load torch

        from rvop_dist.sac.policy import InferencePolicy
        from rvop_dist.types import PolicyWeights

        torch.set_num_threads(1)  # one evaluation process per core
        policy = InferencePolicy(
            int(learner_state["obs_dim"]), int(learner_state["act_dim"]), list(learner_state["hidden_sizes"])
        )
        actor = {name: t.detach().cpu().numpy() for name, t in learner_state["actor"].items()}
        version = int(learner_state.get("version", 0))
        policy.set_weights(PolicyWeights(version=version, actor_state=actor))
        super().__init__(policy)


class SafetyFilteredPolicy:
    """``inner``'s actions through the safety filter (``filter_env_actions``); counts what it did
    per episode (``counts``)."""

    def __init__(self, inner: Policy, env_cfg: EnvConfig, settings: SafetyConfig) -> None:
        self.inner, self.settings = inner, settings
        self.needs_observation = needs_observation(inner)
        self.max_speed = env_cfg.robot.max_speed
        self.counts = SafetyCounts(0, 0, 0.0)

    def reset(self, env: MultiRobotEnv) -> None:
        self.inner.reset(env)
        self.counts = SafetyCounts(0, 0, 0.0)

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        filtered, _, step = filter_and_count(env, self.inner.act(env, obs), self.settings)
        self.counts = add_counts(self.counts, step)
        return filtered  # float64: the filtered command is not rounded to float32


@dataclass(frozen=True)
class PolicySpec:
    """How to build a policy in any process: ``kind`` "orca" (with its safety ``margin``, m), "goal"
    (``GoalPolicy``) or "checkpoint" (with ``path``); ``safety``: the safety filter's settings
    (None: no filter)."""

    kind: str
    path: str | None = None
    margin: float = ORCA_MARGIN
    folder: str | None = None  # the checkpoint folder ``path`` resolved to once (a run may train on)
    safety: SafetyConfig | None = None

    @property
    def label(self) -> str:
        if self.kind == "orca":
            name = f"orca(margin={self.margin:g})"  # explicit: the default margin may change
        elif self.kind == "goal":
            name = "goal"
        else:
            name = f"checkpoint:{self.path}"
        return name if self.safety is None else f"{name}+safety"

    def build(self, env_cfg: EnvConfig) -> Policy:
        policy: Policy
        if self.kind == "orca":
            policy = OrcaPolicy(env_cfg, margin=self.margin)
        elif self.kind == "goal":
            policy = GoalPolicy(env_cfg)
        elif self.kind == "checkpoint":
            from rvop_dist.train.checkpoint import load_checkpoint

            state, _ = load_checkpoint(Path(str(self.folder or self.path)))
            policy = CheckpointPolicy(state)
        else:
            raise ValueError(f"unknown policy kind {self.kind!r} (orca, goal or checkpoint)")
        return policy if self.safety is None else SafetyFilteredPolicy(policy, env_cfg, self.safety)


# where a run keeps checkpoint folders: checkpoints/ (rotated) and kept/ (run.keep_weights)
RUN_CHECKPOINT_FOLDERS = ("checkpoints", "kept")


def run_config_path(
    checkpoint: str | Path, *, required: bool = False, allow_empty: bool = False
) -> Path | None:
    """The ``config.yaml`` of the run a checkpoint belongs to: ``PATH/config.yaml`` for a run
    directory, ``RUN_DIR/config.yaml`` for ``RUN_DIR/checkpoints/ckpt-*`` and ``RUN_DIR/kept/ckpt-*``;
    None if absent (a UserError with ``required``). An empty one is a UserError: it says nothing of the robot,
    observation and rates the policy was trained with, and the defaults would stand in silently
    (``allow_empty``: the caller asked for the defaults, so it counts as absent)."""
    path = Path(checkpoint)
    candidates = [path / "config.yaml"]
    if path.parent.name in RUN_CHECKPOINT_FOLDERS:  # a checkpoint copied elsewhere has no run above it
        candidates.append(path.parent.parent / "config.yaml")
    for candidate in candidates:
        if candidate.is_file():
            try:
                data = yaml.safe_load(candidate.read_text())
            except (OSError, yaml.YAMLError):
                return candidate  # load_config names the problem
            if not data:
                if allow_empty:
                    return None
                raise UserError(
                    f"{candidate} is empty: the settings {checkpoint} was trained with are unknown; "
                    "restore the run's config.yaml"
                )
            return candidate
    if required:
        raise UserError(
            f"{checkpoint}: no config.yaml of its run found (looked in {', '.join(map(str, candidates))})"
        )
    return None


def checkpoint_identity(spec: PolicySpec) -> tuple[str | None, str | None, str | None]:
    """(resolved checkpoint folder, SHA-256, the file hashed) of a checkpoint policy, so a result
    names exactly what it measured; (None, None, None) for ORCA and the goal baseline."""
    if spec.kind != "checkpoint":
        return None, None, None
    from rvop_dist.train.checkpoint import checkpoint_hash  # torch: only for a checkpoint policy

    return checkpoint_hash(Path(str(spec.folder or spec.path)))


def config_changes(base: Config, cfg: Config) -> dict[str, dict[str, Any]]:
    """Every setting of ``cfg`` that differs from ``base``, dotted: {key: {"run": old, "eval": new}}."""

    def flat(value: Any, prefix: str = "") -> dict[str, Any]:
        if isinstance(value, dict):
            return {k: v for key, sub in value.items() for k, v in flat(sub, f"{prefix}{key}.").items()}
        return {prefix[:-1]: value}

    old, new = flat(dataclasses.asdict(base)), flat(dataclasses.asdict(cfg))
    return {k: {"run": old.get(k), "eval": new[k]} for k in new if old.get(k) != new[k]}


def run_base_config(spec: PolicySpec) -> tuple[Config, str]:
    """What an evaluation's settings are compared with: (the run's config, its path) for a
    checkpoint with one, else (the defaults, "defaults")."""
    # An empty config counts as absent here: eval_config has refused it already unless asked for.
    found = run_config_path(str(spec.path), allow_empty=True) if spec.kind == "checkpoint" else None
    return (load_config([found], []), str(found)) if found else (load_config([], []), "defaults")


def eval_config(
    spec: PolicySpec,
    paths: list[str],
    overrides: list[str],
    *,
    protocol: str = "evaluation",
    allow_defaults: bool = False,
) -> Config:
    """Config for evaluation: defaults, then the run's ``config.yaml`` (checkpoint policies) under
    ``protocol`` (``rvop_dist/protocol.py``: "evaluation" resets the run's control rate,
    episode length, gate ratio, physics, arrival distance, added mass and action delay; "training"
    keeps them), then ``--config`` files and ``--set`` overrides. A checkpoint without its run's
    config needs ``--config`` files or ``allow_defaults`` (``--allow-default-config``): the
    defaults may describe another robot and observation than it was trained with."""
    reset = protocol_overrides(protocol)  # validates the name
    found = run_config_path(str(spec.path), allow_empty=allow_defaults) if spec.kind == "checkpoint" else None
    if found is None and spec.kind == "checkpoint" and not (paths or allow_defaults):
        raise UserError(
            f"--checkpoint {spec.path}: no config.yaml of its run found (in it, or two folders up for "
            "RUN/checkpoints/ckpt-* and RUN/kept/ckpt-*); pass the run's --config, or "
            "--allow-default-config to evaluate it with the default settings"
        )
    if found is None:
        if protocol == "training":
            where = f"no run config.yaml found for {spec.path}" if spec.path else "it needs --checkpoint"
            raise UserError(f"--protocol training applies the training run's config.yaml: {where}")
        return load_config(paths, overrides)  # the defaults are the evaluation protocol
    if not reset:
        return load_config([found, *paths], overrides)
    # Two stages, so that the protocol overrides the run's file but not the user's --config files.
    with tempfile.TemporaryDirectory() as tmp:
        under = Path(tmp) / "run-config-under-protocol.yaml"
        dump_config(load_config([found], reset), under)
        return load_config([under, *paths], overrides)
