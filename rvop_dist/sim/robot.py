"""One differential-drive robot in an ``mujoco.MjSpec`` and its integer indices (docs/research/physics.md).

Robot frame: origin on the floor under the body centre, x forward, y left, z up.

Parts (MuJoCo sizes, robot frame):

* root body ``robot<i>`` with a freejoint, placed at (x0, y0, 0) with yaw θ0;
* ``shell``: cylinder radius ``RobotConfig.radius`` (0.20), half-height 0.10, centre z 0.12,
  contact bit 1 (shells touch shells and obstacles), friction 0.1 / 0.005 / 0.0001;
* two wheels: cylinders radius ``wheel_radius`` (0.04), half-width 0.005, at
  y = ±wheel_separation/2, z = wheel_radius, on hinges with damping ``wheel_damping``;
  contact bit 2 (floor only), friction 1 / 0.005 / 0.0001. The hinge axes are chosen so that
  a positive joint speed drives the robot forward for both wheels;
* two casters: spheres radius 0.01 at x = ±0.14, z = 0.01, on ball joints (``caster="ball"``)
  or welded to the root with a frictionless contact (``caster="fixed"``: fewer DOFs, cheaper);
* optional point mass ``added_mass`` 0.05 m above the origin (no contact);
* velocity servos ``kv = servo_kv`` on both wheels (force = kv·(ctrl − q̇), no limits).

Masses come from MuJoCo's default density 1000 kg/m³ (≈25.24 kg per robot).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from rvop_dist.config import RobotConfig

IntArray = npt.NDArray[np.int64]

SHELL_BIT = 1  # shells <-> shells and obstacles
FLOOR_BIT = 2  # wheels and casters <-> floor
SHELL_HALF_HEIGHT = 0.10
SHELL_CENTRE_Z = 0.12
WHEEL_HALF_WIDTH = 0.005
CASTER_RADIUS = 0.01
CASTER_X = 0.14
ADDED_MASS_Z = 0.05
SHELL_FRICTION = (0.1, 0.005, 0.0001)
FLOOR_FRICTION = (1.0, 0.005, 0.0001)

_SIN45 = float(np.sqrt(0.5))


def robot_name(index: int) -> str:
    return f"robot{index}"


def add_robot(spec: mujoco.MjSpec, index: int, *, robot: RobotConfig, caster: str) -> None:
    """Add robot ``index`` (root body, geoms, joints, two wheel servos) to ``spec``.

    The root sits at the world origin; ``Simulator.reset`` writes the start pose into qpos.
    Element names are ``robot<i>/<part>``; ``RobotIndex.resolve`` looks them up after compiling.
    """
    name = robot_name(index)
    root = spec.worldbody.add_body(name=name)
    root.add_freejoint(name=f"{name}/root")
    root.add_geom(
        name=f"{name}/shell",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[robot.radius, SHELL_HALF_HEIGHT, 0.0],
        pos=[0.0, 0.0, SHELL_CENTRE_Z],
        contype=SHELL_BIT,
        conaffinity=SHELL_BIT,
        friction=list(SHELL_FRICTION),
        rgba=[0.2, 0.4, 0.9, 1.0],
    )
    half_track = robot.wheel_separation / 2
    # Wheel body rotated ±90° about x so its local z (the cylinder axis) lies along ∓y; the hinge
    # axis (0, 0, ∓1) then points along +y in the robot frame for both wheels, so q̇ > 0 rolls forward.
    for side, y, sign in (("left", half_track, 1.0), ("right", -half_track, -1.0)):
        wheel = root.add_body(
            name=f"{name}/{side}_wheel",
            pos=[0.0, y, robot.wheel_radius],
            quat=[_SIN45, sign * _SIN45, 0.0, 0.0],
        )
        wheel.add_joint(
            name=f"{name}/{side}_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, -sign],
            damping=robot.wheel_damping,
        )
        wheel.add_geom(
            name=f"{name}/{side}_wheel",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[robot.wheel_radius, WHEEL_HALF_WIDTH, 0.0],
            contype=FLOOR_BIT,
            conaffinity=FLOOR_BIT,
            friction=list(FLOOR_FRICTION),
            rgba=[0.1, 0.1, 0.1, 1.0],
        )
        actuator = spec.add_actuator(
            name=f"{name}/{side}_servo",
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            target=f"{name}/{side}_hinge",
        )
        actuator.set_to_velocity(kv=robot.servo_kv)
    for part, x in (("front", CASTER_X), ("back", -CASTER_X)):
        _add_caster(root, f"{name}/{part}_caster", x, caster)
    if robot.added_mass > 0:
        root.add_geom(
            name=f"{name}/added_mass",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.01, 0.0, 0.0],
            pos=[0.0, 0.0, ADDED_MASS_Z],
            mass=robot.added_mass,
            contype=0,
            conaffinity=0,
            group=3,
        )


def _add_caster(root: mujoco.MjsBody, name: str, x: float, caster: str) -> None:
    geom_args = dict(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[CASTER_RADIUS, 0.0, 0.0],
        contype=FLOOR_BIT,
        conaffinity=FLOOR_BIT,
        rgba=[0.5, 0.5, 0.5, 1.0],
    )
    if caster == "ball":
        body = root.add_body(name=name, pos=[x, 0.0, CASTER_RADIUS])
        body.add_joint(name=f"{name}_ball", type=mujoco.mjtJoint.mjJNT_BALL)
        body.add_geom(**geom_args, friction=list(FLOOR_FRICTION))
    elif caster == "fixed":
        # Welded sphere: priority 1 makes MuJoCo use this geom's condim=1 (frictionless normal
        # contact) instead of the floor's friction, so the caster slides like a free ball.
        root.add_geom(**geom_args, pos=[x, 0.0, CASTER_RADIUS], condim=1, priority=1)
    else:
        raise ValueError(f"unknown caster mode {caster!r} (expected 'ball' or 'fixed')")


@dataclass(frozen=True)
class RobotIndex:
    """Integer indices of every robot's state in a compiled model, resolved once.

    qpos_adr, qvel_adr: (N,) start of each freejoint in qpos (x y z qw qx qy qz) and qvel
                        (vx vy vz world frame, wx wy wz body frame).
    ctrl:               (N, 2) actuator ids [left, right].
    shell_geom:         (N,) geom id of each shell.
    body:               (N,) root body ids.
    """

    qpos_adr: IntArray
    qvel_adr: IntArray
    ctrl: IntArray
    shell_geom: IntArray
    body: IntArray

    @property
    def num_robots(self) -> int:
        return len(self.body)

    @staticmethod
    def resolve(model: mujoco.MjModel, num_robots: int) -> RobotIndex:
        """Look up names of robots ``0..num_robots-1``; a missing name raises ``KeyError``."""

        def ids(kind: mujoco.mjtObj, fmt: str) -> IntArray:
            names = [fmt.format(robot_name(i)) for i in range(num_robots)]
            out = np.array([mujoco.mj_name2id(model, kind, name) for name in names])
            if (out < 0).any():
                raise KeyError(f"model lacks {fmt.format(robot_name(int(np.argmin(out))))}")
            return out.astype(np.int64).reshape(num_robots)

        root = ids(mujoco.mjtObj.mjOBJ_JOINT, "{}/root")
        left = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, "{}/left_servo")
        right = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, "{}/right_servo")
        return RobotIndex(
            qpos_adr=model.jnt_qposadr[root].astype(np.int64),
            qvel_adr=model.jnt_dofadr[root].astype(np.int64),
            ctrl=np.stack([left, right], axis=1),
            shell_geom=ids(mujoco.mjtObj.mjOBJ_GEOM, "{}/shell"),
            body=ids(mujoco.mjtObj.mjOBJ_BODY, "{}"),
        )
