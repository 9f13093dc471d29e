"""Evaluation policies: ORCA (non-learning baseline) and a trained actor from a checkpoint.

Both implement ``Policy``: ``act(env, obs) -> (N, 2)`` body-frame velocity commands in [-1, 1]
(the env scales them by v_max). ``obs`` is the latest observation returned by ``env.reset`` /
``env.step`` (the env does not keep it, and recomputing it would cost a second RVOp pass); the
ORCA policy ignores it and reads the physical state from ``env.sim`` instead; it declares so with
``needs_observation = False``, and the evaluation builds its env with ``observe=False`` (no RVOp
observation, no reward: same episodes, less work per control step).

``PolicySpec`` is the picklable recipe that evaluation worker processes turn into a policy, so
no torch module or MuJoCo object ever crosses a process boundary.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from rvop_dist.config import Config, EnvConfig, UserError, dump_config, load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval.orca import OrcaPlanner
from rvop_dist.obs.observation import rotate_to_body
from rvop_dist.protocol import protocol_overrides

ORIGINAL_ORCA_MARGIN = 0.03  # m added to the robot radius: the original's setting (spec §8: 0.20 + 0.03)
# the default of ``--policy orca``: best mean robot success over the 15 scenes (docs/orca_margin)
ORCA_MARGIN = 0.1


class Policy(Protocol):
    needs_observation: bool  # False: ``act`` ignores ``obs`` (the env may skip observation and reward)

    def reset(self, env: MultiRobotEnv) -> None:
        """Called after ``env.reset`` (new layout, new obstacles)."""

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """(N, 2) body-frame commands in [-1, 1] for the env's current state."""


def needs_observation(policy: Policy) -> bool:
    """Whether ``policy`` reads ``obs`` (True for a policy that does not say: the safe default)."""
    return bool(getattr(policy, "needs_observation", True))


class OrcaPolicy:
    """ORCA-on-MuJoCo baseline (spec §8): per control step, measured positions and velocities go
    into ORCA; the preferred velocity is the raw goal vector (world frame, not normalised, so ORCA's
    speed cap decides); the ORCA velocity is rotated into the body frame and sent through the same
    velocity -> wheel controller as the learned policy. Robots that reached their goal are parked
    obstacles (inactive in ORCA)."""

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


class CheckpointPolicy:
    """The deterministic actor, tanh(mu), of a saved ``SACLearner`` state."""

    needs_observation = True

    def __init__(self, learner_state: dict) -> None:
        import torch  # lazy: the ORCA path and its worker processes never load torch

        from rvop_dist.sac.policy import InferencePolicy
        from rvop_dist.types import PolicyWeights

        torch.set_num_threads(1)  # one evaluation process per core
        self.policy = InferencePolicy(
            int(learner_state["obs_dim"]), int(learner_state["act_dim"]), list(learner_state["hidden_sizes"])
        )
        actor = {name: t.detach().cpu().numpy() for name, t in learner_state["actor"].items()}
        version = int(learner_state.get("version", 0))
        self.policy.set_weights(PolicyWeights(version=version, actor_state=actor))

    def reset(self, env: MultiRobotEnv) -> None:
        if env.obs_dim != self.policy.obs_dim:
            raise ValueError(
                f"checkpoint actor expects obs_dim {self.policy.obs_dim}, "
                f"the env gives {env.obs_dim} (check env.obs settings / the run's config.yaml)"
            )

    def act(self, env: MultiRobotEnv, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        return self.policy.act(obs, deterministic=True)


@dataclass(frozen=True)
class PolicySpec:
    """How to build a policy in any process: ``kind`` "orca" (with its safety ``margin``, m) or
    "checkpoint" (with ``path``)."""

    kind: str
    path: str | None = None
    margin: float = ORCA_MARGIN

    @property
    def label(self) -> str:
        if self.kind == "orca":
            return f"orca(margin={self.margin:g})"  # explicit: the default margin may change
        return f"checkpoint:{self.path}"

    def build(self, env_cfg: EnvConfig) -> Policy:
        if self.kind == "orca":
            return OrcaPolicy(env_cfg, margin=self.margin)
        if self.kind == "checkpoint":
            from rvop_dist.train.checkpoint import load_checkpoint

            state, _ = load_checkpoint(Path(str(self.path)))
            return CheckpointPolicy(state)
        raise ValueError(f"unknown policy kind {self.kind!r} (orca or checkpoint)")


def run_config_path(checkpoint: str | Path) -> Path | None:
    """The ``config.yaml`` of the run a checkpoint belongs to: ``PATH/config.yaml`` for a run
    directory, ``RUN_DIR/config.yaml`` for ``RUN_DIR/checkpoints/ckpt-*``; None if absent."""
    path = Path(checkpoint)
    for candidate in (path / "config.yaml", path.parent.parent / "config.yaml"):
        if candidate.is_file():
            return candidate
    return None


def eval_config(
    spec: PolicySpec, paths: list[str], overrides: list[str], *, protocol: str = "evaluation"
) -> Config:
    """Config for evaluation: defaults, then the run's ``config.yaml`` (checkpoint policies) under
    ``protocol`` (``rvop_dist/protocol.py``: "evaluation" resets the run's control rate,
    episode length, gate ratio, physics, arrival distance, added mass and action delay; "training"
    keeps them), then ``--config`` files and ``--set`` overrides."""
    reset = protocol_overrides(protocol)  # validates the name
    found = run_config_path(str(spec.path)) if spec.kind == "checkpoint" else None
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
