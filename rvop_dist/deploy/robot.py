"""``RobotPolicy``: one robot's decentralised controller, from what that robot knows.

Per control step (run it at the rate it was trained at, ``RobotPolicy.control_hz``):

1. the 180-D observation, built by the training code itself (``rvop_dist.obs``: inflated
   contours, RVOp, robot-frame index map) from the robot's own state, its goal, the neighbours'
   states and goals (their communicated intent) and the static obstacles;
2. the exported actor's deterministic action tanh(mu): a body-frame velocity command / v_max;
3. opt-in (``safety=``): the safety filter (``rvop_dist.safety``) changes the command as little
   as keeps it clear of the sensed neighbours and obstacles, as ``eval --safety-filter`` does;
4. the training controller (``rvop_dist.sim.control``) turns it into wheel speeds; ``v`` and
   ``omega`` are the body twist those wheel speeds give on a differential drive.

Everything is in one world (map) frame: metres, radians (counter-clockwise, 0 along +x), m/s,
rad/s. Imports numpy and the pure-numpy parts of rvop_dist only: no MuJoCo, torch, Ray or YAML.

Bad inputs never become a command. A wrong shape (a wiring bug) raises ``BadInputError`` naming
the argument and the shape expected. A nan or inf in the own state, the goal, a neighbour or an
obstacle (a sensor or link glitch), an observation that overflows, or a non-finite network output
raises ``NonFiniteInputError`` naming the field, e.g. ``neighbours[2].vx is nan``; with
``on_bad_input="stop"`` ``act`` returns a stop command instead (zero wheel speeds, the message in
``Command.reason``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from rvop_dist.deploy.network import ActorNetwork, ExportFileError, exported_paths, load_exported
from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import Contours, static_contours
from rvop_dist.obs.observation import INDEX_MAP_VERSION, assemble_observation
from rvop_dist.obs.rvop import compute_rvop
from rvop_dist.safety import Neighbours, SafetyConfig, filter_action
from rvop_dist.scenes.validation import SceneError, check_obstacles
from rvop_dist.sim.control import differential_wheel_speeds

NEIGHBOUR_FIELDS = ("x", "y", "vx", "vy", "goal_x", "goal_y")
GOAL_FIELDS = ("x", "y")
CIRCLE_FIELDS, WALL_FIELDS, VERTEX_FIELDS = ("cx", "cy", "r"), ("x1", "y1", "x2", "y2"), ("x", "y")
ON_BAD_INPUT = ("raise", "stop")


class BadInputError(ValueError):
    """An input the policy cannot act on; the message names the argument or field."""


class NonFiniteInputError(BadInputError):
    """A nan or inf in an input, the observation or the network output: what ``on_bad_input="stop"``
    turns into a stop command (wrong shapes always raise)."""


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
    reason: str = ""  # why this is a stop command (on_bad_input="stop"); "" for a policy command
    filtered: bool = False  # the safety filter changed the policy's command (``action`` is the new one)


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
    """``RobotPolicy.load("policy.npz").act(own_state, goal, neighbours, obstacles) -> Command``.

    ``on_bad_input``: "raise" (default) raises ``NonFiniteInputError`` on a nan or inf; "stop"
    makes ``act`` return a stop command (zero wheel speeds) with the reason instead.
    ``safety``: the safety filter, off by default; True: with the settings the export recorded
    (``policy.json`` "safety"), or a ``SafetyConfig``. It sees the neighbours and obstacles given to
    ``act`` at the radius the policy was trained with, the nearest ``max_entities`` within
    ``sensing_range``.
    """

    def __init__(
        self,
        network: ActorNetwork,
        meta: dict[str, Any],
        *,
        on_bad_input: Literal["raise", "stop"] = "raise",
        safety: SafetyConfig | bool = False,
    ) -> None:
        if on_bad_input not in ON_BAD_INPUT:
            raise ValueError(f"on_bad_input {on_bad_input!r}: expected 'raise' or 'stop'")
        self.on_bad_input = on_bad_input
        self.safety = _safety_settings(safety, meta)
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
    def load(
        cls,
        path: str | Path,
        *,
        on_bad_input: Literal["raise", "stop"] = "raise",
        safety: SafetyConfig | bool = False,
    ) -> RobotPolicy:
        """From an export: ``policy.npz`` (or the ``.json`` / ``.onnx`` beside it)."""
        network, meta = load_exported(path)
        try:
            return cls(network, meta, on_bad_input=on_bad_input, safety=safety)
        except (KeyError, TypeError) as err:  # a field the runtime needs is missing or malformed
            raise ExportFileError(
                f"{exported_paths(path)[1]}: field {err} is missing or malformed "
                "(export again with rvop-dist export)"
            ) from None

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
        obstacles: the static map; contours are rebuilt (and the obstacles checked) only when
        another object is passed.
        Raises ``BadInputError`` / ``NonFiniteInputError`` (module docstring).
        """
        own = _vector(own_state, "own_state", OwnState._fields)
        goal_xy = _vector(goal, "goal", GOAL_FIELDS)
        others = _table(neighbours, "neighbours", NEIGHBOUR_FIELDS, rows="K")
        if obstacles is not self._obstacles:
            self._contours = static_contours(_checked_obstacles(obstacles), self.seen_radius)
            self._obstacles = obstacles  # only once checked: a refused map is checked again next call
        positions = np.concatenate([own[None, :2], others[:, 0:2]])
        velocities = np.concatenate([own[None, 3:5], others[:, 2:4]])
        goals = np.concatenate([goal_xy[None], others[:, 4:6]])
        # finite inputs can still overflow (e.g. positions near 1e308): numpy's warning is silenced
        # here because the check below raises with the field that overflowed
        with np.errstate(over="ignore", invalid="ignore"):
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
        bad = np.flatnonzero(~np.isfinite(obs[0]))
        if bad.size:
            raise NonFiniteInputError(
                f"observation[{bad[0]}] is {obs[0, bad[0]]} from finite inputs (values too large?)"
            )
        return obs[0]

    def command(self, action: npt.ArrayLike) -> Command:
        """Policy action (2,) in [-1, 1] -> wheel speeds and twist, with the training controller."""
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (2,):
            raise BadInputError(f"action: expected shape (2,), got {action.shape}")
        if not np.isfinite(action).all():
            raise NonFiniteInputError(f"action {action.tolist()} is not finite")
        return self._wheels(action.astype(np.float64), action)

    def safe_action(
        self,
        action: npt.ArrayLike,
        own_state: OwnState | Sequence[float],
        neighbours: npt.ArrayLike = (),
        parked: npt.ArrayLike | None = None,
    ) -> tuple[npt.NDArray[np.float64], bool]:
        """(the action the safety filter lets through (float64), whether it changed it), for the
        contours of the obstacles last given to ``observe``; ``parked``: (K,) bool, neighbours at
        their goal (they take no part in the avoidance). Needs ``safety``."""
        if self.safety is None:
            raise ValueError("safe_action needs RobotPolicy(safety=...)")
        own = _vector(own_state, "own_state", OwnState._fields)
        others = _table(neighbours, "neighbours", NEIGHBOUR_FIELDS, rows="K")
        reciprocal = None
        if parked is not None:
            flags = np.asarray(parked, dtype=bool)
            if flags.shape != (len(others),):
                raise BadInputError(f"parked: expected shape ({len(others)},), got {flags.shape}")
            reciprocal = ~flags
        new, result = filter_action(
            np.asarray(action, dtype=np.float64),
            float(own[2]),
            own[:2],
            own[3:5],
            radius=self.seen_radius,
            max_speed=self.robot.max_speed,
            neighbours=Neighbours(others[:, 0:2], others[:, 2:4], self.seen_radius, reciprocal),
            contours=self._contours,
            config=self.safety,
            max_neighbours=self.max_entities,
            sensing_range=self.sensing_range,
        )
        return np.asarray(new, dtype=np.float64), result.changed

    def _wheels(
        self, executed: npt.NDArray[np.float64], action: npt.ArrayLike, filtered: bool = False
    ) -> Command:
        r = self.robot
        velocity = np.clip(executed, -1.0, 1.0) * r.max_speed  # as MultiRobotEnv.step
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
        if not np.isfinite([v, omega, left, right]).all():  # cannot happen for a finite action: a last guard
            raise NonFiniteInputError(
                f"the controller gave wheel speeds {left}, {right} for action {executed.tolist()}"
            )
        return Command(
            float(v), float(omega), float(left), float(right), np.asarray(action, np.float32), "", filtered
        )

    def act(
        self,
        own_state: OwnState | Sequence[float],
        goal: Sequence[float],
        neighbours: npt.ArrayLike = (),
        obstacles: Obstacles | None = None,
        *,
        parked: npt.ArrayLike | None = None,
    ) -> Command:
        """One control step: observation -> tanh(mu) -> [safety filter] -> wheel speeds (arguments as
        ``observe``; ``parked`` as ``safe_action``, used by the filter only).

        A nan or inf anywhere raises, or with ``on_bad_input="stop"`` gives ``stop_command(reason)``.
        """
        try:
            action = self.network(self.observe(own_state, goal, neighbours, obstacles))
            if not np.isfinite(action).all():
                raise NonFiniteInputError(f"network output {np.asarray(action).tolist()} is not finite")
            if self.safety is None:
                return self.command(action)
            command = self.command(action)  # checks the action
            executed, changed = self.safe_action(action, own_state, neighbours, parked)
            return self._wheels(executed, executed, changed) if changed else command
        except NonFiniteInputError as err:
            if self.on_bad_input == "raise":
                raise
            return stop_command(str(err))


def _safety_settings(safety: SafetyConfig | bool, meta: dict[str, Any]) -> SafetyConfig | None:
    """The filter's settings: None (off), the export's (True) or the ones given."""
    if safety is False:
        return None
    if safety is True:
        recorded = meta.get("safety") or {}  # exports before the filter: its defaults
        return SafetyConfig(**{k: recorded[k] for k in SafetyConfig.__dataclass_fields__ if k in recorded})
    if not isinstance(safety, SafetyConfig):
        raise TypeError(f"safety: expected True, False or a SafetyConfig, got {type(safety).__name__}")
    return safety


def stop_command(reason: str) -> Command:
    """Zero wheel speeds: the robot brakes to a stop instead of acting on numbers it cannot trust."""
    return Command(0.0, 0.0, 0.0, 0.0, np.zeros(2, np.float32), reason)


def _array(value: Any, name: str, expected: str) -> npt.NDArray[np.float64]:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # ragged lists, strings, None
        raise BadInputError(
            f"{name}: expected {expected}, got {type(value).__name__} {value!r:.60}"
        ) from None


def _vector(value: Any, name: str, fields: Sequence[str]) -> npt.NDArray[np.float64]:
    """One record of ``fields`` as a float64 vector; the shape and every value checked."""
    expected = f"{len(fields)} numbers ({', '.join(fields)})"
    out = _array(value, name, expected)
    if out.shape != (len(fields),):
        raise BadInputError(f"{name}: expected {expected}, got shape {out.shape}")
    _check_finite(out[None], fields, lambda i, field: f"{name}.{field}")
    return out


def _table(value: Any, name: str, fields: Sequence[str], *, rows: str) -> npt.NDArray[np.float64]:
    """(rows, len(fields)) float64: never reshaped, so a wrong width cannot shift fields into
    other rows; an empty sequence is zero rows."""
    expected = f"shape ({rows}, {len(fields)}) rows ({', '.join(fields)})"
    out = _array(value, name, expected)
    if out.shape == (0,):
        return np.zeros((0, len(fields)))
    if out.ndim != 2 or out.shape[1] != len(fields):
        raise BadInputError(f"{name}: expected {expected}, got {out.shape}")
    _check_finite(out, fields, lambda i, field: f"{name}[{i}].{field}")
    return out


def _check_finite(
    values: npt.NDArray[np.float64], fields: Sequence[str], where: Callable[[int, str], str]
) -> None:
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        i, j = (int(k) for k in bad[0])
        raise NonFiniteInputError(f"{where(i, fields[j])} is {values[i, j]}")


def _checked_obstacles(obstacles: Obstacles | None) -> Obstacles:
    """The map, every array's shape and value checked: a nan obstacle is refused, not dropped."""
    if obstacles is None:
        return Obstacles()
    if not isinstance(obstacles, Obstacles):
        raise BadInputError(
            f"obstacles: expected an Obstacles (rvop_dist.layout) or None, got {type(obstacles).__name__}"
        )
    polygons = obstacles.polygons
    if not isinstance(polygons, (tuple, list)):
        raise BadInputError(
            f"obstacles.polygons: expected a tuple of (k, 2) arrays, got {type(polygons).__name__}"
        )
    checked = Obstacles(
        circles=_table(obstacles.circles, "obstacles.circles", CIRCLE_FIELDS, rows="N"),
        polygons=tuple(
            _table(p, f"obstacles.polygons[{k}]", VERTEX_FIELDS, rows="k") for k, p in enumerate(polygons)
        ),
        walls=_table(obstacles.walls, "obstacles.walls", WALL_FIELDS, rows="N"),
    )
    try:  # the rules a scene file's obstacles obey: a negative radius or a clockwise polygon is
        check_obstacles(checked)  # refused, not turned into a contour that changes the command
    except SceneError as err:
        raise BadInputError(f"obstacles: {err}") from None
    return checked
