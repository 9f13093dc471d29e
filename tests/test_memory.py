"""The memory estimate ``launch`` refuses a run with, against what is really allocated."""

from __future__ import annotations

from pathlib import Path

import pytest

from rvop_dist.config import load_config
from rvop_dist.sac.learner import SACLearner
from rvop_dist.train import run_dir
from rvop_dist.train.memory import network_bytes, replay_bytes
from rvop_dist.train.replay import ReplayBuffer

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"


@pytest.mark.parametrize(
    "sets", [[], ["sac.preset=cpu"], ["sac.hidden_sizes=[64,32,16]", "env.obs.max_entities=3"]]
)
def test_the_estimate_is_what_the_replay_and_the_networks_allocate(sets):
    cfg = load_config([DEBUG], ["replay.capacity=1000", *sets])
    buffer = ReplayBuffer(cfg.replay.capacity, cfg.env.obs.obs_dim, 2)
    assert replay_bytes(cfg) == sum(column.nbytes for column in buffer._data.values())
    learner = SACLearner(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2, seed=0)
    actor = sum(p.numel() for p in learner.actor.parameters())
    critics = sum(p.numel() for p in learner.critic.parameters())
    # each trained weight: itself, its gradient, Adam's two moments; the target critics: themselves
    assert network_bytes(cfg) == 4 * (4 * actor + 4 * critics + critics)


def test_a_run_that_cannot_fit_is_refused_with_the_figures(monkeypatch):
    """The networks count too: 16 layers of 4,096 fit no laptop even with a small replay."""
    cfg = load_config([DEBUG], ["replay.capacity=1000", "sac.hidden_sizes=[4096, 4096, 4096, 4096]"])
    need = replay_bytes(cfg) + network_bytes(cfg)
    page = 4096

    def machine(total: float):
        return lambda name: {"SC_PHYS_PAGES": int(total / page), "SC_PAGE_SIZE": page}[name]

    monkeypatch.setattr(run_dir.os, "sysconf", machine(need * 1.01))
    run_dir._check_memory(cfg)
    monkeypatch.setattr(run_dir.os, "sysconf", machine(need * 0.99))
    with pytest.raises(run_dir.RunDirError) as refused:
        run_dir._check_memory(cfg)
    message = str(refused.value)
    assert f"the networks {network_bytes(cfg) / 2**30:.1f} GiB" in message and "sac.hidden_sizes" in message
