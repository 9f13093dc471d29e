"""The evaluation protocol: which env settings an evaluation runs under, whatever a run trained with.

``evaluation`` (the default of ``rvop-dist eval`` / ``render``): the settings the results are
compared at, fixed here rather than inherited from a checkpoint's run: 25 Hz control, 30 s
episodes, each scene's own evaluation gate ratio (1/4 for 2-x, 5-x, 6-x), the default MuJoCo
physics, arrival within the original's 0.075 m, no added mass, no action delay, and robots that drive
on after a contact (``env.contact_ends_robot`` is a training objective). A checkpoint from
``configs/quickstart.yaml`` (10 Hz, 8 s, fixed casters, 0.15 m arrival) is therefore evaluated like
any other policy. The robot, observation and reward settings still come from the run (the actor's
input must match what it was trained on).

``training``: the run's own env settings from its ``config.yaml`` (checkpoints only).

Either way ``--config`` files, ``--set`` and ``--control-hz`` apply on top (an explicit request),
and scene-specific rules still hold (3-3 and 3-4 force their gate ratio; a scene file has none).
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import Any

import numpy as np

from rvop_dist.config import EnvConfig, PhysicsConfig, UserError

PROTOCOLS = ("evaluation", "training")
_DEFAULT = EnvConfig()

# Episode seeds of held-out evaluation during and right after training (``bench_learning``, the
# rollout workers' idle evaluation): training draws its layouts from the run seed's own stream.
HELD_OUT_SEED = 1_000_003


def episode_seed(seed: int, scene: str, k: int) -> int:
    """Layout/episode seed of episode ``k`` of ``scene`` (32-bit, deterministic): a
    ``SeedSequence`` over (seed, crc32(scene), k), so a result does not depend on which worker ran
    which episode, on the scene order, or on Python's salted ``hash``."""
    entropy = [int(seed) & 0xFFFFFFFF, zlib.crc32(scene.encode()), int(k)]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def protocol_overrides(name: str) -> list[str]:
    """``--set`` overrides that put a run's env settings back to the protocol's (after the run's
    ``config.yaml``, before the user's files and overrides)."""
    if name not in PROTOCOLS:
        raise UserError(f"--protocol {name!r}: expected one of {', '.join(PROTOCOLS)}")
    if name == "training":
        return []
    physics: PhysicsConfig = _DEFAULT.physics
    return [
        f"env.control.hz={_DEFAULT.control.hz}",
        f"env.episode_seconds={_DEFAULT.episode_seconds}",
        "env.gate_ratio=null",
        f"env.physics.timestep={physics.timestep}",
        f"env.physics.integrator={physics.integrator}",
        f"env.physics.caster={physics.caster}",
        f"env.reward.reach_distance={_DEFAULT.reward.reach_distance}",
        f"env.robot.added_mass={_DEFAULT.robot.added_mass}",
        f"env.control.action_delay_steps={_DEFAULT.control.action_delay_steps}",
        "env.contact_ends_robot=false",  # evaluation counts a contact, and the robot drives on
    ]


def evaluation_env(env: EnvConfig) -> EnvConfig:
    """``env`` under the evaluation protocol: what ``protocol_overrides("evaluation")`` does to a
    run's config, for code that holds an ``EnvConfig`` rather than config files (the rollout
    workers' idle evaluation). A test keeps the two the same."""
    d, replace = _DEFAULT, dataclasses.replace
    return replace(
        env,
        episode_seconds=d.episode_seconds,
        gate_ratio=None,
        contact_ends_robot=False,
        control=replace(env.control, hz=d.control.hz, action_delay_steps=d.control.action_delay_steps),
        physics=replace(
            env.physics,
            timestep=d.physics.timestep,
            integrator=d.physics.integrator,
            caster=d.physics.caster,
        ),
        reward=replace(env.reward, reach_distance=d.reward.reach_distance),
        robot=replace(env.robot, added_mass=d.robot.added_mass),
    )


def protocol_fields(env: EnvConfig, name: str) -> dict[str, Any]:
    """What an evaluation ran under, as flat result-row fields (``results.json``, parquet).
    ``gate_ratio`` None: each scene's own. ``control_hz`` and ``added_mass`` are row fields already."""
    physics = env.physics
    return {
        "protocol": name,
        "episode_seconds": env.episode_seconds,
        "gate_ratio": env.gate_ratio,
        "physics": f"{physics.integrator}, dt {physics.timestep * 1e3:g} ms, {physics.caster} casters",
        "reach_distance": env.reward.reach_distance,
        "action_delay_steps": env.control.action_delay_steps,
    }


def protocol_header(env: EnvConfig, name: str) -> str:
    """One line for the top of a results table."""
    gate = "each scene's own gate ratio" if env.gate_ratio is None else f"gate ratio {env.gate_ratio:g}"
    return (
        f"Protocol: {name}: {env.control.hz:g} Hz control, {env.episode_seconds:g} s episodes, {gate}, "
        f"physics {env.physics.integrator} dt {env.physics.timestep * 1e3:g} ms with {env.physics.caster} "
        f"casters, arrival within {env.reward.reach_distance:g} m, added mass {env.robot.added_mass:g} kg, "
        f"action delay {env.control.action_delay_steps} steps."
    )
