"""n-step aggregation against hand-computed rows, and the learner target it implies."""

import numpy as np
import pytest
import torch

from rvop_dist.config import load_config
from rvop_dist.sac.losses import critic_target
from rvop_dist.train.nstep import NStepAccumulator
from rvop_dist.train.rollout import RolloutWorker

G = 0.9


def step(acc, t, robots, rewards, terminated=(), *, over=False):
    """One control step; obs of robot i at step t is [10 i + t], its action [t]."""
    robots = np.array(robots)
    obs = np.array([[10.0 * r + t] for r in robots])
    return acc.add(
        robots,
        obs,
        np.array([[float(t)] for _ in robots]),
        np.array(rewards, float),
        obs + 1.0,
        np.isin(robots, terminated),
        version=t,
        episode_over=over,
    )


def as_tuples(rows):
    return [(float(o[0]), float(r), float(o2[0]), d, v) for o, _, r, o2, d, v in rows]


def test_full_windows_then_terminal_inside_the_window():
    acc = NStepAccumulator(n=3, gamma=G)
    assert step(acc, 0, [0], [1.0]) == []
    assert step(acc, 1, [0], [2.0]) == []
    # step 2 completes the window of step 0: 1 + 0.9*2 + 0.81*4, next_obs = obs_3, bootstrap gamma^3
    rows = as_tuples(step(acc, 2, [0], [4.0]))
    assert rows == [pytest.approx((0.0, 1 + G * 2 + G**2 * 4, 3.0, 1 - G**2, 0))]
    # the goal on step 3: windows of steps 1, 2, 3 end there, none bootstraps (done = 1)
    rows = as_tuples(step(acc, 3, [0], [8.0], terminated=[0]))
    assert rows == [
        pytest.approx((1.0, 2 + G * 4 + G**2 * 8, 4.0, 1.0, 1)),
        pytest.approx((2.0, 4 + G * 8, 4.0, 1.0, 2)),
        pytest.approx((3.0, 8.0, 4.0, 1.0, 3)),
    ]


def test_truncation_bootstraps_with_the_shorter_power():
    acc = NStepAccumulator(n=3, gamma=G)
    step(acc, 0, [0, 1], [1.0, 10.0])
    rows = as_tuples(step(acc, 1, [0, 1], [2.0, 20.0], over=True))
    assert rows == [
        pytest.approx((0.0, 1 + G * 2, 2.0, 1 - G, 0)),  # two steps: bootstrap gamma^2
        pytest.approx((1.0, 2.0, 2.0, 0.0, 1)),  # one step: plain one-step row
        pytest.approx((10.0, 10 + G * 20, 12.0, 1 - G, 0)),
        pytest.approx((11.0, 20.0, 12.0, 0.0, 1)),
    ]
    assert step(acc, 0, [0], [5.0]) == []  # a new episode starts empty


def test_n_larger_than_the_episode_and_robots_apart():
    acc = NStepAccumulator(n=10, gamma=G)
    step(acc, 0, [0, 1], [1.0, 1.0])
    # robot 1 reaches its goal; robot 0 goes on
    assert as_tuples(step(acc, 1, [0, 1], [1.0, 3.0], terminated=[1])) == [
        pytest.approx((10.0, 1 + G * 3, 12.0, 1.0, 0)),
        pytest.approx((11.0, 3.0, 12.0, 1.0, 1)),
    ]
    rows = as_tuples(step(acc, 2, [0], [1.0], over=True))
    assert [r[0] for r in rows] == [0.0, 1.0, 2.0]
    assert rows[0] == pytest.approx((0.0, 1 + G + G**2, 3.0, 1 - G**2, 0))


def test_done_column_gives_the_n_step_target():
    """r + gamma (1 - done) V is r_n + gamma^m V for the rows above, 0 bootstrap on a terminal."""
    acc = NStepAccumulator(n=3, gamma=G)
    step(acc, 0, [0], [1.0])
    step(acc, 1, [0], [1.0])
    rows = step(acc, 2, [0], [1.0], over=True)
    reward = torch.tensor([r[2] for r in rows], dtype=torch.float32)
    done = torch.tensor([r[4] for r in rows], dtype=torch.float32)
    v = torch.full((3,), 5.0)
    target = critic_target(reward, done, v, v, torch.zeros(3), 0.0, G)
    expected = [1 + G + G**2 + G**3 * 5, 1 + G + G**2 * 5, 1 + G * 5]
    assert target.tolist() == pytest.approx(expected, rel=1e-5)


def test_worker_rows_match_one_step_rows_summed():
    """A worker with n_step=3 stores the 3-step sums of the one-step rows of the same seed."""
    cfg = load_config(["configs/debug.yaml"], ["train.warmup_env_steps=1000"])
    one = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=3, gamma=G)
    cfg3 = load_config(["configs/debug.yaml"], ["train.warmup_env_steps=1000", "train.n_step=3"])
    three = RolloutWorker(cfg3.env, cfg3.train, cfg3.sac.network_sizes, seed=3, gamma=G)
    b1, _ = one.collect(cfg.env.max_steps + 5)
    b3, _ = three.collect(cfg.env.max_steps + 5)
    # the same random actions: chain each one-step row through the next obs of the same robot
    by_obs = {o.tobytes(): i for i, o in enumerate(b1.obs)}
    assert 0 < len(b3) <= len(b1)
    for o, r, o2, d in zip(b3.obs, b3.reward, b3.next_obs, b3.done, strict=True):
        i, total, m = by_obs[o.tobytes()], 0.0, 0
        while True:
            total += G**m * float(b1.reward[i])
            m += 1
            nxt = b1.next_obs[i].tobytes()
            if b1.done[i] == 1.0 or m == 3 or nxt not in by_obs:  # goal, full window, time-out
                break
            i = by_obs[nxt]
        assert r == pytest.approx(total, abs=1e-5)
        np.testing.assert_array_equal(o2, b1.next_obs[i])
        assert d == pytest.approx(1.0 if b1.done[i] == 1.0 else 1 - G ** (m - 1), abs=1e-6)
    assert (b3.done == 0.0).any() and ((b3.done > 0.0) & (b3.done < 1.0)).any()  # full and cut windows
