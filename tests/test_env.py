"""MultiRobotEnv: shapes, determinism, episode rules, geometric collisions, PettingZoo API."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvop_dist.config import ControlConfig, EnvConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.layout import Obstacles, SceneLayout
from rvop_dist.reward import TERMS


def two_robot_layout(starts, goals, headings=(0.0, np.pi), obstacles=None) -> SceneLayout:
    return SceneLayout(
        name="test",
        starts=np.asarray(starts, float),
        headings=np.asarray(headings, float),
        goals=np.asarray(goals, float),
        obstacles=obstacles or Obstacles(),
    )


def test_shapes_and_finite_values_on_every_evaluation_scene_group_member():
    env = MultiRobotEnv(EnvConfig())
    for scene in ("2-2", "2-3", "5-4", "6-3"):
        obs = env.reset(seed=3, scene=scene)
        assert obs.shape == (env.num_robots, env.obs_dim) and obs.dtype == np.float32
        result = env.step(np.zeros((env.num_robots, 2)))
        assert np.isfinite(result.obs).all() and np.isfinite(result.reward).all()
        assert set(result.info.reward_terms) == set(TERMS)


def test_same_seed_same_trajectory():
    def rollout(seed):
        env = MultiRobotEnv(EnvConfig(scene="2-0"))
        obs = [env.reset(seed=seed)]
        rng = np.random.default_rng(0)
        for _ in range(5):
            obs.append(env.step(rng.uniform(-1, 1, (env.num_robots, 2))).obs)
        return np.stack(obs)

    np.testing.assert_array_equal(rollout(7), rollout(7))
    assert not np.array_equal(rollout(7), rollout(8))


def test_wrong_action_shape_is_rejected():
    env = MultiRobotEnv(EnvConfig(scene="2-2"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        env.step(np.zeros((3, 2)))


def test_truncation_at_time_limit_and_goal_reaching_flags():
    cfg = EnvConfig(episode_seconds=2.0, control=ControlConfig(hz=10.0))
    env = MultiRobotEnv(cfg)
    # robot 0 starts 4 cm from its goal (inside reach distance after one step), robot 1 far away
    layout = two_robot_layout([[0.0, 0.0], [5.0, 5.0]], [[0.04, 0.0], [9.0, 5.0]])
    env.reset(layout=layout)
    first = env.step(np.zeros((2, 2)))
    assert first.terminated.tolist() == [True, False]
    assert first.info.reward_terms["reach"][0] == pytest.approx(30.0)
    assert not first.episode_over
    results = [env.step(np.array([[1.0, 0.0], [0.0, 0.0]])) for _ in range(cfg.max_steps - 1)]
    last = results[-1]
    assert last.truncated.tolist() == [False, True] and last.episode_over
    # the reached robot got zero commands and reward from then on
    assert all(r.reward[0] == 0.0 for r in results)
    assert np.linalg.norm(env.sim.positions[0] - [0.0, 0.0]) < 0.05


def test_driving_into_each_other_is_a_geometric_collision():
    env = MultiRobotEnv(EnvConfig())
    layout = two_robot_layout([[-0.6, 0.0], [0.6, 0.0]], [[5.0, 0.0], [-5.0, 0.0]])
    env.reset(layout=layout)
    collided = []
    for _ in range(40):
        result = env.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
        collided.append(result.info.collided.copy())
        gap = np.linalg.norm(env.sim.positions[0] - env.sim.positions[1]) - 2 * env.cfg.robot.radius
    assert np.array(collided).any(axis=0).all()
    assert gap < 0.05


def test_obstacle_contact_is_a_collision_but_passing_by_is_not():
    env = MultiRobotEnv(EnvConfig())
    wall = Obstacles(circles=np.array([[1.0, 0.0, 0.3]]))
    layout = two_robot_layout(
        [[0.0, 0.0], [0.0, 3.0]], [[3.0, 0.0], [3.0, 3.0]], headings=(0.0, 0.0), obstacles=wall
    )
    env.reset(layout=layout)
    hits = np.zeros(2, bool)
    for _ in range(30):
        hits |= env.step(np.array([[1.0, 0.0], [1.0, 0.0]])).info.collided
    assert hits.tolist() == [True, False]


@pytest.mark.parametrize(
    "formula, turn_target",
    [
        # Robot 0: action (0, 0.5) = a pure left turn, e = pi/2, omega_c = e / tau = pi rad/s.
        # thesis: Omega = pi * L / (2 R_w) = pi * 0.28 / 0.08 = 3.5 pi; targets G * (-Omega, Omega), G = 7.
        ("thesis", 7.0 * 3.5 * np.pi),
        # original_code: Omega = pi / (2 L R_w) = pi / 0.0224 = 140.2 > W = 25 -> 25; targets 7 * 25.
        ("original_code", 175.0),
    ],
    ids=["thesis", "original_code"],
)
def test_the_configured_wheel_formula_drives_the_servos(formula, turn_target):
    cfg = EnvConfig(control=dataclasses.replace(ControlConfig(), wheel_formula=formula))
    env = MultiRobotEnv(cfg)
    env.reset(
        layout=two_robot_layout([[0.0, 0.0], [3.0, 3.0]], [[5.0, 0.0], [-3.0, 3.0]], headings=(0.0, 0.0))
    )
    env.step(np.array([[0.0, 0.5], [1.0, 0.0]]))  # robot 1: full speed ahead, W = 25 -> 7 * 25 both
    targets = env.sim.data.ctrl[env.sim.ctrl_index]  # (N, 2): left, right
    np.testing.assert_allclose(targets, [[-turn_target, turn_target], [175.0, 175.0]])
    assert env.sim.yaw_rates[0] > 0.0  # counter-clockwise, toward the command


def test_pettingzoo_parallel_api():
    from pettingzoo.test import parallel_api_test

    from rvop_dist.pettingzoo_env import RVOpParallelEnv

    env = RVOpParallelEnv(EnvConfig(episode_seconds=1.0), scene="circle:N=3,r=2")
    parallel_api_test(env, num_cycles=30)


def test_safety_margin_inflates_what_the_policy_sees_and_is_penalised_for_but_not_the_physics():
    """Hand-derived: a robot 0.08 m from a cylinder and 0.5 m between two robots' shells. With a
    0.05 m margin the observed clearance to the cylinder is 0.08 - 0.05 = 0.03 m (< the 0.04 m
    collision tolerance: the collision penalty fires), the robots' gap shrinks by 2 x 0.05 m, and
    neither physics nor the reported clearance changes."""
    cylinder = Obstacles(circles=np.array([[0.0, 0.58, 0.3]]))  # R = 0.2: shell gap 0.58 - 0.3 - 0.2 = 0.08
    layout = two_robot_layout([[0.0, 0.0], [0.9, 0.0]], [[-4.0, 0.0], [4.0, 0.0]], obstacles=cylinder)
    seen = {}
    for margin in (0.0, 0.05):
        env = MultiRobotEnv(
            dataclasses.replace(EnvConfig(), obs=dataclasses.replace(EnvConfig().obs, safety_margin=margin))
        )
        env.reset(layout=layout)
        distance, is_robot = env._rvop.distance[0], env._rvop.is_robot
        result = env.step(np.zeros((2, 2)))
        seen[margin] = distance, is_robot, result, env.sim.positions.copy()
    (d0, robot, r0, p0), (d5, _, r5, p5) = seen[0.0], seen[0.05]
    assert d0[~robot].min() == pytest.approx(0.08, abs=1e-9)
    assert d5[~robot].min() == pytest.approx(0.03, abs=1e-9)
    assert d0[robot][1] == pytest.approx(0.5, abs=1e-9) and d5[robot][1] == pytest.approx(0.4, abs=1e-9)
    assert r0.info.reward_terms["obstacle_collision"][0] == 0.0
    assert r5.info.reward_terms["obstacle_collision"][0] < -9.0  # -c = -10, less the speed term
    np.testing.assert_array_equal(p0, p5)
    np.testing.assert_array_equal(r0.info.collided, r5.info.collided)
    np.testing.assert_allclose(r5.info.min_clearance, r0.info.min_clearance, atol=1e-9)
