"""SAC learns a trivial task in the real env: 2 robots, no obstacles, drive to the goal.

Trained through the same local driver loop as any run (configs/reach.yaml: 9,000 env steps) on
the shipped recipe's update path (RECIPE_UPDATES: the actor on every second critic update, as in
configs/recipe_cpu.yaml; about 1.3 CPU-minutes on a quiet core), then
evaluated with the deterministic policy on held-out seeds. A random policy reaches almost never.
The threshold, 70 % of robots reaching their goal, sits well below what every measured seed
reaches (docs/research/ablations.md: seeds 0-4 all 1.0 on this path), so the test fails only when
learning breaks, not on an unlucky seed or a slower machine (the budget is in env steps, not
seconds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rvop_dist.config import load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import load_checkpoint
from rvop_dist.train.driver import run
from rvop_dist.types import PolicyWeights

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
THRESHOLD = 0.7
# the shipped recipe's actor delay (configs/recipe_cpu.yaml); with the fast path 0.82x the time of
# the undelayed, per-head update that the test ran before
RECIPE_UPDATES = ["sac.policy_delay=2"]


def success_rate(env: MultiRobotEnv, act, episodes: int = 20) -> float:
    reached = []
    for episode in range(episodes):
        obs = env.reset(seed=10_000 + episode)
        for _ in range(env.cfg.max_steps):
            result = env.step(act(obs))
            obs = result.obs
            if result.episode_over:
                break
        reached.append(env.reached.mean())
    return float(np.mean(reached))


@pytest.mark.slow
def test_sac_learns_to_reach_the_goal(tmp_path):
    cfg = load_config([REACH], [f"run.run_dir={tmp_path / 'reach'}", "run.progress=false", *RECIPE_UPDATES])
    summary = run(cfg, LocalBackend())
    state, _ = load_checkpoint(summary.run_dir)
    policy = InferencePolicy(cfg.env.obs.obs_dim, 2, cfg.sac.network_sizes)
    policy.set_weights(PolicyWeights(1, {k: v.numpy() for k, v in state["actor"].items()}))

    env = MultiRobotEnv(cfg.env)
    rng = np.random.default_rng(0)
    random_rate = success_rate(env, lambda obs: rng.uniform(-1, 1, (len(obs), 2)), episodes=10)
    learned_rate = success_rate(env, lambda obs: policy.act(obs, deterministic=True))
    assert random_rate < 0.15, random_rate
    assert learned_rate >= THRESHOLD, f"learned policy reaches {learned_rate:.2f} < {THRESHOLD}"
