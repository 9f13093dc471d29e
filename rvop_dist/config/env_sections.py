"""The sections of the simulated world the policy acts in: the robot, its physics, the command
to the wheels, the observation, the reward, and ``env`` that holds them with the scene and the
episode length. ``control_steps`` is here because ``env`` checks its control rate with it.

The original's values and symbols are in docs/reference.md; each section links its heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from rvop_dist.config.fields import FieldError, Section, setting


@dataclass(frozen=True, slots=True)
class RobotConfig(Section):
    """The wheeled differential-drive robot (docs/reference.md#the-robot). One radius for everything."""

    radius: float = setting(0.20, "shell radius (m): physics, observation, reward and evaluation", gt=0)
    wheel_radius: float = setting(0.04, "wheel radius (m)", gt=0)
    wheel_separation: float = setting(0.28, "track width L (m)", gt=0)
    max_speed: float = setting(1.0, "v_max (m/s), = max wheel speed 25 rad/s x 0.04 m", gt=0)
    servo_kv: float = setting(0.05, "MuJoCo velocity-servo gain", gt=0)
    wheel_damping: float = setting(
        0.3, "hinge damping; steady wheel speed = ctrl * kv / (kv + damping)", ge=0
    )
    added_mass: float = setting(
        0.0, "kg point mass 0.05 m above the origin (robustness sweep, docs/reference.md#robustness)", ge=0
    )

    @property
    def max_wheel_speed(self) -> float:
        return self.max_speed / self.wheel_radius

    @property
    def servo_gain(self) -> float:
        """Control gain G that cancels the damping loss of the servo (7 with the defaults)."""
        return (self.servo_kv + self.wheel_damping) / self.servo_kv


@dataclass(frozen=True, slots=True)
class PhysicsConfig(Section):
    """MuJoCo settings (Euler at 2 ms is what the original ran: docs/reference.md#the-robot)."""

    timestep: float = setting(0.002, "physics step (s)", gt=0)
    integrator: Literal["euler", "implicitfast", "implicit", "rk4"] = setting("euler", "MuJoCo integrator")
    caster: Literal["ball", "fixed"] = setting(
        "ball", "ball casters, or fixed: welded frictionless ones (cheaper)"
    )


@dataclass(frozen=True, slots=True)
class ControlConfig(Section):
    """Velocity command -> wheel servo targets (docs/reference.md#command-to-wheels,
    docs/reference.md#control-rate)."""

    hz: float = setting(25.0, "control rate (Hz): one action per robot per control step", gt=0)
    heading_tau: float = setting(0.5, "tau (s): commanded turn rate = heading error / tau", gt=0)
    wheel_formula: Literal["thesis", "original_code"] = setting(
        "thesis", "thesis: Omega = omega*L/(2R); original_code: omega/(2*L*R), the code that ran"
    )
    action_delay_steps: int = setting(0, "commands take effect this many control steps late", ge=0)


@dataclass(frozen=True, slots=True)
class ObsConfig(Section):
    """RVOp observation (docs/reference.md#observation-and-rvop): the robot's own state plus up to
    ``max_entities`` neighbours."""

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
    position_noise: float = setting(
        0.0,
        "m (std): every robot's position as the policy knows it, its own and the others' (localisation "
        "noise; physics, reward and the safety filter keep the true ones)",
        ge=0,
    )
    velocity_noise: float = setting(
        0.0, "m/s (std): every robot's velocity as the policy knows it (odometry noise), likewise", ge=0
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
class RewardConfig(Section):
    """Dense velocity-centric reward (docs/reference.md#reward). Letters are the symbols there."""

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
    mixing: bool = setting(
        False, "mix neighbours' rewards in (docs/reference.md#reward-mixing; fixed and normalised form only)"
    )
    mixing_self_weight: float = setting(15.0, "weight of the robot's own reward in the mix", ge=0)
    mixing_max_neighbours: int = setting(5, "neighbours mixed in at most", ge=1)
    mixing_distance_weight: float = setting(5.0, "how fast a neighbour's weight falls with distance", ge=0)


@dataclass(frozen=True, slots=True)
class EnvConfig(Section):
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
            raise FieldError(self, "scene", "must name a scene")
        if self.max_steps < 1:
            raise FieldError(
                self,
                "episode_seconds",
                f"{self.episode_seconds} s is less than one control step at {self.control.hz} Hz",
            )
        if self.physics.timestep > 1.0 / self.control.hz:
            raise FieldError(
                self,
                "physics.timestep",
                f"{self.physics.timestep} s is longer than one control step (1/{self.control.hz} Hz)",
            )
        _, problem = control_steps(self.control.hz, self.physics.timestep)
        if problem:
            raise FieldError(self, "control.hz", problem)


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
