"""tools/ship_model.py: a run's checkpoint becomes a small model folder that eval loads as is."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from rvop_dist.config import load_config
from rvop_dist.eval.policies import PolicySpec, run_config_path
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint
from rvop_dist.train.driver import run
from rvop_dist.train.sinks import read_metrics_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from ship_model import ship  # noqa: E402

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"


def test_shipped_model_holds_the_same_actor_without_the_replay(tmp_path):
    summary = run(load_config([DEBUG], [f"run.run_dir={tmp_path / 'run'}"]), LocalBackend())
    model = tmp_path / "models" / "tiny"
    model.mkdir(parents=True)
    (model / "TRAINING.md").write_text("segment log\n")
    ship(summary.run_dir, model)

    shipped = latest_checkpoint(model)
    assert shipped is not None and not list(shipped.glob("replay-*"))
    state, counters = load_checkpoint(model)
    original, original_counters = load_checkpoint(summary.run_dir)
    assert counters == original_counters
    for name, tensor in original["actor"].items():
        assert torch.equal(state["actor"][name], tensor), name
    assert run_config_path(model) == model / "config.yaml"
    assert (model / "TRAINING.md").read_text() == "segment log\n"  # the hand-written log is kept
    assert (model / "training.png").stat().st_size > 0
    kept = read_metrics_csv(model / "metrics.csv")
    assert "charts/success_rate" in kept and "time/env_steps" in kept and "losses/critic" in kept
    assert "lag/policy_mean" not in kept  # the extract is smaller than the run's file
    cfg = load_config([model / "config.yaml"], [])
    policy = PolicySpec("checkpoint", str(model)).build(cfg.env)
    assert policy.policy.obs_dim == cfg.env.obs.obs_dim
