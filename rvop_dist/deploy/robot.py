"""``RobotPolicy``: one robot's decentralised controller, from what that robot knows.

Per control step (run it at the rate it was trained at, ``RobotPolicy.control_hz``):

1. the 180-D observation, built by the training code itself (``rvop_dist.obs``: inflated
   contours, RVOp, robot-frame index map) from the robot's own state, its goal, the neighbours'
   states and goals (their communicated intent) and the static obstacles;
2. the exported actor's deterministic action tanh(mu): a body-frame velocity command / v_max;
3. the training controller (``rvop_dist.sim.control``) turns it into wheel speeds; ``v`` and
   ``omega`` are the body twist those wheel speeds give on a differential drive.

Everything is in one world (map) frame: metres, radians (counter-clockwise, 0 along +x), m/s,
rad/s. Imports numpy and the pure-numpy parts of rvop_dist only: no MuJoCo, torch, Ray or YAML.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from rvop_dist.deploy.network import ActorNetwork, load_exported
from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import Contours, static_contours
from rvop_dist.obs.observation import INDEX_MAP_VERSION, assemble_observation
from rvop_dist.obs.rvop import compute_rvop
from rvop_dist.sim.control import differential_wheel_speeds

NEIGHBOUR_FIELDS = ("x", "y", "vx", "vy", "goal_x", "goal_y")


class OwnState(NamedTuple):
    """The robot's pose and velocity, world frame (odometry / localisation)."""

    x: float
    y: float
    heading: float  # yaw, rad
    vx: float  # world-frame linear velocity, m/s
    vy: float
    yaw_rate: float  # rad/s


class Command(NamedTuple):
    v: float  # forward speed of the commanded wheel speeds, m/s
    omega: float  # turn rate of the commanded wheel speeds, rad/s (counter-clockwise positive)
    wheel_left: float  # wheel speed set-points, rad/s (what the wheel velocity loop should track)
    wheel_right: float
    action: npt.NDArray[np.float32]  # (2,) the policy output: body-frame command / v_max, in [-1, 1]


@dataclass(frozen=True)
class RobotModel:
    """The robot and controller settings the policy was trained with (from the export's JSON)."""

    radius: float
    max_speed: float
    wheel_radius: float
    wheel_separation: float
    heading_tau: float
    wheel_formula: str

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> RobotModel:
        robot, control = meta["robot"], meta["control"]
        return cls(
            radius=float(robot["radius"]),
            max_speed=float(robot["max_speed"]),
            wheel_radius=float(robot["wheel_radius"]),
            wheel_separation=float(robot["wheel_separation"]),
            heading_tau=float(control["heading_tau"]),
            wheel_formula=str(control["wheel_formula"]),
        )


class RobotPolicy:
    """``RobotPolicy.load("policy.npz").act(own_state, goal, neighbours, obstacles) -> Command``."""

    def __init__(self, network: ActorNetwork, meta: dict[str, Any]) -> None:
        obs = meta["observation"]
        if obs["index_map_version"] != INDEX_MAP_VERSION:
            raise ValueError(
                f"policy observation index map version {obs['index_map_version']}, this runtime "
                f"builds version {INDEX_MAP_VERSION}: re-export with a matching rvop-dist"
            )
        self.network, self.meta = network, meta
        self.robot = RobotModel.from_metadata(meta)
        self.max_entities = int(obs["max_entities"])
        self.sensing_range = float(obs["sensing_range"])
        apex = obs["apex"]
        if apex not in ("rvo", "vo"):
            raise ValueError(f"policy observation.apex {apex!r}, expected 'rvo' or 'vo'")
        self.apex: Literal["rvo", "vo"] = apex
        # the radius the policy's geometry was trained with; exports before the margin existed have none
        self.seen_radius = self.robot.radius + float(obs.get("safety_margin", 0.0))
        self.control_hz = float(meta["control"]["hz"])
        if network.obs_dim != 4 + 11 * self.max_entities:
            raise ValueError(
                f"network takes obs_dim {network.obs_dim}, max_entities {self.max_entities} "
                f"gives {4 + 11 * self.max_entities}"
            )
        self._obstacles: Obstacles | None = None
        self._contours: Contours = static_contours(Obstacles(), self.seen_radius)

    @classmethod
    def load(cls, path: str | Path) -> RobotPolicy:
        """From an export: ``policy.npz`` (or the ``.json`` / ``.onnx`` beside it)."""
        return cls(*load_exported(path))

    def observe(
        self,
        own_state: OwnState | Sequence[float],
        goal: Sequence[float],
        neighbours: npt.ArrayLike = (),
        obstacles: Obstacles | None = None,
    ) -> npt.NDArray[np.float32]:
        """The (obs_dim,) float32 observation the network sees.

        own_state: ``OwnState`` or 6 numbers (x, y, heading, vx, vy, yaw_rate). goal: (x, y).
        neighbours: (K, 6) rows ``NEIGHBOUR_FIELDS`` = x, y, vx, vy, goal_x, goal_y of the other
        robots (any K, those beyond the sensing range are ignored; a robot parked at its goal is
        still a neighbour). Give them in a fixed order (e.g. by robot id): it breaks distance ties.
        obstacles: the static map; contours are rebuilt only when another object is passed.
        """
        own = np.asarray(own_state, dtype=np.float64).reshape(6)
        others = np.asarray(neighbours, dtype=np.float64).reshape(-1, 6)
        if obstacles is not self._obstacles:
            self._contours = static_contours(
                obstacles if obstacles is not None else Obstacles(), self.seen_radius
            )
            self._obstacles = obstacles
        positions = np.concatenate([own[None, :2], others[:, 0:2]])
        velocities = np.concatenate([own[None, 3:5], others[:, 2:4]])
        goals = np.concatenate([np.asarray(goal, dtype=np.float64).reshape(1, 2), others[:, 4:6]])
        # every robot in the list is an observer in compute_rvop; only row 0 (this robot) is kept
        rvop = compute_rvop(
            positions,
            velocities,
            self._contours,
            robot_radius=self.seen_radius,
            sensing_range=self.sensing_range,
            apex=self.apex,
        )
        headings = np.zeros(len(positions))
        headings[0] = own[2]
        yaw_rates = np.zeros(len(positions))
        yaw_rates[0] = own[5]
        obs = assemble_observation(
            rvop,
            positions=positions,
            headings=headings,
            velocities=velocities,
            yaw_rates=yaw_rates,
            goals=goals,
            max_entities=self.max_entities,
        )
        return obs[0]

    def command(self, action: npt.ArrayLike) -> Command:
        """Policy action (2,) in [-1, 1] -> wheel speeds and twist, with the training controller."""
        action = np.asarray(action, dtype=np.float32).reshape(2)
        r = self.robot
        velocity = np.clip(action.astype(np.float64), -1.0, 1.0) * r.max_speed  # as MultiRobotEnv.step
        left, right = differential_wheel_speeds(
            velocity[None],
            max_speed=r.max_speed,
            wheel_radius=r.wheel_radius,
            wheel_separation=r.wheel_separation,
            heading_tau=r.heading_tau,
            wheel_formula=r.wheel_formula,
        )[0]
        v = r.wheel_radius * (left + right) / 2.0
        omega = r.wheel_radius * (right - left) / r.wheel_separation
        return Command(float(v), float(omega), float(left), float(right), action)

    def act(
        self,
        own_state: OwnState | Sequence[float],
        goal: Sequence[float],
        neighbours: npt.ArrayLike = (),
        obstacles: Obstacles | None = None,
    ) -> Command:
        """One control step: observation -> tanh(mu) -> wheel speeds (arguments as ``observe``)."""
        return self.command(self.network(self.observe(own_state, goal, neighbours, obstacles)))
