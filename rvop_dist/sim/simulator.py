"""The MuJoCo multi-robot simulator: reset to a layout, step with body-frame commands, read state.

World frame: metres, radians, z up. Per-step code is vectorised over robots with index
arrays resolved when a model is built (``RobotIndex``); the compiled model is reused across
episodes whose layouts share a structure (``ModelCache``).
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt

from rvop_dist.config import ConfigError, EnvConfig, control_steps
from rvop_dist.layout import SceneLayout
from rvop_dist.sim.control import wheel_targets
from rvop_dist.sim.model import CompiledScene, ModelCache, place_obstacles

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


CONTACT_CHECK_STEPS = 5  # physics steps between contact checks within a control period


class Simulator:
    """N differential-drive robots among static obstacles.

    Usage: ``sim = Simulator(env_cfg); sim.reset(layout); sim.step(commands, active)``.
    ``model`` / ``data`` are the current MuJoCo objects (they change only when a layout with a
    new structure arrives).
    """

    def __init__(self, env: EnvConfig, *, cache_size: int = 4) -> None:
        self.robot_cfg = env.robot
        self.control_cfg = env.control
        self.physics_cfg = env.physics
        self.cache = ModelCache(robot=env.robot, physics=env.physics, max_size=cache_size)
        # Never round: an EnvConfig built without validation must not run another rate than it says.
        steps, problem = control_steps(env.control.hz, env.physics.timestep)
        if problem:
            raise ConfigError(f"env.control.hz: {problem}")
        self._steps_per_control = steps
        self._scene: CompiledScene | None = None
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None

    # ------------------------------------------------------------------ episode control

    def reset(self, layout: SceneLayout) -> None:
        """Put the robots at rest at ``layout.starts`` with ``layout.headings``; place obstacles."""
        n = layout.num_robots
        scene = self.cache.get(n, layout.obstacles)
        model = scene.model
        if model is not self.model:
            # A different structure: a fresh MjData (cheap next to a compile); same model: reuse.
            self.data = mujoco.MjData(model)
            self._geom_owner = _geom_owner(scene)
        self._scene, self.model = scene, model
        data = self._live
        idx = scene.robots
        self._qpos_xy = idx.qpos_adr[:, None] + np.arange(2)
        self._qpos_quat = idx.qpos_adr[:, None] + np.arange(3, 7)
        self._qvel_xy = idx.qvel_adr[:, None] + np.arange(2)
        self._qvel_yaw = idx.qvel_adr + 5
        self.ctrl_index = idx.ctrl  # (N, 2) positions in data.ctrl of each robot's left, right wheel

        place_obstacles(scene, layout.obstacles)
        mujoco.mj_resetData(model, data)  # qpos0: every robot at the origin, unit quaternions
        starts = np.asarray(layout.starts, float).reshape(n, 2)
        yaw = np.asarray(layout.headings, float).reshape(n)
        data.qpos[self._qpos_xy] = starts
        data.qpos[idx.qpos_adr + 2] = 0.0  # wheels and casters touch the floor at root z = 0
        data.qpos[self._qpos_quat] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
        data.qvel[:] = 0.0
        data.ctrl[:] = 0.0
        self._delayed = np.zeros((self.control_cfg.action_delay_steps, n, 2))
        self._delay_head = 0
        mujoco.mj_forward(model, data)
        self._hit_robot, self._hit_obstacle = self.current_contacts()

    def step(self, commands: FloatArray, active: BoolArray) -> None:
        """Advance one control period with body-frame velocity commands (N, 2) in m/s.

        Wheel targets are computed once: re-applying the body-frame command with the current
        heading yields the same targets throughout the period. Robots with
        ``active`` False get zero targets. With ``action_delay_steps = k`` the command applied
        is the one passed k calls earlier (zeros during the first k calls of an episode).
        """
        if self.data is None:
            raise RuntimeError("call reset() before step()")
        commands = np.asarray(commands, dtype=np.float64).reshape(-1, 2)
        if len(self._delayed):
            applied = self._delayed[self._delay_head].copy()
            self._delayed[self._delay_head] = commands
            self._delay_head = (self._delay_head + 1) % len(self._delayed)
        else:
            applied = commands
        self._advance(wheel_targets(applied, robot=self.robot_cfg, control=self.control_cfg), active)

    def step_wheels(self, wheel_speeds: FloatArray, active: BoolArray) -> None:
        """Advance one control period with wheel speed set-points (N, 2) [left, right] in rad/s,
        as a robot's own controller gives them (``rvop_dist.deploy``: what a ROS 2 node's cmd_vel
        twist is on its wheels). ``step`` is this with the training controller's wheel speeds."""
        if self.data is None:
            raise RuntimeError("call reset() before step_wheels()")
        speeds = np.asarray(wheel_speeds, dtype=np.float64).reshape(-1, 2)
        self._advance(self.robot_cfg.servo_gain * speeds, active)

    def _advance(self, targets: FloatArray, active: BoolArray) -> None:
        assert self.data is not None
        targets = np.array(targets, dtype=np.float64)
        targets[~np.asarray(active, dtype=bool)] = 0.0
        self.data.ctrl[self.ctrl_index] = targets
        # Contacts are sampled after every sub-block of physics steps (10 ms at the default
        # timestep), not only at the end of the period: a brief bump in between is still a collision.
        n = self.num_robots
        self._hit_robot = np.zeros((n, n), dtype=bool)
        self._hit_obstacle = np.zeros(n, dtype=bool)
        remaining = self._steps_per_control
        while remaining > 0:
            block = min(CONTACT_CHECK_STEPS, remaining)
            mujoco.mj_step(self.model, self.data, nstep=block)
            remaining -= block
            robot_robot, robot_obstacle = self.current_contacts()
            self._hit_robot |= robot_robot
            self._hit_obstacle |= robot_obstacle

    # ------------------------------------------------------------------ save and restore

    # Everything mj_step reads that is not rebuilt from the model: time, qpos, qvel, act, the
    # solver's warm start, controls and applied forces (MuJoCo's "integration" state).
    _STATE = mujoco.mjtState.mjSTATE_INTEGRATION

    def get_state(self) -> dict[str, np.ndarray]:
        """The episode's full physical state (after ``reset`` to the same layout, ``set_state``
        continues it bit for bit): MuJoCo's integration state, the command delay line and the
        contacts of the last step."""
        data = self._live
        state = np.empty(mujoco.mj_stateSize(self.model, self._STATE))
        mujoco.mj_getState(self.model, data, state, self._STATE)
        return {
            "mujoco": state,
            "delayed": self._delayed.copy(),
            "delay_head": np.array(self._delay_head),
            "hit_robot": self._hit_robot.copy(),
            "hit_obstacle": self._hit_obstacle.copy(),
        }

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a ``get_state()`` taken in an episode of the layout this one was reset to."""
        data = self._live
        saved = np.asarray(state["mujoco"], dtype=np.float64)
        if saved.shape != (mujoco.mj_stateSize(self.model, self._STATE),):
            raise ValueError(f"simulator state of {saved.shape} values does not fit this scene's model")
        # No mj_forward: mj_step recomputes every derived quantity before it uses one, and the
        # robots' state is read from qpos/qvel, so the next step is the uninterrupted one.
        mujoco.mj_setState(self.model, data, saved, self._STATE)
        self._delayed = np.array(state["delayed"], dtype=np.float64)
        self._delay_head = int(state["delay_head"])
        self._hit_robot = np.array(state["hit_robot"], dtype=bool)
        self._hit_obstacle = np.array(state["hit_obstacle"], dtype=bool)

    # ------------------------------------------------------------------ state read-out

    @property
    def _live(self) -> mujoco.MjData:
        """The current MjData; only ``reset`` creates one."""
        if self.data is None:
            raise RuntimeError("call reset() before reading the simulation state")
        return self.data

    @property
    def physics_steps_per_control(self) -> int:
        return self._steps_per_control

    @property
    def num_robots(self) -> int:
        return 0 if self._scene is None else self._scene.robots.num_robots

    @property
    def positions(self) -> FloatArray:
        """(N, 2) world positions of the robot origins, m."""
        return self._live.qpos[self._qpos_xy]

    @property
    def headings(self) -> FloatArray:
        """(N,) yaw in (−π, π], rad, from the root quaternion (exact for any tilt)."""
        w, x, y, z = self._live.qpos[self._qpos_quat].T
        return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    @property
    def velocities(self) -> FloatArray:
        """(N, 2) world-frame linear velocities, m/s (freejoint qvel[0:2])."""
        return self._live.qvel[self._qvel_xy]

    @property
    def yaw_rates(self) -> FloatArray:
        """(N,) body-z angular velocities, rad/s (freejoint qvel[5], body frame; = world yaw rate upright)."""
        return self._live.qvel[self._qvel_yaw]

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return float(self._live.time)

    def contacts(self) -> tuple[BoolArray, BoolArray]:
        """Collisions at any contact check during the last ``step`` (see ``current_contacts``)."""
        return self._hit_robot.copy(), self._hit_obstacle.copy()

    def current_contacts(self) -> tuple[BoolArray, BoolArray]:
        """Current geometric collisions from MuJoCo's contact list.

        Returns ``robot_robot`` (N, N) bool, symmetric, False on the diagonal: shells i and j
        touch or interpenetrate (contact distance <= 0); and ``robot_obstacle`` (N,) bool:
        robot i's shell touches any static obstacle.
        """
        n = self.num_robots
        robot_robot = np.zeros((n, n), dtype=bool)
        robot_obstacle = np.zeros(n, dtype=bool)
        ncon = self._live.ncon
        if ncon == 0:
            return robot_robot, robot_obstacle
        geoms = self._live.contact.geom[:ncon]
        touching = self._live.contact.dist[:ncon] <= 0
        owner = self._geom_owner[geoms]  # (ncon, 2): robot id of a shell, -1 obstacle, -2 anything else
        both = touching & (owner[:, 0] >= 0) & (owner[:, 1] >= 0)
        robot_robot[owner[both, 0], owner[both, 1]] = True
        robot_robot |= robot_robot.T
        for mine, other in ((0, 1), (1, 0)):
            hit = touching & (owner[:, mine] >= 0) & (owner[:, other] == -1)
            robot_obstacle[owner[hit, mine]] = True
        return robot_robot, robot_obstacle


def _geom_owner(scene: CompiledScene) -> npt.NDArray[np.int64]:
    """(ngeom,) robot id for shell geoms, -1 for obstacle geoms, -2 for anything else."""
    owner = np.full(scene.model.ngeom, -2, dtype=np.int64)
    owner[scene.obstacle_geom] = -1
    owner[scene.robots.shell_geom] = np.arange(scene.robots.num_robots)
    return owner
