"""Sensing noise (env.obs.position_noise / velocity_noise): the policy sees noisy states, the
physics keeps the true ones, and the noise of a step is a function of the episode and the step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvop_dist.config import ConfigError, EnvConfig, load_config
from rvop_dist.env import MultiRobotEnv


def _env(position: float = 0.0, velocity: float = 0.0) -> MultiRobotEnv:
    cfg = EnvConfig(scene="circle:N=12,r=3")
    return MultiRobotEnv(
        dataclasses.replace(
            cfg, obs=dataclasses.replace(cfg.obs, position_noise=position, velocity_noise=velocity)
        )
    )


def test_the_noise_changes_what_the_policy_sees_and_not_the_physics():
    quiet, noisy = _env(), _env(0.05, 0.1)
    obs_q, obs_n = quiet.reset(3), noisy.reset(3)
    actions = np.random.default_rng(0).uniform(-1, 1, (40, quiet.num_robots, 2))
    differs = [not np.array_equal(obs_q, obs_n)]
    for a in actions:
        obs_q, obs_n = quiet.step(a).obs, noisy.step(a).obs
        differs.append(not np.array_equal(obs_q, obs_n))
    np.testing.assert_array_equal(quiet.sim.positions, noisy.sim.positions)  # the same trajectory
    np.testing.assert_array_equal(quiet.sim.velocities, noisy.sim.velocities)
    assert all(differs)


def test_the_noise_has_the_asked_spread_and_is_the_same_for_a_step():
    env = _env(0.05, 0.1)
    env.reset(7)
    errors_p, errors_v = [], []
    for _ in range(30):
        pos, vel = env.sensed_states()
        again = env.sensed_states()
        np.testing.assert_array_equal(pos, again[0])  # a step's noise is drawn once, whoever asks
        errors_p.append(pos - env.sim.positions)
        errors_v.append(vel - env.sim.velocities)
        env.step(np.zeros((env.num_robots, 2)))
    p, v = np.concatenate(errors_p), np.concatenate(errors_v)
    assert p.std() == pytest.approx(0.05, rel=0.1) and abs(p.mean()) < 0.01
    assert v.std() == pytest.approx(0.1, rel=0.1) and abs(v.mean()) < 0.02
    other = _env(0.05, 0.1)
    other.reset(8)  # another episode: other noise
    assert not np.array_equal(other.sensed_states()[0] - other.sim.positions, errors_p[0])


def test_a_resumed_episode_sees_the_same_noise():
    env = _env(0.05, 0.1)
    env.reset(5)
    for _ in range(5):
        env.step(np.full((env.num_robots, 2), 0.3))
    state = env.state_dict()
    expected = env.step(np.full((env.num_robots, 2), 0.3)).obs
    resumed = _env(0.05, 0.1)
    resumed.load_state_dict(state)
    np.testing.assert_array_equal(resumed.step(np.full((env.num_robots, 2), 0.3)).obs, expected)


def test_negative_noise_is_refused():
    with pytest.raises(ConfigError, match="env.obs.position_noise: must be >= 0"):
        load_config([], ["env.obs.position_noise=-0.1"])
