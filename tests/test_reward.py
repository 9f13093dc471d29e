"""Reward terms against hand-computed values (docs/reference.md#reward)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rvop_dist.config import RewardConfig
from rvop_dist.reward import TERMS, compute_reward, mix_rewards

R = 0.2
DEFAULTS = RewardConfig()


def reward(
    cfg=DEFAULTS,
    *,
    distance,
    nearest,
    is_robot,
    positions,
    velocities,
    goals,
    was_done=None,
    just_reached=None,
):
    n = len(positions)
    return compute_reward(
        cfg,
        distance=np.asarray(distance, float),
        nearest=np.asarray(nearest, float),
        is_robot=np.asarray(is_robot, bool),
        positions=np.asarray(positions, float),
        velocities=np.asarray(velocities, float),
        goals=np.asarray(goals, float),
        was_done=np.zeros(n, bool) if was_done is None else np.asarray(was_done),
        just_reached=np.zeros(n, bool) if just_reached is None else np.asarray(just_reached),
        robot_radius=R,
        max_speed=1.0,
        sensing_range=3.0,
    )


def lone_robot(velocity, goal=(5.0, 0.0)):
    # one robot, entity list = [itself] (unobserved)
    return reward(
        distance=[[np.inf]],
        nearest=[[[0.0, 0.0]]],
        is_robot=[True],
        positions=[[0.0, 0.0]],
        velocities=[velocity],
        goals=[goal],
    )


def test_driving_at_goal_full_speed_gives_plus_one():
    total, terms = lone_robot([1.0, 0.0])
    assert set(terms) == set(TERMS)
    assert total[0] == pytest.approx(1.0)  # goal +2, time -1 (docs/reference.md#terms-and-constants)
    assert terms["goal"][0] == pytest.approx(2.0)


def test_standing_still_gives_minus_one_and_moving_away_minus_three():
    assert lone_robot([0.0, 0.0])[0][0] == pytest.approx(-1.0)
    assert lone_robot([-1.0, 0.0])[0][0] == pytest.approx(-3.0)


def test_static_obstacle_collision_and_proximity():
    # entity 0: obstacle 0.02 m ahead (inside the 0.04 tolerance); entity 1: the robot itself
    total, terms = reward(
        distance=[[0.02, np.inf]],
        nearest=[[[0.02, 0.0], [0, 0]]],
        is_robot=[False, True],
        positions=[[0.0, 0.0]],
        velocities=[[1.0, 0.0]],
        goals=[[0.0, 5.0]],
    )
    assert terms["obstacle_collision"][0] == pytest.approx(-1.0 - 10.0)
    assert terms["obstacle_proximity"][0] == pytest.approx(-1.0 * 2.0 * math.exp(-0.02 / (0.5 * R)))
    assert terms["goal"][0] == pytest.approx(0.0)
    assert total[0] == pytest.approx(-1 - 11 - 2 * math.exp(-0.2))


def test_obstacle_outside_tolerance_has_only_proximity():
    _, terms = reward(
        distance=[[0.5, np.inf]],
        nearest=[[[0.0, 0.5], [0, 0]]],
        is_robot=[False, True],
        positions=[[0.0, 0.0]],
        velocities=[[1.0, 0.0]],
        goals=[[5.0, 0.0]],
    )
    assert terms["obstacle_collision"][0] == 0.0
    # moving perpendicular to n_hat: (0 + 1) * exp(-0.5/0.1)
    assert terms["obstacle_proximity"][0] == pytest.approx(-math.exp(-5.0))


def test_head_on_robots_collision_term_uses_closing_speed():
    gap = 0.03
    x1 = 2 * R + gap
    inf = np.inf
    total, terms = reward(
        distance=[[inf, gap], [gap, inf]],
        nearest=[[[0, 0], [gap, 0]], [[-gap, 0], [0, 0]]],
        is_robot=[True, True],
        positions=[[0, 0], [x1, 0]],
        velocities=[[0.5, 0], [-0.5, 0]],
        goals=[[5, 0], [-5, 0]],
    )
    expected_collision = -1.0 * 1.0 - 20.0  # closing speed 1 m/s
    expected_proximity = -0.5 * (1.0 + 2.0) * math.exp(-gap / (0.75 * R))
    np.testing.assert_allclose(terms["robot_collision"], [expected_collision] * 2)
    np.testing.assert_allclose(terms["robot_proximity"], [expected_proximity] * 2)
    np.testing.assert_allclose(terms["goal"], [1.0, 1.0])


def test_reach_bonus_once_and_done_robots_get_zero():
    inf = np.inf
    common = dict(
        distance=[[inf, inf], [inf, inf]],
        nearest=np.zeros((2, 2, 2)),
        is_robot=[True, True],
        positions=[[0, 0], [3, 0]],
        velocities=[[1, 0], [1, 0]],
        goals=[[0.05, 0], [9, 0]],
    )
    total, terms = reward(**common, just_reached=[True, False])
    assert terms["reach"].tolist() == [30.0, 0.0]
    total, terms = reward(**common, was_done=[True, False], just_reached=[True, False])
    assert total[0] == 0.0 and all(terms[t][0] == 0.0 for t in TERMS)


def test_mixing_is_normalised_and_off_by_default():
    assert RewardConfig().mixing is False
    cfg = dataclasses.replace(RewardConfig(), mixing=True)
    seen = np.array([[False, True, True], [True, False, True], [True, True, False]])
    dist = np.where(seen, 1.0, np.inf)
    same = mix_rewards(cfg, np.full(3, -2.0), dist, seen, 3.0)
    np.testing.assert_allclose(same, -2.0)  # a weighted mean of equal rewards changes nothing
    mixed = mix_rewards(cfg, np.array([1.0, 0.0, 0.0]), dist, seen, 3.0)
    # robot 0 sees two neighbours with reward 0: r * 15/17
    assert mixed[0] == pytest.approx(15 / 17)
    assert mixed[1] == pytest.approx(0.5 * 2 / 17)
    alone = mix_rewards(cfg, np.array([4.0, 1.0, 1.0]), dist, np.zeros((3, 3), bool), 3.0)
    np.testing.assert_allclose(alone, [4.0, 1.0, 1.0])
