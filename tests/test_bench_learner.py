"""tools/bench_learner.py: the plain-SAC reference row (issue 26) runs beside the project's rows."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from bench_learner import OBS_DIM, VARIANTS, PlainSAC, filled_replay, main  # noqa: E402

from rvop_dist.config import SACConfig  # noqa: E402


def test_every_row_gets_its_ratio_to_the_plain_reference(tmp_path):
    out = tmp_path / "rows.json"
    argv = ["--presets", "2x64", "--batches", "32", "--threads", "1", "--variants", "today", "plain"]
    main([*argv, "--repeats", "1", "--updates", "2", "--replay-rows", "256", "--json", str(out)])
    rows = {row["variant"]: row for row in json.loads(out.read_text())}
    assert rows["plain"]["vs_plain"] == 1.0
    # the tool divides times, this divides rates: equal up to rounding
    ratio = rows["today"]["updates_per_s"] / rows["plain"]["updates_per_s"]
    assert rows["today"]["vs_plain"] == pytest.approx(ratio, rel=1e-12)


def test_plain_sac_steps_all_three_losses_and_moves_its_targets_by_tau():
    cfg = SACConfig(preset="custom", hidden_sizes=(16, 16), batch_size=32)
    sac = PlainSAC(cfg, obs_dim=OBS_DIM, act_dim=2, seed=0)
    batch = filled_replay(64).sample(32)
    target_before = [p.clone() for p in sac.q1_target.parameters()]
    actor_before = [p.clone() for p in sac.actor_trunk.parameters()]
    alpha_before = sac.log_alpha.item()
    sac.update(batch)
    for old, online, new in zip(target_before, sac.q1.parameters(), sac.q1_target.parameters(), strict=True):
        torch.testing.assert_close(new, (1 - cfg.tau) * old + cfg.tau * online)
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, sac.actor_trunk.parameters(), strict=True))
    assert sac.log_alpha.item() != alpha_before


def test_every_variant_times_real_updates(tmp_path):
    # each row of the table must build its learner and run; a variant whose settings the config
    # rejects (e.g. a removed or renamed sac setting) would fail here, not in a benchmark run hours later
    out = tmp_path / "rows.json"
    argv = ["--presets", "2x64", "--batches", "32", "--threads", "1", "--variants", *VARIANTS]
    main([*argv, "--repeats", "1", "--updates", "2", "--replay-rows", "256", "--json", str(out)])
    rows = json.loads(out.read_text())
    assert [row["variant"] for row in rows] == list(VARIANTS)
    assert all(row["updates_per_s"] > 0 for row in rows)


def test_a_learner_group_is_timed_beside_one_learner(tmp_path):
    out = tmp_path / "rows.json"
    argv = ["--presets", "2x64", "--batches", "32", "--threads", "1", "--learners", "1", "2"]
    main([*argv, "--repeats", "1", "--updates", "2", "--replay-rows", "256", "--json", str(out)])
    rows = {row["learners"]: row for row in json.loads(out.read_text())}
    assert set(rows) == {1, 2}
    assert rows[1]["ratio"] == 1.0 and rows[1]["group_share"] == 0.0
    assert rows[2]["updates_per_s"] > 0 and 0.0 < rows[2]["group_share"] < 1.0
    assert rows[2]["ratio"] == pytest.approx(rows[2]["updates_per_s"] / rows[1]["updates_per_s"], rel=1e-12)
