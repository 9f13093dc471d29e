"""The PettingZoo adapter with real outside clients: PettingZoo's own API, seed and render tests,
and SuperSuit -> Stable-Baselines3 PPO (the route a new user takes)."""

from __future__ import annotations

import numpy as np
import pytest

from rvop_dist.config import EnvConfig
from rvop_dist.pettingzoo_env import RVOpParallelEnv

SHORT = EnvConfig(episode_seconds=1.0)


def test_parallel_api_test_with_rendering():
    from pettingzoo.test import parallel_api_test

    env = RVOpParallelEnv(SHORT, scene="circle:N=3,r=2", render_mode="rgb_array")
    parallel_api_test(env, num_cycles=30)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_parallel_seed_test():
    from pettingzoo.test import parallel_seed_test

    parallel_seed_test(lambda: RVOpParallelEnv(SHORT, scene="random:N=3,size=6"), num_cycles=30)


def test_reset_seed_picks_the_layout():
    env = RVOpParallelEnv(SHORT, scene="random:N=3,size=6")
    first, _ = env.reset(seed=1)
    again, _ = env.reset(seed=1)
    other, _ = env.reset(seed=2)
    assert all(np.array_equal(first[a], again[a]) for a in env.possible_agents)
    assert not all(np.array_equal(first[a], other[a]) for a in env.possible_agents)


def test_render_test_through_the_aec_conversion():
    from pettingzoo.test import render_test
    from pettingzoo.utils.conversions import parallel_to_aec

    def env_fn(render_mode=None):
        # render_test builds one env with "human" only to read metadata["render_modes"], then one
        # per listed mode; this env draws off-screen only, so "human" is not one of them.
        mode = None if render_mode == "human" else render_mode
        return parallel_to_aec(RVOpParallelEnv(SHORT, scene="circle:N=2,r=1.5", render_mode=mode))

    render_test(env_fn)


def test_render_frames_follow_the_robots_and_reject_unknown_modes():
    env = RVOpParallelEnv(SHORT, scene="circle:N=2,r=1.5", render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == SHORT.control.hz
    env.reset(seed=0)
    start = env.render()
    for _ in range(10):
        env.step({a: np.array([1.0, 0.0], np.float32) for a in env.agents})
    moved = env.render()
    assert start.shape == moved.shape and not np.array_equal(start, moved)
    with pytest.warns(UserWarning, match="render_mode"):  # no mode: gymnasium's rule, warn and return None
        assert RVOpParallelEnv(SHORT, scene="circle:N=2,r=1.5").render() is None
    with pytest.raises(ValueError, match="render_mode 'human'"):
        RVOpParallelEnv(SHORT, scene="circle:N=2,r=1.5", render_mode="human")


def test_supersuit_to_stable_baselines3_ppo_trains(tmp_path):
    import supersuit as ss
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed

    torch.set_num_threads(1)
    set_random_seed(0)  # not PPO(seed=...): that calls VecEnv.seed, which SuperSuit's ConcatVecEnv lacks
    env = RVOpParallelEnv(EnvConfig(episode_seconds=2.0), scene="circle:N=2,r=1.5")
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(env))
    vec = ss.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="stable_baselines3")
    model = PPO(
        "MlpPolicy",
        vec,
        n_steps=128,
        batch_size=64,
        n_epochs=1,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )
    model.set_logger(configure(str(tmp_path), []))  # SB3's default logger leaves a /tmp/SB3-* folder
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    obs, _ = env.reset(seed=3)
    action, _ = model.predict(obs["robot_0"], deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    vec.close()


def test_safety_filter_wrapper_passes_the_api_test_and_filters_as_evaluation_does():
    from pettingzoo.test import parallel_api_test

    from rvop_dist.pettingzoo_env import SafetyFilterWrapper
    from rvop_dist.safety import SafetyConfig
    from rvop_dist.safety_env import filter_env_actions

    parallel_api_test(SafetyFilterWrapper(RVOpParallelEnv(SHORT, scene="circle:N=3,r=2")), num_cycles=30)
    settings = SafetyConfig(margin=0.1, horizon=2.0)
    wrapped = SafetyFilterWrapper(RVOpParallelEnv(SHORT, scene="1-2"), settings)
    plain = RVOpParallelEnv(SHORT, scene="1-2")
    wrapped.reset(seed=3)
    plain.reset(seed=3)
    rng, changed = np.random.default_rng(0), 0
    while wrapped.agents:
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in wrapped.agents}
        full = np.zeros((plain.env.num_robots, 2))
        for a, act in actions.items():
            full[plain._index[a]] = act
        expected, _ = filter_env_actions(plain.env, full, settings)
        plain.step({a: expected[plain._index[a]] for a in plain.agents})
        _, _, _, _, infos = wrapped.step(actions)
        changed += sum(info["safety_changed"] for info in infos.values())
        # the same physics as the evaluation filter's actions stepped by hand
        np.testing.assert_array_equal(wrapped.unwrapped.env.sim.positions, plain.env.sim.positions)
    assert changed > 0


@pytest.mark.parametrize("wrapped", [False, True])
def test_bad_actions_are_refused_before_the_physics_moves(wrapped):
    """Each class of bad action (not finite, a broadcast scalar, a wrong shape, not numbers, a
    missing, unknown or finished agent, not a dict) is one error naming the agent, and the env
    has not moved; the safety wrapper checks the same way before its filter."""
    from rvop_dist.pettingzoo_env import SafetyFilterWrapper

    base = RVOpParallelEnv(EnvConfig(episode_seconds=3.0), scene="circle:N=3,r=0.6")
    env = SafetyFilterWrapper(base) if wrapped else base
    env.reset(seed=1)
    good = {a: np.zeros(2, np.float32) for a in env.agents}
    cases = [
        ({**good, "robot_1": np.array([np.nan, 0.0])}, ValueError, "robot_1: [nan, 0.0] is not finite"),
        ({**good, "robot_2": [0.0, np.inf]}, ValueError, "action of robot_2: [0.0, inf] is not finite"),
        ({**good, "robot_0": 0.5}, ValueError, "action of robot_0: expected shape (2,), got ()"),
        ({**good, "robot_0": np.zeros(3)}, ValueError, "expected shape (2,), got (3,)"),
        ({**good, "robot_0": "fast"}, ValueError, "action of robot_0: expected 2 numbers, got 'fast'"),
        ({"robot_0": good["robot_0"]}, ValueError, "no action for agent(s) ['robot_1', 'robot_2']"),
        ({**good, "robot_9": np.zeros(2)}, ValueError, "unknown agent(s) ['robot_9']"),
        (list(good.values()), TypeError, "expected a dict {agent: action}, got list"),
    ]
    for actions, error, message in cases:
        before = base.env.sim.positions.copy(), base.env.steps
        with pytest.raises(error) as caught:
            env.step(actions)
        assert message in str(caught.value), (message, str(caught.value))
        np.testing.assert_array_equal(base.env.sim.positions, before[0])
        assert base.env.steps == before[1]
    # drive robot_0 onto its goal (0.6 m away), then give it an action: it is done
    while "robot_0" in env.agents:
        goal = base.env.goals[0] - base.env.sim.positions[0]
        heading = base.env.sim.headings[0]
        body = np.array([[np.cos(heading), np.sin(heading)], [-np.sin(heading), np.cos(heading)]]) @ goal
        env.step({**{a: np.zeros(2) for a in env.agents}, "robot_0": np.clip(body / 0.3, -1, 1)})
        assert env.agents, "the episode ended before robot_0 arrived"
    with pytest.raises(ValueError, match=r"agent\(s\) \['robot_0'\] that are done"):
        env.step({a: np.zeros(2) for a in base.possible_agents})
