"""A stopped and resumed run is the run it continues: in local mode it ends bit-identical to the
straight run (weights, optimisers, alpha, normaliser, replay rows, counters, metrics.csv apart
from its wall-clock values), however often it is stopped, by a stop request or SIGTERM mid-chunk."""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from rvop_dist.config import load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.train import driver
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint, load_workers
from rvop_dist.train.driver import run
from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.train.rollout import RolloutWorker
from rvop_dist.train.run_dir import RunDirError
from rvop_dist.types import Batch

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"
BASE = ["run.seed=31", "train.updates_per_transition=0.5", "train.total_env_steps=300"]
SCENE = "circle:N=2,r=1.5"


def config(run_dir: Path, *extra: str, files: tuple[Path, ...] = ()):
    return load_config([DEBUG, *files], [f"run.run_dir={run_dir}", *BASE, *extra])


def run_straight(run_dir: Path, *extra: str, files: tuple[Path, ...] = ()) -> None:
    run(config(run_dir, *extra, files=files), LocalBackend())


def run_stopped(run_dir: Path, stops: list[int], *extra: str, files=(), sigterm: bool = False) -> int:
    """Run, stopped after chunk ``stops[k]`` of segment k (by a stop request, or by SIGTERM half-way
    through that chunk), then resumed until done; returns the number of segments."""
    segments = 0
    for k, at in enumerate([*stops, None]):
        stop = threading.Event()
        with pytest.MonkeyPatch.context() as patch:
            if at is not None:
                _stop_in_chunk(patch, at, stop, sigterm=sigterm)
            summary = run(config(run_dir, *extra, files=files), LocalBackend(), resume=k > 0, stop=stop)
        segments += 1
        assert summary.interrupted == (at is not None)
    return segments


def _stop_in_chunk(patch: pytest.MonkeyPatch, chunk: int, stop: threading.Event, *, sigterm: bool) -> None:
    calls = {"chunks": 0, "steps": 0, "signalled": 0}
    collect, step = RolloutWorker.collect, MultiRobotEnv.step

    def counting_collect(self, *args, **kwargs):
        calls["chunks"] += 1
        out = collect(self, *args, **kwargs)
        if calls["chunks"] == chunk and not sigterm:
            stop.set()
        return out

    def signalling_step(self, actions):
        calls["steps"] += 1
        if sigterm and calls["chunks"] == chunk and not calls["signalled"] and calls["steps"] % 20 == 10:
            calls["signalled"] = 1  # once, half-way through the chunk (a second one stops at once)
            os.kill(os.getpid(), signal.SIGTERM)
        return step(self, actions)

    patch.setattr(RolloutWorker, "collect", counting_collect)
    patch.setattr(MultiRobotEnv, "step", signalling_step)


# --------------------------------------------------------------------------- what must be equal

WALL_CLOCK = ("time/wall_seconds", "eval/wall_seconds")


def _metric_rows(run_dir: Path) -> list[tuple[str, str, str]]:
    """metrics.csv without its wall-clock values: the time column and timings in seconds."""
    rows = []
    with open(run_dir / "metrics.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            name = row["name"]
            wall = name in WALL_CLOCK or name.endswith(("_s", "per_s"))
            rows.append((row["step"], name, "" if wall else row["value"]))
    return rows


def _tensors(tree, path=""):
    if isinstance(tree, torch.Tensor):
        yield path, tree
    elif isinstance(tree, dict):
        for key, value in tree.items():
            yield from _tensors(value, f"{path}/{key}")
    elif isinstance(tree, list | tuple):
        for i, value in enumerate(tree):
            yield from _tensors(value, f"{path}[{i}]")


def assert_same_run(a: Path, b: Path, shards: int = 1) -> None:
    state_a, counters_a = load_checkpoint(a)
    state_b, counters_b = load_checkpoint(b)
    quiet = {"wall_seconds"}
    assert {k: v for k, v in counters_a["counters"].items() if k not in quiet} == {
        k: v for k, v in counters_b["counters"].items() if k not in quiet
    }
    tensors_a, tensors_b = dict(_tensors(state_a)), dict(_tensors(state_b))
    assert tensors_a.keys() == tensors_b.keys()
    differ = [name for name, t in tensors_a.items() if not torch.equal(t, tensors_b[name])]
    assert not differ, f"{len(differ)} of {len(tensors_a)} learner tensors differ: {differ[:5]}"
    for j in range(shards):
        rows_a = ReplayBuffer.from_snapshot(latest_checkpoint(a) / f"replay-{j}.arrow").state_dict()
        rows_b = ReplayBuffer.from_snapshot(latest_checkpoint(b) / f"replay-{j}.arrow").state_dict()
        assert rows_a["inserted_total"] == rows_b["inserted_total"] > 0
        assert rows_a["rng_state"] == rows_b["rng_state"]
        for name in Batch.FIELDS:
            np.testing.assert_array_equal(rows_a["data"][name], rows_b["data"][name], err_msg=name)
    assert _metric_rows(a) == _metric_rows(b)


# --------------------------------------------------------------------------- the cases


def test_stopped_twice_ends_bit_identical(tmp_path):
    run_straight(tmp_path / "straight")
    assert run_stopped(tmp_path / "stopped", [3, 4]) == 3
    assert_same_run(tmp_path / "straight", tmp_path / "stopped")


def test_a_finished_run_extended_by_resume_ends_bit_identical(tmp_path):
    """A run that reached its budget (its owed updates done, the final checkpoint written) and is
    then resumed with a larger one ends where the straight run to the larger budget does."""
    run_straight(tmp_path / "straight", "train.total_env_steps=400")
    run(config(tmp_path / "extended", "train.total_env_steps=200"), LocalBackend())
    run(config(tmp_path / "extended", "train.total_env_steps=400"), LocalBackend(), resume=True)
    assert_same_run(tmp_path / "straight", tmp_path / "extended")


@pytest.mark.parametrize(
    "extra",
    [
        pytest.param(["replay.num_shards=2"], id="two-shards"),
        pytest.param(["train.n_step=2"], id="n-step"),
        pytest.param(["safety.in_training=true"], id="safety-in-training"),
        pytest.param(["rollout.envs_per_worker=3", "train.n_step=2"], id="three-envs-per-worker"),
        pytest.param(
            [f"train.idle_eval_scenes={SCENE}", "train.idle_eval_local=true", "train.idle_eval_layouts=2"]
            + ["train.updates_per_transition=2.0", "train.total_env_steps=200"],
            id="idle-eval",
        ),
    ],
)
def test_resume_is_exact_with(tmp_path, extra):
    shards = 2 if "replay.num_shards=2" in extra else 1
    run_straight(tmp_path / "straight", *extra)
    run_stopped(tmp_path / "stopped", [4], *extra)
    assert_same_run(tmp_path / "straight", tmp_path / "stopped", shards)
    if "train.idle_eval_local=true" in extra:  # it really ran: an episode is in progress
        evaluator = load_workers(latest_checkpoint(tmp_path / "stopped"))[0]["idle_eval"]
        assert evaluator is not None and evaluator["episode"] is not None


def test_resume_is_exact_with_the_curriculum_gate(tmp_path):
    phases = {
        "train": {
            "curriculum": [
                {"scenes": {SCENE: 1.0}, "until_env_steps": 100_000},
                {"scenes": {"circle:N=3,r=1.5": 1.0}, "until_env_steps": 200_000},
            ],
            "curriculum_gate": 0.5,
            "curriculum_gate_episodes": 150,
            "warmup_env_steps": 0,
        },
        # Every robot is at its goal after one step: one-step episodes that succeed, so the gate's
        # 150-episode window fills across the stop (100 episodes before it).
        "env": {"reward": {"reach_distance": 10.0}},
    }
    gate = tmp_path / "gate.yaml"
    gate.write_text(yaml.safe_dump(phases))
    run_straight(tmp_path / "straight", files=(gate,))
    run_stopped(tmp_path / "stopped", [5], files=(gate,))
    assert_same_run(tmp_path / "straight", tmp_path / "stopped")
    _, counters = load_checkpoint(tmp_path / "stopped")
    assert counters["counters"]["curriculum_phase"] == 1  # the gate opened, counting across the stop


def test_sigterm_mid_chunk_finishes_the_chunk_and_resumes_exactly(tmp_path):
    run_straight(tmp_path / "straight")
    run_stopped(tmp_path / "stopped", [4], sigterm=True)
    assert_same_run(tmp_path / "straight", tmp_path / "stopped")


def test_a_checkpoint_counts_what_the_learner_did(tmp_path):
    """At every checkpoint the learner's version is the counted updates and the replay holds the
    counted rows (nothing in flight is left out)."""
    run_dir = tmp_path / "r"
    seen = []
    original = driver.Bookkeeping._write_checkpoint

    def checking(self, loop):
        path = original(self, loop)
        state, counters = load_checkpoint(path)
        rows = sum(ReplayBuffer.from_snapshot(path / f"replay-{j}.arrow").inserted_total for j in range(2))
        seen.append((state["version"], counters["updates"], rows, counters["robot_transitions"]))
        return path

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(driver.Bookkeeping, "_write_checkpoint", checking)
        run(config(run_dir, "replay.num_shards=2", "run.checkpoint_minutes=0.0001"), LocalBackend())
    assert len(seen) > 3
    for version, updates, rows, transitions in seen:
        assert version == updates and rows == transitions


def test_an_n_step_window_spans_collect_calls_and_a_saved_state(tmp_path):
    """Rows from collect(7) + [state saved, new worker] + collect(9) equal those of collect(16)."""
    cfg = config(tmp_path / "w", "train.n_step=3", "train.warmup_env_steps=1000")

    def worker() -> RolloutWorker:
        return RolloutWorker(cfg.env, cfg.train, (32, 32), seed=5, gamma=0.99, worker_id=1)

    whole, _ = worker().collect(16)
    first = worker()
    part1, _ = first.collect(7)
    nstep = first.lanes[0].nstep
    assert nstep is not None and nstep._pending  # windows are open across the calls
    second = worker()
    second.load_state_dict(first.state_dict())
    part2, _ = second.collect(9, env_steps_so_far=7)
    joined = Batch.concat([part1, part2])
    for name in Batch.FIELDS:
        np.testing.assert_array_equal(getattr(joined, name), getattr(whole, name), err_msg=name)


def test_a_checkpoint_from_before_exact_resume_is_refused_before_anything_is_written(tmp_path):
    """Old checkpoints (no worker or driver state), like a shipped model's, cannot be continued
    exactly: the resume is refused, naming what is missing, and the run folder stays as it was."""
    run_dir = tmp_path / "old"
    run(config(run_dir, "train.total_env_steps=100"), LocalBackend())
    folder = latest_checkpoint(run_dir)
    (folder / "manifest.json").unlink()  # an old checkpoint had none of these in it
    (folder / "workers.pt").unlink()
    counters = json.loads((folder / "counters.json").read_text())
    counters.pop("driver")
    (folder / "counters.json").write_text(json.dumps(counters))
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    with pytest.raises(RunDirError, match="holds no workers.pt and no driver state"):
        run(config(run_dir, "train.total_env_steps=200"), LocalBackend(), resume=True)
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
