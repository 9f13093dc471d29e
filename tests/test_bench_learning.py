"""tools/bench_learning.py --checkpoints: time to target from the checkpoints of another run."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest

from rvop_dist.config import load_config
from rvop_dist.eval import episodes
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.driver import run

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import bench_learning  # noqa: E402

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"


def test_checkpoints_of_another_run_are_evaluated_in_order(tmp_path, monkeypatch):
    one = run(load_config([DEBUG], [f"run.run_dir={tmp_path / 'a'}"]), LocalBackend())
    longer = load_config([DEBUG], [f"run.run_dir={tmp_path / 'a'}", "train.total_env_steps=300"])
    two = run(longer, LocalBackend(), resume=True)
    assert two.counters.updates > one.counters.updates
    quick = dataclasses.replace(bench_learning.LADDERS["L1"], episodes=1, scenes=("2-2",))
    monkeypatch.setitem(bench_learning.LADDERS, "L1", quick)

    out = tmp_path / "out"
    # Named twice (run folder and one checkpoint in it): each checkpoint is evaluated once.
    first = sorted((tmp_path / "a" / "checkpoints").glob("ckpt-*"))[0]
    argv = ["--ladder", "L1", "--checkpoints", str(tmp_path / "a"), str(first), "--out", str(out)]
    assert bench_learning.main([*argv, "--eval-workers", "1"]) == 0

    record = json.loads((out / "result.json").read_text())
    points = record["seeds"][0]["points"]
    assert [p["updates"] for p in points] == sorted(p["updates"] for p in points)
    assert len(points) == len({p["checkpoint"] for p in points}) >= 2
    assert points[-1]["updates"] == two.counters.updates
    assert all(set(p["per_scene"]) == {"2-2"} for p in points)
    assert (out / "curves.png").stat().st_size > 0

    # Run again after a stop that cut the last line: the whole points are reused, the rest redone.
    lines = (out / "points.jsonl").read_text().splitlines()
    assert len(lines) == len(points)
    (out / "points.jsonl").write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    evaluated = []
    real_evaluate = episodes.evaluate
    monkeypatch.setattr(
        "rvop_dist.eval.episodes.evaluate", lambda *a, **k: evaluated.append(a) or real_evaluate(*a, **k)
    )
    assert bench_learning.main([*argv, "--eval-workers", "1"]) == 0
    assert len(evaluated) == len(points) - 1
    again = json.loads((out / "result.json").read_text())["seeds"][0]["points"]
    assert again[0] == points[0] and [p["checkpoint"] for p in again] == [p["checkpoint"] for p in points]


def test_checkpoints_must_name_one(tmp_path):
    with pytest.raises(SystemExit, match="no checkpoint"):
        bench_learning.find_checkpoints([tmp_path])


def test_machine_pace_times_real_updates_on_one_thread():
    import torch

    threads = torch.get_num_threads()
    pace = bench_learning.machine_pace(seconds=0.3)
    assert pace["seconds"] >= 0.3 and pace["updates_per_s"] > 0
    assert torch.get_num_threads() == threads  # the caller's setting is put back
