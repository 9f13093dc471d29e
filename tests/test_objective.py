"""Training objectives that price a contact as evaluation does (issue 28), hand-derived cases.

(a) ``env.contact_ends_robot``: a contact ends the robot, without the reach bonus, terminal.
(b) ``env.reward.per_second``: a second of driving earns the same at every control rate.
(c) ``env.reward.contact_penalty``: one penalty when a contact begins, not one per step in it.
(a) and (c) together: the contact is terminal and costs that one penalty.
Defaults stay the original's: without the options nothing changes (the other reward tests).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rvop_dist.config import ControlConfig, EnvConfig, RewardConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.layout import Obstacles, SceneLayout

HEAD_ON = [[-0.6, 0.0], [0.6, 0.0], [0.0, 4.0]]  # robots 0 and 1 drive into each other; 2 is far away
GOALS = [[5.0, 0.0], [-5.0, 0.0], [0.0, -4.0]]
AT_EACH_OTHER = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])  # body frame: forward


def layout(starts=HEAD_ON, goals=GOALS, headings=(0.0, np.pi, -np.pi / 2)) -> SceneLayout:
    return SceneLayout(
        name="test",
        starts=np.asarray(starts, float),
        headings=np.asarray(headings, float),
        goals=np.asarray(goals, float),
        obstacles=Obstacles(),
    )


def steps_until_contact(env: MultiRobotEnv, limit: int = 60):
    for k in range(limit):
        result = env.step(AT_EACH_OTHER)
        if result.info.collided[:2].any():
            return k, result
    raise AssertionError("no contact")


def test_a_contact_ends_the_robot_terminal_without_bonus_and_it_stays_as_an_obstacle():
    env = MultiRobotEnv(EnvConfig(contact_ends_robot=True))
    env.reset(layout=layout())
    _, hit = steps_until_contact(env)
    assert hit.info.crashed[:2].all() and not hit.info.reached[:2].any()
    assert hit.terminated[:2].all() and not hit.terminated[2]  # the transition into the contact is terminal
    assert (hit.info.reward_terms["reach"] == 0).all()
    assert not hit.episode_over  # robot 2 drives on
    parked = env.sim.positions[:2].copy()
    after = env.step(AT_EACH_OTHER)
    assert after.info.was_done[:2].all() and (after.reward[:2] == 0).all()
    assert np.linalg.norm(env.sim.positions[:2] - parked, axis=1).max() < 0.05  # zero commands: it stops
    assert not after.terminated[:2].any()  # ended once


def test_without_the_option_the_robots_drive_on_through_the_contact():
    env = MultiRobotEnv(EnvConfig())
    env.reset(layout=layout())
    _, hit = steps_until_contact(env)
    assert not hit.info.crashed.any() and not hit.terminated.any()
    assert env.step(AT_EACH_OTHER).info.was_done.sum() == 0


def test_a_contact_on_the_arrival_step_ends_the_robot_without_the_reach_bonus():
    # Robot 0 starts 4 cm from its goal (reached after one step) with robot 1's shell overlapping it.
    cfg = EnvConfig(contact_ends_robot=True)
    r = cfg.robot.radius
    env = MultiRobotEnv(cfg)
    env.reset(layout=layout([[0.0, 0.0], [1.9 * r, 0.0], [0.0, 4.0]], [[0.04, 0.0], [5.0, 0.0], [0.0, -4.0]]))
    result = env.step(np.zeros((3, 2)))
    assert result.info.collided[0] and result.info.crashed[0] and not result.info.reached[0]
    assert result.info.reward_terms["reach"][0] == 0.0 and result.terminated[0]


def test_per_second_units_earn_the_same_second_at_10_and_25_hz():
    per_second = []
    for hz in (10.0, 25.0):
        cfg = EnvConfig(control=ControlConfig(hz=hz), reward=RewardConfig(per_second=True))
        env = MultiRobotEnv(cfg)
        env.reset(layout=layout(HEAD_ON, GOALS))
        steps = int(hz)  # one second
        time_terms = [env.step(np.zeros((3, 2))).info.reward_terms["time"][2] for _ in range(steps)]
        assert time_terms[0] == -1.0 * (1.0 / hz) / 0.1  # t_b scaled by the control period / 0.1 s
        per_second.append(sum(time_terms))
    assert np.isclose(per_second[0], -10.0) and np.isclose(per_second[1], -10.0)


def test_per_second_units_change_nothing_at_10_hz():
    def rewards(per_second: bool) -> np.ndarray:
        cfg = EnvConfig(control=ControlConfig(hz=10.0), reward=RewardConfig(per_second=per_second))
        env = MultiRobotEnv(cfg)
        env.reset(layout=layout())
        return np.stack([env.step(AT_EACH_OTHER).reward for _ in range(12)])

    np.testing.assert_array_equal(rewards(True), rewards(False))


def test_a_contact_is_one_penalty_when_it_begins_not_one_per_step():
    cfg = EnvConfig(reward=RewardConfig(contact_penalty=5.0))
    env = MultiRobotEnv(cfg)
    env.reset(layout=layout())
    first, hit = steps_until_contact(env)
    contact = [hit.info.reward_terms["contact"][:2]]
    touching = [hit.info.collided[:2]]
    robot_terms = [hit.info.reward_terms["robot_collision"]]
    for _ in range(10):  # keep pushing: still in contact, no more penalty
        result = env.step(AT_EACH_OTHER)
        contact.append(result.info.reward_terms["contact"][:2])
        touching.append(result.info.collided[:2])
        robot_terms.append(result.info.reward_terms["robot_collision"])
    touching_arr = np.array(touching)
    assert touching_arr.all(), "the pair should stay in contact while pushing"
    np.testing.assert_array_equal(
        np.array(contact), np.where(np.arange(11)[:, None] == 0, -5.0, 0.0) * [1, 1]
    )
    assert all((t == 0).all() for t in robot_terms)  # the per-step collision terms are off


def test_a_priced_contact_ends_the_robot_with_one_penalty_and_nothing_after():
    # (a) with (c): the contact step is terminal and pays exactly -P in its contact term (no
    # per-step collision terms), so a crash costs more than the continuation it cuts off.
    cfg = EnvConfig(contact_ends_robot=True, reward=RewardConfig(contact_penalty=300.0))
    env = MultiRobotEnv(cfg)
    env.reset(layout=layout())
    _, hit = steps_until_contact(env)
    assert hit.terminated[:2].all() and hit.info.crashed[:2].all()
    np.testing.assert_array_equal(hit.info.reward_terms["contact"][:2], [-300.0, -300.0])
    assert (hit.info.reward_terms["robot_collision"] == 0).all() and hit.info.reward_terms["contact"][2] == 0
    others = sum(
        hit.info.reward_terms[t][:2] for t in ("time", "goal", "robot_proximity", "obstacle_proximity")
    )
    np.testing.assert_allclose(hit.reward[:2], others - 300.0)  # the step's total: its terms plus -P
    after = env.step(AT_EACH_OTHER)
    assert (after.reward[:2] == 0).all() and not after.terminated[:2].any()


def test_the_evaluation_protocol_turns_the_contact_ending_off():
    from rvop_dist.protocol import evaluation_env

    trained = dataclasses.replace(EnvConfig(), contact_ends_robot=True)
    assert evaluation_env(trained).contact_ends_robot is False
