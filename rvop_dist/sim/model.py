"""Build one MuJoCo model for N robots plus static obstacles, and cache compiled models.

World frame: metres, z up, floor at z = 0 (a 40 m × 40 m plane, contact bit 2).

Obstacles are 0.5 m tall static geoms centred at z = 0.25, contact bit 1, each in its
own jointless (static) body:

* circle ``[cx, cy, r]`` -> cylinder radius r;
* convex polygon (k, 2) CCW vertices -> a *solid* convex prism: a mesh geom of the polygon
  extruded over z ∈ [0, 0.5] (MuJoCo collides with its convex hull). The original code used a
  hollow ring of 5 µm boxes; a solid prism cannot be tunnelled into;
* wall ``[x1, y1, x2, y2]`` -> box of half-length |p2 − p1|/2, half-height 0.25 and
  half-thickness ``WALL_HALF_THICKNESS`` = 0.01 m, centred on the segment (so the physical wall
  surface is 1 cm off the zero-thickness segment that the observation uses; 5 µm in the original
  made thin-wall tunnelling possible at 2 ms steps).

Build once, reset by writing: an obstacle's *shape* (cylinder radius, polygon vertices relative
to their mean, wall length) and the number of robots form the structural signature of a model.
Positions and orientations of obstacles are written into ``model.body_pos``/``body_quat`` of
their static bodies at every reset (``place_obstacles``), so a new layout with the same
signature reuses the compiled model (``ModelCache``).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from rvop_dist.config import PhysicsConfig, RobotConfig
from rvop_dist.layout import OBSTACLE_HEIGHT, Obstacles
from rvop_dist.sim.robot import FLOOR_BIT, FLOOR_FRICTION, SHELL_BIT, SHELL_FRICTION, RobotIndex, add_robot

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

WALL_HALF_THICKNESS = 0.01  # m, see module docstring
FLOOR_HALF_SIZE = 20.0  # m (40 m × 40 m floor)
SIGNATURE_DECIMALS = 9  # shapes equal to 1 nm share a compiled model
_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}


def obstacle_signature(obstacles: Obstacles) -> tuple:
    """Hashable structure of ``obstacles``: everything except where they are.

    (circle radii, polygon vertices relative to their mean, wall lengths), rounded to
    ``SIGNATURE_DECIMALS``. A polygon's orientation is part of its shape.
    """
    radii = tuple(np.round(np.asarray(obstacles.circles, float).reshape(-1, 3)[:, 2], SIGNATURE_DECIMALS))
    shapes = tuple(
        tuple(map(tuple, np.round(poly - poly.mean(axis=0), SIGNATURE_DECIMALS)))
        for poly in (np.asarray(p, float) for p in obstacles.polygons)
    )
    walls = np.asarray(obstacles.walls, float).reshape(-1, 4)
    length = np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1])
    lengths = tuple(np.round(length, SIGNATURE_DECIMALS))
    return (tuple(map(float, radii)), shapes, tuple(map(float, lengths)))


def obstacle_poses(obstacles: Obstacles) -> tuple[FloatArray, FloatArray]:
    """World poses of the obstacle geoms in build order (circles, polygons, walls).

    Returns centres (M, 3) in metres (z = half the obstacle height) and yaws (M,) in radians
    (0 for circles and polygons; the segment direction for walls).
    """
    circles = np.asarray(obstacles.circles, float).reshape(-1, 3)
    walls = np.asarray(obstacles.walls, float).reshape(-1, 4)
    polys = np.array([np.asarray(p, float).mean(axis=0) for p in obstacles.polygons]).reshape(-1, 2)
    wall_mid = (walls[:, :2] + walls[:, 2:]) / 2
    xy = np.concatenate([circles[:, :2], polys, wall_mid])
    centres = np.concatenate([xy, np.full((len(xy), 1), OBSTACLE_HEIGHT / 2)], axis=1)
    wall_yaw = np.arctan2(walls[:, 3] - walls[:, 1], walls[:, 2] - walls[:, 0])
    yaws = np.concatenate([np.zeros(len(circles) + len(polys)), wall_yaw])
    return centres, yaws


@dataclass(frozen=True)
class CompiledScene:
    """A compiled model and the indices needed to reset and read it.

    obstacle_body: (M,) ids of the static (jointless) bodies holding one obstacle geom each,
                   build order (circles, polygons, walls).
    obstacle_geom: (M,) the geoms, same order.
    signature:     (num robots, ``obstacle_signature``), the cache key.
    """

    model: mujoco.MjModel
    robots: RobotIndex
    obstacle_body: IntArray
    obstacle_geom: IntArray
    signature: tuple


def build_model(
    num_robots: int, obstacles: Obstacles, *, robot: RobotConfig, physics: PhysicsConfig
) -> CompiledScene:
    """Compile a scene with ``num_robots`` robots and obstacles shaped like ``obstacles``.

    Obstacle geoms are built at the origin; call ``place_obstacles`` to move them.
    """
    spec = mujoco.MjSpec()
    spec.modelname = f"rvop_{num_robots}robots"
    spec.option.timestep = physics.timestep
    spec.option.integrator = _INTEGRATORS[physics.integrator]
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[FLOOR_HALF_SIZE, FLOOR_HALF_SIZE, 0.1],
        # Bit 2 only: unlike the original (conaffinity 1) the floor never even tests against shells,
        # which hover 2 cm above it; nothing changes unless a robot tips over.
        contype=FLOOR_BIT,
        conaffinity=FLOOR_BIT,
        friction=list(FLOOR_FRICTION),
        rgba=[0.8, 0.8, 0.8, 1.0],
    )
    spec.worldbody.add_light(
        name="sun", pos=[0.0, 0.0, 20.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    spec.worldbody.add_camera(name="top", pos=[0.0, 0.0, 20.0])
    for i in range(num_robots):
        add_robot(spec, i, robot=robot, caster=physics.caster)
    names = _add_obstacles(spec, obstacles)
    model = spec.compile()
    body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names], np.int64)
    geom_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names], np.int64)
    return CompiledScene(
        model=model,
        robots=RobotIndex.resolve(model, num_robots),
        obstacle_body=body_ids.reshape(-1),
        obstacle_geom=geom_ids.reshape(-1),
        signature=(num_robots, obstacle_signature(obstacles)),
    )


def _add_obstacles(spec: mujoco.MjSpec, obstacles: Obstacles) -> list[str]:
    """Add one static body + geom per obstacle, all at the origin; returns their names.

    Each obstacle gets its own jointless body (rather than a geom of the world body) because
    MuJoCo precomputes a bounding-volume hierarchy over a body's geoms at compile time: moving
    world-body geoms later would leave that hierarchy stale and contacts would be missed. A
    static body's pose is read from ``model.body_pos``/``body_quat`` at every step.
    """
    half_h = OBSTACLE_HEIGHT / 2
    common = dict(
        contype=SHELL_BIT, conaffinity=SHELL_BIT, friction=list(SHELL_FRICTION), rgba=[0.9, 0.15, 0.1, 1.0]
    )
    names: list[str] = []

    def add(name: str, **geom) -> None:
        names.append(name)
        spec.worldbody.add_body(name=name).add_geom(name=name, **geom, **common)

    for k, (_, _, r) in enumerate(np.asarray(obstacles.circles, float).reshape(-1, 3)):
        add(f"circle{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, half_h, 0.0])
    for k, poly in enumerate(obstacles.polygons):
        rel = np.asarray(poly, float) - np.asarray(poly, float).mean(axis=0)
        bottom, top = np.c_[rel, np.full(len(rel), -half_h)], np.c_[rel, np.full(len(rel), half_h)]
        spec.add_mesh(name=f"polygon{k}_mesh", uservert=np.concatenate([bottom, top]).ravel().tolist())
        # MuJoCo recentres the mesh on its centre of mass and adjusts the geom's pose inside the body
        add(f"polygon{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"polygon{k}_mesh")
    for k, (x1, y1, x2, y2) in enumerate(np.asarray(obstacles.walls, float).reshape(-1, 4)):
        half_len = np.hypot(x2 - x1, y2 - y1) / 2
        add(f"wall{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half_len, WALL_HALF_THICKNESS, half_h])
    return names


def place_obstacles(scene: CompiledScene, obstacles: Obstacles) -> None:
    """Write the obstacles' world poses into ``scene.model`` (their static bodies).

    ``obstacles`` must have ``scene``'s signature. Call ``mj_forward`` afterwards so that
    ``data.geom_xpos`` follows.
    """
    if len(scene.obstacle_body) == 0:
        return
    centres, yaws = obstacle_poses(obstacles)
    zeros = np.zeros_like(yaws)
    scene.model.body_pos[scene.obstacle_body] = centres
    quats = np.stack([np.cos(yaws / 2), zeros, zeros, np.sin(yaws / 2)], axis=1)  # yaw about z
    scene.model.body_quat[scene.obstacle_body] = quats


class ModelCache:
    """Least-recently-used cache of compiled scenes keyed by (num robots, obstacle signature).

    One cache per robot/physics configuration. ``compiles`` counts actual compilations.
    """

    def __init__(self, *, robot: RobotConfig, physics: PhysicsConfig, max_size: int = 4) -> None:
        if max_size < 1:
            raise ValueError("max_size must be >= 1")
        self.robot = robot
        self.physics = physics
        self.max_size = max_size
        self.compiles = 0
        self._scenes: OrderedDict[tuple, CompiledScene] = OrderedDict()

    def get(self, num_robots: int, obstacles: Obstacles) -> CompiledScene:
        """The compiled scene for this structure (compiled on a miss), obstacles not yet placed."""
        key = (num_robots, obstacle_signature(obstacles))
        scene = self._scenes.get(key)
        if scene is None:
            scene = build_model(num_robots, obstacles, robot=self.robot, physics=self.physics)
            self.compiles += 1
            self._scenes[key] = scene
            if len(self._scenes) > self.max_size:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(key)
        return scene

    def __len__(self) -> int:
        return len(self._scenes)
