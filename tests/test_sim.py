"""MuJoCo model, simulator and step response (rvop_dist/sim/)."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.config import ControlConfig, EnvConfig, PhysicsConfig, RobotConfig
from rvop_dist.layout import Obstacles, SceneLayout
from rvop_dist.sim.model import WALL_HALF_THICKNESS, build_model, obstacle_signature
from rvop_dist.sim.simulator import Simulator
from rvop_dist.sim.step_response import wheel_step

TRIANGLE = np.array([[0.25, 0.0], [-0.125, 0.2165], [-0.125, -0.2165]])


def obstacles(shift=(0.0, 0.0)) -> Obstacles:
    dx, dy = shift
    return Obstacles(
        circles=np.array([[3.0 + dx, 0.0 + dy, 0.125], [-3.0 + dx, 1.0 + dy, 0.3]]),
        polygons=(TRIANGLE + [0.0 + dx, 3.0 + dy],),
        walls=np.array([[-5.0 + dx, -4.0 + dy, 5.0 + dx, -4.0 + dy]]),
    )


def layout(starts, headings=None, obs=None) -> SceneLayout:
    starts = np.asarray(starts, float)
    headings = np.zeros(len(starts)) if headings is None else np.asarray(headings, float)
    return SceneLayout("test", starts, headings, -starts, obs if obs is not None else Obstacles())


def env(**control) -> EnvConfig:
    return EnvConfig(control=ControlConfig(**control))


# ----------------------------------------------------------------------------- model


def test_default_robot_mass_is_density_based():
    scene = build_model(2, Obstacles(), robot=RobotConfig(), physics=PhysicsConfig())
    np.testing.assert_allclose(scene.model.body_subtreemass[scene.robots.body], 25.24, atol=0.01)


@pytest.mark.parametrize("caster", ["ball", "fixed"])
def test_added_mass_and_caster_modes(caster):
    physics = PhysicsConfig(caster=caster)
    base = build_model(1, Obstacles(), robot=RobotConfig(), physics=physics).model
    heavy = build_model(1, Obstacles(), robot=RobotConfig(added_mass=2.0), physics=physics).model
    assert heavy.body_subtreemass[1] == pytest.approx(base.body_subtreemass[1] + 2.0)
    # freejoint 6 + two hinges + two ball casters 3 each (or none when welded)
    assert base.nv == (14 if caster == "ball" else 8)
    assert base.opt.timestep == 0.002 and base.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER


def test_contact_bits_separate_shells_from_floor_parts():
    model = build_model(1, obstacles(), robot=RobotConfig(), physics=PhysicsConfig()).model

    def bits(name):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        return model.geom_contype[gid], model.geom_conaffinity[gid]

    assert bits("robot0/shell") == (1, 1) and bits("circle0") == (1, 1) and bits("wall0") == (1, 1)
    assert bits("robot0/left_wheel") == (2, 2) and bits("robot0/front_caster") == (2, 2)
    assert bits("floor") == (2, 2)
    wall = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "wall0")
    np.testing.assert_allclose(model.geom_size[wall], [5.0, WALL_HALF_THICKNESS, 0.25])


def test_signature_ignores_position_but_not_shape():
    assert obstacle_signature(obstacles()) == obstacle_signature(obstacles((1.5, -2.0)))
    rotated = dataclasses.replace(obstacles(), polygons=(TRIANGLE[:, ::-1] * [1, -1],))
    assert obstacle_signature(rotated) != obstacle_signature(obstacles())


# ----------------------------------------------------------------------------- reset / cache


def test_second_reset_with_same_structure_reuses_model_and_places_everything():
    sim = Simulator(EnvConfig())
    sim.reset(layout([[0.0, 0.0], [1.0, 1.0]], obs=obstacles()))
    model = sim.model
    starts = np.array([[-1.0, 2.0], [2.0, -1.5]])
    sim.reset(layout(starts, headings=[0.5, -2.0], obs=obstacles((1.5, -2.0))))
    assert sim.cache.compiles == 1 and sim.model is model
    np.testing.assert_allclose(sim.positions, starts)
    np.testing.assert_allclose(sim.headings, [0.5, -2.0])

    def geom_xy(name):
        return sim.data.geom_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name), :2]

    np.testing.assert_allclose(geom_xy("circle1"), [-1.5, -1.0])
    np.testing.assert_allclose(geom_xy("wall0"), [1.5, -6.0])
    poly = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "polygon0")
    # mesh vertices in the world must be the translated triangle (MuJoCo recentres meshes)
    verts = model.mesh_vert[: model.mesh_vertnum[0]] @ sim.data.geom_xmat[poly].reshape(3, 3).T
    verts = verts + sim.data.geom_xpos[poly]
    top = verts[verts[:, 2] > 0.4, :2]
    expected = TRIANGLE + [1.5, 1.0]
    assert np.abs(top[:, None] - expected[None]).sum(-1).min(axis=0).max() < 1e-6
    assert sim.time == 0.0 and np.all(sim.velocities == 0)


def test_new_structure_recompiles_and_lru_keeps_old_one():
    sim = Simulator(EnvConfig(), cache_size=2)
    first = layout([[0.0, 0.0]], obs=obstacles())
    sim.reset(first)
    sim.reset(layout([[0.0, 0.0], [2.0, 0.0]], obs=obstacles()))  # more robots
    assert sim.cache.compiles == 2
    sim.reset(first)
    assert sim.cache.compiles == 2 and sim.num_robots == 1
    sim.reset(layout([[0.0, 0.0]]))  # no obstacles: third structure evicts the 2-robot one
    sim.reset(layout([[0.0, 0.0], [2.0, 0.0]], obs=obstacles()))
    assert sim.cache.compiles == 4 and len(sim.cache) == 2


@settings(max_examples=30, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), x=st.floats(-10, 10), y=st.floats(-10, 10))
def test_reset_pose_round_trips(yaw, x, y):
    sim = _shared_sim()
    sim.reset(layout([[x, y]], headings=[yaw]))
    np.testing.assert_allclose(sim.positions, [[x, y]], atol=1e-12)
    assert math.cos(sim.headings[0] - yaw) == pytest.approx(1.0)


_SIM: list[Simulator] = []


def _shared_sim() -> Simulator:
    if not _SIM:
        _SIM.append(Simulator(EnvConfig()))
    return _SIM[0]


# ----------------------------------------------------------------------------- stepping


def test_step_runs_one_control_period_and_drives_along_the_heading():
    sim = Simulator(env(hz=25.0))
    assert sim.physics_steps_per_control == 20
    heading = 0.7
    sim.reset(layout([[0.0, 0.0], [3.0, 3.0]], headings=[heading, 0.0]))
    for _ in range(25):
        sim.step(np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([True, False]))
    assert sim.time == pytest.approx(1.0)
    moved = sim.positions[0]
    assert np.linalg.norm(moved) > 0.6
    assert math.atan2(moved[1], moved[0]) == pytest.approx(heading, abs=0.02)
    np.testing.assert_allclose(sim.positions[1], [3.0, 3.0], atol=1e-3)  # inactive: zero targets
    v = sim.velocities[0]
    assert math.atan2(v[1], v[0]) == pytest.approx(heading, abs=0.02) and np.linalg.norm(v) > 0.9


def test_turn_command_turns_counter_clockwise():
    sim = Simulator(env(hz=10.0))
    sim.reset(layout([[0.0, 0.0]]))
    for _ in range(3):
        sim.step(np.array([[0.0, 1.0]]), np.array([True]))
    assert sim.yaw_rates[0] > 1.0 and sim.headings[0] > 0.2


def test_action_delay_applies_the_command_k_steps_late():
    sim = Simulator(env(action_delay_steps=2))
    sim.reset(layout([[0.0, 0.0]]))
    first, second = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    on = np.array([True])
    sim.step(first, on)
    sim.step(second, on)
    np.testing.assert_array_equal(sim.data.ctrl, 0.0)
    sim.step(np.zeros((1, 2)), on)
    np.testing.assert_allclose(sim.data.ctrl, [175.0, 175.0])
    sim.step(np.zeros((1, 2)), on)
    assert sim.data.ctrl[1] > 0 > sim.data.ctrl[0]  # the turn command, two steps late
    sim.reset(layout([[0.0, 0.0]]))  # the delay line restarts with zeros
    sim.step(first, on)
    np.testing.assert_array_equal(sim.data.ctrl, 0.0)


def test_robot_stops_at_a_wall_instead_of_tunnelling():
    walls = np.array([[1.0, -5.0, 1.0, 5.0]])
    sim = Simulator(env(hz=10.0))
    sim.reset(layout([[0.0, 0.0]], obs=Obstacles(walls=walls)))
    touching = []
    for _ in range(30):
        sim.step(np.array([[1.0, 0.0]]), np.array([True]))
        touching.append(sim.contacts()[1][0])
    # shell surface at 0.99 m: the robot rests against it (the contact chatters on and off)
    assert sim.positions[0, 0] == pytest.approx(1.0 - WALL_HALF_THICKNESS - 0.2, abs=2e-3)
    assert sum(touching[-10:]) >= 5


# ----------------------------------------------------------------------------- contacts


def test_contacts_report_robot_pairs_and_obstacles():
    obs = Obstacles(
        circles=np.array([[5.0, 0.0, 0.3]]),
        polygons=(np.array([[-6.0, -1.0], [-4.0, -1.0], [-4.0, 1.0], [-6.0, 1.0]]),),
        walls=np.array([[-2.0, 5.0, 2.0, 5.0]]),
    )
    starts = [
        [0.0, 0.0],
        [0.39, 0.0],  # shells overlap by 1 cm
        [5.49, 0.0],  # overlaps the circle
        [-5.0, 0.0],  # centre inside the square prism: solid, not a ring
        [0.0, 4.85],  # overlaps the wall
        [10.0, 10.0],  # free
    ]
    sim = Simulator(EnvConfig())
    sim.reset(layout(starts, obs=obs))
    robot_robot, robot_obstacle = sim.contacts()
    expected_rr = np.zeros((6, 6), bool)
    expected_rr[0, 1] = expected_rr[1, 0] = True
    np.testing.assert_array_equal(robot_robot, expected_rr)
    np.testing.assert_array_equal(robot_obstacle, [False, False, True, True, True, False])


def test_no_contacts_when_apart():
    sim = Simulator(EnvConfig())
    sim.reset(layout([[0.0, 0.0], [0.41, 0.0]], obs=obstacles()))
    robot_robot, robot_obstacle = sim.contacts()
    assert not robot_robot.any() and not robot_obstacle.any()


# ----------------------------------------------------------------------------- step response


def test_default_step_response_matches_the_thesis_figure():
    forward = wheel_step(25.0, 25.0)
    assert forward.peak == pytest.approx(1.19, abs=0.03)
    assert forward.peak_time == pytest.approx(0.45, abs=0.06)
    assert forward.final == pytest.approx(1.0, abs=0.01)
    assert forward.settle_time < 1.1
    spin = wheel_step(-25.0, 25.0)
    assert spin.final == pytest.approx(5.3, abs=0.3)  # slips: kinematic value is 7.14
    assert wheel_step(25.0, -25.0).final == pytest.approx(-spin.final, rel=1e-3)
