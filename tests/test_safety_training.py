"""safety.in_training (issue 25): the rollout workers pass the policy's actions through the
evaluation's safety filter before the env steps, and replay stores the executed, filtered action.
Off (the default) the rollout is the raw policy's; a filter that leaves every action alone
changes nothing, bit for bit."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from rvop_dist.config import load_config
from rvop_dist.safety import SafetyConfig, command_velocity
from rvop_dist.train import rollout
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.driver import run
from rvop_dist.train.rollout import OPEN_ACTION_LIMIT, RolloutWorker

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"  # circle:N=2,r=1.5


def worker(safety: SafetyConfig | None, seed: int = 3) -> RolloutWorker:
    cfg = load_config([DEBUG], [])
    return RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=seed, gamma=0.99, safety=safety)


def drive_at_each_other(w: RolloutWorker) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Replace the policy by one that drives each robot straight at the other at v_max; record
    what it asked for and what the env executed."""
    asked: list[np.ndarray] = []
    executed: list[np.ndarray] = []
    step = w.env.step

    def act(obs, deterministic, rng=None, noise=None):
        sim = w.env.sim
        d = sim.positions[::-1] - sim.positions
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        c, s = np.cos(sim.headings), np.sin(sim.headings)
        body = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        asked.append(body.astype(np.float32))
        return asked[-1]

    def record(actions):
        executed.append(np.array(actions))
        return step(actions)

    w.policy.version = 0  # the policy acts (no warm-up): collect at a late env step
    w.policy.act = act  # type: ignore[method-assign]
    w.env.step = record  # type: ignore[method-assign]
    return asked, executed


def test_off_by_default_and_then_the_filter_is_never_called(monkeypatch):
    assert load_config([DEBUG], []).safety.in_training is False

    def no_filter(*args, **kwargs):
        raise AssertionError("the filter ran with safety.in_training off")

    monkeypatch.setattr(rollout, "filter_and_count", no_filter)
    batch, stats = worker(None).collect(30)
    assert len(batch) > 0 and stats.safety is None


def test_a_filter_that_never_acts_leaves_the_rollout_bit_identical():
    """A 1 ms horizon: no contact is that close, so every (random, warm-up) action is safe and is
    stored as sampled; rows, observations and rewards equal the unfiltered worker's."""
    raw, raw_stats = worker(None).collect(40)
    filtered, stats = worker(SafetyConfig(horizon=1e-3)).collect(40)
    assert stats.safety is not None and stats.safety.steps == len(filtered) and stats.safety.acted == 0
    for name in type(raw).FIELDS:
        a, b = getattr(raw, name), getattr(filtered, name)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
    assert [e.__dict__ for e in raw_stats.episodes] == [e.__dict__ for e in stats.episodes]


def test_head_on_the_executed_filtered_action_is_stored():
    """Both robots drive straight at each other at 1 m/s from rest. ORCA's half-plane (each robot
    takes half): the speed towards the other stays <= (D - 2 r - margin) / (2 tau), and the minimal
    change reaches that bound. Replay holds exactly the action the env executed."""
    tau, margin = 10.0, 0.03
    w = worker(SafetyConfig(margin=margin, horizon=tau, dynamics="holonomic"))  # the bound below is its
    asked, executed = drive_at_each_other(w)
    w._start_episode(w.lanes[0], 10**6, 0)
    sim = w.env.sim
    assert not sim.velocities.any()  # at rest
    gap = np.linalg.norm(sim.positions[1] - sim.positions[0]) - 2 * w.env.seen_radius - margin
    towards = (sim.positions[::-1] - sim.positions) / np.linalg.norm(sim.positions[1] - sim.positions[0])
    headings = sim.headings.copy()
    batch, stats = w.collect(5, env_steps_so_far=10**6)

    assert stats.safety is not None and stats.safety.acted == stats.safety.steps == 10  # every command
    assert stats.safety.change > 0
    np.testing.assert_array_equal(batch.action, np.concatenate(executed))  # stored == executed
    assert batch.action.dtype == np.float32 and np.all(np.abs(batch.action) <= OPEN_ACTION_LIMIT)
    assert not np.isin(batch.action, np.concatenate(asked)).any()  # every one changed
    first = command_velocity(batch.action[:2], headings, w.env.cfg.robot.max_speed)
    closing = np.einsum("ij,ij->i", first, towards)
    bound = gap / (2 * tau)  # ~0.13 m/s instead of 1 m/s
    assert np.all(closing <= bound + 1e-6) and np.all(closing >= bound - 1e-6)


def test_a_safe_command_is_stored_unchanged():
    """The same drive at each other, 3 m apart, with a 0.1 s horizon: no contact within it, so the
    sampled action is stored bit for bit."""
    w = worker(SafetyConfig(horizon=0.1))
    asked, executed = drive_at_each_other(w)
    batch, stats = w.collect(3, env_steps_so_far=10**6)
    assert stats.safety is not None and stats.safety.acted == 0
    np.testing.assert_array_equal(batch.action, np.concatenate(asked))
    np.testing.assert_array_equal(np.concatenate(executed), np.concatenate(asked))


@pytest.mark.parametrize("on", [False, True])
def test_the_training_metrics_say_how_often_the_filter_acted(tmp_path, on):
    switch = f"safety.in_training={str(on).lower()}"
    # a 5 s horizon: random warm-up actions on the 3 m swap come within it (at 1 s they barely do)
    overrides = [f"run.run_dir={tmp_path}", "train.total_env_steps=100", "safety.horizon=5", switch]
    run(load_config([DEBUG], overrides), LocalBackend())
    with open(tmp_path / "metrics.csv", newline="") as fh:
        rows = [(r["name"], float(r["value"])) for r in csv.DictReader(fh) if r["name"].startswith("safety/")]
    if not on:
        assert rows == []
        return
    rates = [v for name, v in rows if name == "safety/acted_rate"]
    changes = [v for name, v in rows if name == "safety/mean_change"]
    assert len(rates) == len(changes) >= 5  # a row per chunk (debug: log_every_seconds 0)
    assert all(0 <= r <= 1 for r in rates) and all(c >= 0 for c in changes)
    assert max(rates) > 0 and max(changes) > 0  # random warm-up actions on a 3 m swap get filtered
