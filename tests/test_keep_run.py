"""experiments/keep_run.py: a run's latest checkpoint kept with a compressed, trimmed, split replay, and
put back as a run folder that resumes; damage to a kept part is caught on restore."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from rvop_dist.config import load_config
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import checkpoint_problem, latest_checkpoint
from rvop_dist.train.driver import run
from rvop_dist.train.replay import ReplayBuffer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import keep_run  # noqa: E402

DEBUG = ROOT / "configs" / "debug.yaml"


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("src") / "run"
    extra = ["replay.snapshot=true", "run.keep_weights=true", "run.checkpoint_minutes=0.00001"]
    run(load_config([DEBUG], [f"run.run_dir={run_dir}", *extra]), LocalBackend())
    return run_dir


def rows_of(folder: Path) -> ReplayBuffer:
    return ReplayBuffer.from_snapshot(folder / "replay-0.arrow")


def test_kept_and_restored_run_resumes_with_the_newest_rows_and_the_same_counters(source, tmp_path):
    original = latest_checkpoint(source)
    full = rows_of(original)
    kept = tmp_path / "kept"
    record = keep_run.keep(source, kept, replay_rows=100, part_mb=0.01)  # 10 KiB parts: several
    entry = record["replay"][0]
    assert entry["rows"] == len(full) > 100 and entry["kept_rows"] == 100 and record["trimmed"]
    assert len(entry["parts"]) > 1 and all(p.stat().st_size <= 0.01 * 2**20 for p in kept.rglob("*.part-*"))

    restored = keep_run.restore(kept, tmp_path / "run")
    assert checkpoint_problem(restored) is None
    for name in ("learner.pt", "workers.pt", "counters.json"):  # byte for byte
        assert (restored / name).read_bytes() == (original / name).read_bytes()
    learners = sorted((source / "kept").glob("ckpt-*/learner.pt"))  # the learning curve travels too
    assert len(learners) > 2 and record["kept_weights"] == [p.parent.name for p in learners]
    for file in learners:
        assert (tmp_path / "run" / "kept" / file.parent.name / file.name).read_bytes() == file.read_bytes()
    trimmed = rows_of(restored)
    newest = np.arange(len(full) - 100, len(full))  # the ring has not wrapped in a debug run
    np.testing.assert_array_equal(trimmed._data["obs"][:100], full._data["obs"][newest])
    assert trimmed.inserted_total == full.inserted_total and trimmed.rng_state() == full.rng_state()

    cfg = load_config(
        [tmp_path / "run" / "config.yaml"], [f"run.run_dir={tmp_path / 'run'}", "train.total_env_steps=260"]
    )
    before = json.loads((original / "counters.json").read_text())["counters"]
    more = run(cfg, LocalBackend(), resume=True)
    assert more.counters.env_steps > before["env_steps"] and more.counters.updates > before["updates"]


def test_a_damaged_part_or_a_used_folder_is_refused(source, tmp_path):
    kept = tmp_path / "kept"
    keep_run.keep(source, kept, replay_rows=None, part_mb=0.01)
    with pytest.raises(SystemExit, match="exists"):
        keep_run.keep(source, kept, replay_rows=None, part_mb=0.01)
    part = sorted(kept.rglob("*.part-001"))[0]
    part.write_bytes(part.read_bytes()[:-1] + b"\0")
    with pytest.raises(SystemExit, match="damaged"):
        keep_run.restore(kept, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_the_restore_hint_names_a_kept_copy_in_the_repository_relative_to_it(tmp_path):
    inside = keep_run.REPO / "models" / "l4-start" / "seed1"
    assert keep_run._shown(inside) == "models/l4-start/seed1"
    assert keep_run._shown(tmp_path / "kept") == str((tmp_path / "kept").resolve())  # outside: absolute
