"""MultiRobotEnv: MuJoCo physics + control + RVOp observation + reward, batched over robots.

Every robot is an "agent row": ``reset`` returns obs of shape (num_robots, obs_dim) and ``step``
takes actions of shape (num_robots, 2). No torch, no Ray.

Episode rules: a robot is done on the step it comes within ``reward.reach_distance``
of its goal (or, with ``env.contact_ends_robot``, on the step it touches anything: then without
the reach bonus); it then gets zero commands and stays in the scene as an obstacle. The episode ends
when every robot is done (``terminated``) or at the time limit (``truncated``). Collisions are
physical contacts reported by MuJoCo (shell-shell, shell-obstacle), never a reward threshold.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rvop_dist.config import EnvConfig
from rvop_dist.layout import SceneLayout
from rvop_dist.obs.contours import static_contours
from rvop_dist.obs.observation import build_observation
from rvop_dist.obs.rvop import RVOpResult, compute_rvop
from rvop_dist.reward import compute_reward
from rvop_dist.scenes.generators import make_layout
from rvop_dist.sim.simulator import Simulator

SENSING_STREAM = 0x5E45  # the sensing noise's own stream, apart from layouts and exploration


@dataclass
class StepInfo:
    """Per-robot diagnostics of one control step, all (N,) arrays unless noted."""

    reward_terms: dict[str, np.ndarray]
    collided: np.ndarray  # bool: in contact with a robot or an obstacle after this step
    reached: np.ndarray  # bool, sticky
    just_reached: np.ndarray  # bool: reached on this step
    was_done: np.ndarray  # bool: already done before this step (its transition is not stored)
    min_clearance: np.ndarray  # nearest observed surface gap in metres (inf when nothing in range)
    crashed: np.ndarray | None = None  # bool, sticky: ended by a contact (env.contact_ends_robot)

    @property
    def done(self) -> np.ndarray:
        """Robots out of the episode: at their goal, or ended by a contact."""
        return self.reached if self.crashed is None else self.reached | self.crashed


@dataclass
class StepResult:
    obs: np.ndarray  # (N, obs_dim) float32
    reward: np.ndarray  # (N,) float32
    terminated: np.ndarray  # (N,) bool: reached the goal (or ended by a contact) on this step
    truncated: np.ndarray  # (N,) bool: time limit hit on this step (robots not yet done)
    info: StepInfo

    @property
    def episode_over(self) -> bool:
        return bool(np.all(self.info.done) or np.any(self.truncated))


class MultiRobotEnv:
    """``reset(seed) -> obs``; ``step(actions) -> StepResult``.

    ``scene`` is a scene name (``rvop-dist scenes``), a parametric family such as
    ``circle:N=20,r=4``, or a path to a scene YAML. ``reset`` may switch scenes (curriculum).

    ``observe=False`` skips the RVOp observation and the reward, for policies that read the physical
    state from ``sim`` (ORCA): obs are then (N, 0), rewards 0, ``reward_terms`` empty and
    ``min_clearance`` NaN; physics, contacts, goals and the time limit are unchanged.
    """

    def __init__(self, cfg: EnvConfig, *, scene: str | None = None, observe: bool = True) -> None:
        self.cfg = cfg
        self.scene = scene or cfg.scene
        self.observe = observe
        self.sim = Simulator(cfg)
        self.layout: SceneLayout | None = None
        self._rng = np.random.default_rng()

    @property
    def obs_dim(self) -> int:
        return self.cfg.obs.obs_dim

    @property
    def act_dim(self) -> int:
        return 2

    @property
    def num_robots(self) -> int:
        assert self.layout is not None, "call reset() first"
        return self.layout.num_robots

    def reset(
        self, seed: int | None = None, *, scene: str | None = None, layout: SceneLayout | None = None
    ) -> np.ndarray:
        """Start an episode. Same seed and scene => same layout and trajectory."""
        if scene is not None:
            self.scene = scene
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        # What rebuilds this layout for ``load_state_dict``: its scene and seed (None: not seeded).
        self._layout_seed = seed if layout is None else None
        if layout is None:
            layout = make_layout(
                self.scene, self._rng, gate_ratio=self.cfg.gate_ratio, robot_radius=self.cfg.robot.radius
            )
        self.layout = layout
        self.sim.reset(layout)
        self.contours = static_contours(layout.obstacles, self.seen_radius)
        self.goals = np.asarray(layout.goals, dtype=np.float64)
        n = layout.num_robots
        self.reached = np.zeros(n, dtype=bool)
        self.crashed = np.zeros(n, dtype=bool)  # ended by a contact (env.contact_ends_robot)
        self._touching = np.zeros(n, dtype=bool)  # in contact at the end of the last step
        self.steps = 0
        if not self.observe:
            return np.zeros((n, 0), dtype=np.float32)
        self._rvop = self.observe_geometry()
        return self.observation()

    def state_dict(self) -> dict:
        """The episode in progress (scene, layout seed, step count, reached flags, physics), so a
        resumed training run continues it exactly. Needs an episode reset with a seed."""
        if self.layout is None or self._layout_seed is None:
            raise RuntimeError("state_dict() needs an episode started with reset(seed)")
        return {
            "scene": self.scene,
            "seed": int(self._layout_seed),
            "steps": self.steps,
            "reached": self.reached.copy(),
            "crashed": self.crashed.copy(),
            "touching": self._touching.copy(),
            "sim": self.sim.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue the episode of a ``state_dict()``: same layout, physics and counters."""
        self.reset(int(state["seed"]), scene=str(state["scene"]))
        self.sim.set_state(state["sim"])
        self.steps = int(state["steps"])
        self.reached = np.array(state["reached"], dtype=bool)
        self.crashed = np.array(state["crashed"], dtype=bool)
        self._touching = np.array(state["touching"], dtype=bool)
        if self.observe:
            self._rvop = self.observe_geometry()

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply body-frame velocity commands (N, 2) in [-1, 1] (scaled by v_max) for one control period."""
        actions = np.asarray(actions, dtype=np.float64)
        n = self.num_robots
        if actions.shape != (n, 2):
            raise ValueError(f"actions must have shape ({n}, 2), got {actions.shape}")
        commands = np.clip(actions, -1.0, 1.0) * self.cfg.robot.max_speed
        return self._step(lambda active: self.sim.step(commands, active))

    def step_wheels(self, wheel_speeds: np.ndarray) -> StepResult:
        """``step`` with wheel speed set-points (N, 2) [left, right] rad/s instead of commands: a
        robot that runs its own controller (``rvop_dist.ros2.sim`` applies cmd_vel twists)."""
        wheel_speeds = np.asarray(wheel_speeds, dtype=np.float64)
        if wheel_speeds.shape != (self.num_robots, 2):
            raise ValueError(f"wheel_speeds must have shape ({self.num_robots}, 2), got {wheel_speeds.shape}")
        return self._step(lambda active: self.sim.step_wheels(wheel_speeds, active))

    def _step(self, advance: Callable[[np.ndarray], None]) -> StepResult:
        """One control period: ``advance(active)`` moves the physics (robots done get zero wheels)."""
        n = self.num_robots
        was_done = self.reached | self.crashed
        advance(~was_done)
        self.steps += 1

        robot_robot, robot_obstacle = self.sim.contacts()
        collided = robot_robot.any(axis=1) | robot_obstacle
        contact_started = collided & ~self._touching
        self._touching = collided
        just_crashed = ~was_done & collided if self.cfg.contact_ends_robot else np.zeros(n, bool)
        positions = self.sim.positions
        distance_to_goal = np.linalg.norm(self.goals - positions, axis=1)
        # A contact on the arrival step ends the robot without the bonus, as evaluation fails it.
        just_reached = ~was_done & ~just_crashed & (distance_to_goal < self.cfg.reward.reach_distance)
        self.reached |= just_reached
        self.crashed |= just_crashed

        if self.observe:
            self._rvop = self.observe_geometry()
        reward, terms = (
            (np.zeros(n), {})
            if not self.observe
            else compute_reward(
                self.cfg.reward,
                distance=self._rvop.distance,
                nearest=self._rvop.rvop[..., 6:8],
                is_robot=self._rvop.is_robot,
                positions=positions,
                velocities=self.sim.velocities,
                goals=self.goals,
                was_done=was_done,
                just_reached=just_reached,
                robot_radius=self.seen_radius,
                max_speed=self.cfg.robot.max_speed,
                sensing_range=self.cfg.obs.sensing_range,
                contact_started=contact_started,
                control_period=1.0 / self.cfg.control.hz,
            )
        )
        time_up = self.steps >= self.cfg.max_steps
        info = StepInfo(
            reward_terms=terms,
            collided=collided,
            reached=self.reached.copy(),
            just_reached=just_reached,
            was_done=was_done,
            # every robot sees the others' columns; the margin is added back (twice between robots)
            min_clearance=(
                (self._rvop.distance + self.cfg.obs.safety_margin * (1 + self._rvop.is_robot)).min(axis=1)
                if self.observe
                else np.full(n, np.nan)
            ),
            crashed=self.crashed.copy(),
        )
        return StepResult(
            obs=self.observation() if self.observe else np.zeros((n, 0), dtype=np.float32),
            reward=reward.astype(np.float32),
            terminated=just_reached | just_crashed,
            truncated=np.full(n, time_up) & ~(self.reached | self.crashed),
            info=info,
        )

    @property
    def seen_radius(self) -> float:
        """The radius the policy's geometry and reward use: the true one plus the safety margin."""
        return self.cfg.robot.radius + self.cfg.obs.safety_margin

    def sensed_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (N, 2) as the robots know them: the true ones plus
        ``obs.position_noise`` / ``obs.velocity_noise`` (Gaussian std). The noise of a step is
        drawn from a stream of the episode's seed and step number, not from a stream that runs on:
        the same in the geometry and the observation of a step, and nothing to save for an
        exact resume."""
        pos, vel = self.sim.positions, self.sim.velocities
        obs = self.cfg.obs
        if obs.position_noise == 0.0 and obs.velocity_noise == 0.0:
            return pos, vel
        rng = np.random.default_rng([int(self._layout_seed or 0), self.steps, SENSING_STREAM])
        return pos + rng.normal(0.0, obs.position_noise, pos.shape), vel + rng.normal(
            0.0, obs.velocity_noise, vel.shape
        )

    def observe_geometry(self) -> RVOpResult:
        """The RVOp geometry every robot sees in the current state (``compute_rvop``: per robot its
        nearest neighbours and obstacles, distances and RVOp vectors), with the robot radius the
        policy sees (true radius plus ``obs.safety_margin``). ``step`` and ``reset`` call it once;
        the benchmarks time it."""
        positions, velocities = self.sensed_states()
        return compute_rvop(
            positions,
            velocities,
            self.contours,
            robot_radius=self.seen_radius,
            sensing_range=self.cfg.obs.sensing_range,
            apex=self.cfg.obs.apex,
        )

    def observation(self) -> np.ndarray:
        """The observation vector (N, obs_dim) float32 of the current state, built from the geometry
        of the last ``reset``/``step``."""
        positions, velocities = self.sensed_states()
        return build_observation(
            self._rvop,
            positions=positions,
            headings=self.sim.headings,
            velocities=velocities,
            yaw_rates=self.sim.yaw_rates,
            goals=self.goals,
            cfg=self.cfg.obs,
        )
