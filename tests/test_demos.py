"""ORCA demonstrations: recorded through the real env, stored as an Arrow snapshot, cloned by the
actor before RL and mixed into every learner batch."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from rvop_dist.config import load_config
from rvop_dist.demos import DEMO_VERSION, _split_scenes, main, record_demos
from rvop_dist.train.learner_loop import LearnerLoop
from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.types import Batch

REACH = Path(__file__).resolve().parents[1] / "configs" / "reach.yaml"
SCENE = "random:N=2,size=3"


@pytest.fixture(autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_scene_list_keeps_family_parameters_together():
    assert _split_scenes("random:N=2,size=3,2-2,circle:N=4,r=2") == [
        "random:N=2,size=3",
        "2-2",
        "circle:N=4,r=2",
    ]


def test_recorded_rows_are_orca_commands_in_the_env(tmp_path):
    cfg = load_config([REACH])
    buffer, stats = record_demos(cfg.env, [SCENE], episodes=3, margin=0.1)
    rows = buffer.sample(len(buffer))
    assert len(buffer) == stats["transitions"] > 0
    assert np.all(rows.policy_version == DEMO_VERSION)
    assert np.abs(rows.action).max() <= 1.0 and rows.obs.shape[1] == cfg.env.obs.obs_dim
    assert stats["robot_success"] >= 0.5  # ORCA drives straight to the goal in an empty square
    assert rows.done.sum() >= 1  # goals reached: terminal rows


def test_cli_writes_a_snapshot_the_learner_clones_and_mixes(tmp_path):
    out = tmp_path / "demos.arrow"
    assert main(["--config", str(REACH), "--scenes", SCENE, "--episodes", "4", "--out", str(out)]) == 0
    demos = ReplayBuffer.from_snapshot(out)
    cfg = load_config([REACH]).sac
    obs_dim = demos.obs_dim

    def bc_error(loop: LearnerLoop) -> float:
        rows = demos.sample(len(demos))
        with torch.no_grad():
            mu, _ = loop.learner.actor.distribution_params(torch.from_numpy(rows.obs))
        return float((torch.tanh(mu).numpy() - rows.action).__pow__(2).sum(1).mean())

    fresh = LearnerLoop(cfg, obs_dim=obs_dim, act_dim=2)
    cloned = LearnerLoop(
        dataclasses.replace(cfg, demo_path=str(out), bc_pretrain_updates=300), obs_dim=obs_dim, act_dim=2
    )
    assert bc_error(cloned) < 0.5 * bc_error(fresh)
    assert cloned.learner.version == 0  # pretraining is not an RL update

    seen: list[Batch] = []
    replay = ReplayBuffer(1000, obs_dim, 2)
    replay.add(dataclasses.replace(demos.sample(500), policy_version=np.zeros(500, np.int64)))

    def sampler(rows: int) -> Batch:
        seen.append(replay.sample(rows))
        return seen[-1]

    cloned.set_sampler(sampler)
    cloned.train(2)
    assert [len(b) for b in seen] == [cfg.batch_size - cloned.demo_rows] * 2
    assert cloned.demo_rows == round(cfg.batch_size * 0.5) and cloned.learner.version == 2


def test_bc_weight_adds_the_demo_rows_likelihood_to_the_actor_loss():
    from rvop_dist.sac.learner import SACLearner

    cfg = load_config([REACH]).sac
    rng = np.random.default_rng(0)
    n, obs_dim = 64, 180

    def make(version: int) -> Batch:
        return Batch(
            rng.standard_normal((n, obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (n, 2)).astype(np.float32),
            np.zeros(n, np.float32),
            rng.standard_normal((n, obs_dim)).astype(np.float32),
            np.zeros(n, np.float32),
            np.full(n, version, np.int64),
        )

    demo, own = make(DEMO_VERSION), make(0)
    plain = SACLearner(cfg, obs_dim=obs_dim, act_dim=2).update(demo)["losses/actor"]
    weighted = SACLearner(dataclasses.replace(cfg, bc_weight=1.0), obs_dim=obs_dim, act_dim=2)
    assert weighted.update(demo)["losses/actor"] != pytest.approx(plain)
    # rows collected by the policy itself carry no BC term
    assert SACLearner(dataclasses.replace(cfg, bc_weight=1.0), obs_dim=obs_dim, act_dim=2).update(own)[
        "losses/actor"
    ] == pytest.approx(SACLearner(cfg, obs_dim=obs_dim, act_dim=2).update(own)["losses/actor"])
