"""Fault accounting without Ray: a lost learner ends the run with one line naming the checkpoint a
resume continues from; rows a restarted shard lost are counted so every checkpoint still adds up;
restarts and lost calls are counted apart. (The same paths on Ray: tools/soak_faults.py.)"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from rvop_dist import cli
from rvop_dist.config import load_config
from rvop_dist.train.backend import Future, LearnerLost, LocalBackend
from rvop_dist.train.checkpoint import audit_checkpoint, latest_checkpoint, rewrite_manifest
from rvop_dist.train.driver import run
from rvop_dist.train.shard import ReplayShard

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"


def debug_config(run_dir: Path, *extra: str):
    return load_config([DEBUG], [f"run.run_dir={run_dir}", *extra])


class _Lost(Future[dict]):
    def result(self) -> dict:
        raise LearnerLost("the learner actor was lost (ActorDiedError: killed by a test)")


class _LearnerDiesBackend(LocalBackend):
    """The learner's ``die_at``-th train call is lost, as a killed learner actor's would be."""

    def __init__(self, die_at: int) -> None:
        super().__init__()
        self.die_at = die_at

    def learner(self, *args, **kwargs):
        inner, backend = super().learner(*args, **kwargs), self

        class Dying:
            calls = 0

            def train(self, num_updates, *, progress):
                Dying.calls += 1
                return (
                    _Lost() if Dying.calls == backend.die_at else inner.train(num_updates, progress=progress)
                )

            def __getattr__(self, name):
                return getattr(inner, name)

        return Dying()


def test_a_lost_learner_stops_the_run_with_the_checkpoint_to_resume_from(tmp_path):
    cfg = debug_config(tmp_path / "r", "train.total_env_steps=400", "run.checkpoint_minutes=0.0001")
    with pytest.raises(LearnerLost) as caught:
        run(cfg, _LearnerDiesBackend(die_at=6))
    kept = latest_checkpoint(tmp_path / "r")
    assert kept is not None and audit_checkpoint(kept)["consistent"]
    message = str(caught.value)
    assert f"--resume {tmp_path / 'r'}" in message and kept.name in message and "killed by a test" in message
    resumed = run(cfg, LocalBackend(), resume=True)  # and the resume goes on to the budget
    assert resumed.counters.env_steps == 400


def test_the_cli_says_a_lost_learner_in_one_line_with_exit_3(monkeypatch, capsys):
    def lose(args):
        raise LearnerLost(
            "the learner actor was lost (ActorDiedError: gone); `rvop-dist launch --resume R` ..."
        )

    monkeypatch.setattr(cli, "_launch", lose)
    assert cli.main(["launch", "--local"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "rvop-dist: training stopped: the learner actor was lost (ActorDiedError: gone); "
        "`rvop-dist launch --resume R` ..."
    ]


def test_launch_with_learner_restarts_resumes_after_a_lost_learner(tmp_path, monkeypatch, caplog):
    """--learner-restarts 1: the lost learner's run goes on from its last checkpoint, in the same
    command, to its budget; without it the command ends with exit status 3."""
    died: list[int] = []

    class DiesOnce(_LearnerDiesBackend):
        def __init__(self) -> None:
            super().__init__(die_at=6 if not died else 0)  # 0: never (calls count from 1)
            died.append(1)

    monkeypatch.setattr(cli, "LocalBackend", DiesOnce)
    argv = ["launch", "--local", "--config", str(DEBUG), "--set", "run.checkpoint_minutes=0.0001"]
    assert cli.main([*argv, "--set", f"run.run_dir={tmp_path / 'a'}"]) == 3
    died.clear()
    with caplog.at_level("WARNING"):
        assert cli.main([*argv, "--set", f"run.run_dir={tmp_path / 'b'}", "--learner-restarts", "1"]) == 0
    assert "resuming from it (--learner-restarts: 0 left)" in caplog.text
    assert audit_checkpoint(latest_checkpoint(tmp_path / "b"))["env_steps"] == 200


class _ShardRestartsBackend(LocalBackend):
    """Keeps its shards, so a test can 'restart' one from an older snapshot, as Ray would."""

    def __init__(self) -> None:
        super().__init__()
        self.shards: list = []

    def replay_shard(self, *args, **kwargs):
        handle = super().replay_shard(*args, **kwargs)
        self.shards.append(handle)
        return handle


def test_rows_a_restarted_shard_lost_are_counted_and_every_checkpoint_adds_up(tmp_path):
    cfg = debug_config(
        tmp_path / "r", "train.total_env_steps=600", "replay.num_shards=2", "run.checkpoint_minutes=0.0001"
    )
    backend = _ShardRestartsBackend()
    written: list[Path] = []
    audits: list[dict] = []
    lost: list[int] = []

    first_snapshot = tmp_path / "replay-0-first.arrow"

    def restart_shard_0(folder: Path) -> None:
        written.append(folder)
        audits.append(audit_checkpoint(folder))  # audited as written: clean-up keeps two
        if len(written) == 1:
            shutil.copy(folder / "replay-0.arrow", first_snapshot)
        if len(written) == 3:  # shard 0 dies and comes back from checkpoint 1's snapshot
            old = backend.shards[0].shard
            b = old.buffer
            new = ReplayShard(b.capacity, b.obs_dim, b.act_dim, seed=0, limiter=old.limiter)
            new.load_snapshot(str(first_snapshot))
            backend.shards[0].shard = new
            lost.append(b.inserted_total - new.buffer.inserted_total)

    summary = run(cfg, backend, on_checkpoint=restart_shard_0)
    assert len(audits) > 3 and all(a["consistent"] for a in audits), audits
    assert lost and lost[0] > 0
    assert [a["replay_rows_lost"] for a in audits[:3]] == [0, 0, 0]
    assert audits[3]["replay_rows_lost"] == lost[0] == summary.counters.replay_rows_lost


def test_an_inconsistent_checkpoint_is_reported(tmp_path):
    cfg = debug_config(tmp_path / "r")
    run(cfg, LocalBackend())
    folder = latest_checkpoint(tmp_path / "r")
    assert audit_checkpoint(folder)["consistent"]
    counters = folder / "counters.json"
    data = json.loads(counters.read_text())
    data["robot_transitions"] += 7
    counters.write_text(json.dumps(data))
    rewrite_manifest(folder)  # a checksum-valid file whose counts do not add up
    row = audit_checkpoint(folder)
    assert not row["consistent"] and "less 0 lost" in row["problem"]
