"""experiments/ladders.py, the L4 rung's pieces without real training time: a run forked from another run's
checkpoint and replay continues it (``run_dir.fork_run``), the fork's times count from the start
point, and the start point's stopping rule reads the curriculum phase."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from rvop_dist.config import load_config
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import latest_checkpoint
from rvop_dist.train.driver import run
from rvop_dist.train.run_dir import RunDirError, fork_new_streams, fork_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import ladders  # noqa: E402

DEBUG = ROOT / "configs" / "debug.yaml"


def test_a_fork_continues_its_start_with_the_start_replay_and_leaves_it_as_it_was(tmp_path):
    start = tmp_path / "start"
    first = run(load_config([DEBUG], [f"run.run_dir={start}", "replay.snapshot=true"]), LocalBackend())
    before = sorted(p.name for p in (start / "checkpoints").iterdir())
    source_ckpt = latest_checkpoint(start)
    assert source_ckpt is not None and list(source_ckpt.glob("replay-*.arrow"))

    arm, keep = tmp_path / "arm", tmp_path / "keep"
    keep.mkdir()
    origin = ladders.fork_start(start, arm, keep)
    assert origin["counters"]["env_steps"] == first.counters.env_steps
    assert (keep / source_ckpt.name / "learner.pt").is_file()  # the curve's first point
    # As `launch --resume ARM --config configs/ladder_L4.yaml` does: the run's config, then the rung's.
    cfg = load_config(
        [arm / "config.yaml", ROOT / "configs" / "ladder_L4.yaml"],
        [f"run.run_dir={arm}", "train.total_env_steps=260", "replay.snapshot=false"],
    )
    assert set(cfg.train.curriculum[0].scenes) == {"2-3", "2-4", "1-3", "1-4"}
    more = run(cfg, LocalBackend(), resume=True)
    assert more.counters.env_steps > first.counters.env_steps  # continued, not restarted
    assert more.counters.updates > first.counters.updates
    assert sorted(p.name for p in (start / "checkpoints").iterdir()) == before  # the start is untouched
    assert f"run_dir: {start}" in (start / "config.yaml").read_text()

    points = [{"wall_s": 100.0, "robot_transitions": 500, "updates": 70, "robot_success": 0.5}]
    start_counters = {"wall_seconds": 40.0, "robot_transitions": 200, "updates": 20}
    shifted = ladders.bench_learning.from_start(points, {"counters": start_counters})
    assert shifted[0] == {"wall_s": 60.0, "robot_transitions": 300, "updates": 50, "robot_success": 0.5}
    assert ladders.bench_learning.from_start(points, None) is points


def _arm_after_resume(start: Path, arm: Path, new_streams: int | None) -> dict:
    """Fork ``start`` into ``arm`` (new streams or not), resume 60 env steps on, and return the
    state of the arm's last checkpoint: the actor's weights and the workers' lanes."""
    import torch

    fork_run(start, arm, new_streams=new_streams)
    cfg = load_config([arm / "config.yaml"], [f"run.run_dir={arm}", "train.total_env_steps=260"])
    run(cfg, LocalBackend(), resume=True)
    last = latest_checkpoint(arm)
    assert last is not None
    learner = torch.load(last / "learner.pt", weights_only=True)
    workers = torch.load(last / "workers.pt", weights_only=True)
    return {"checkpoint": last, "actor": learner["actor"], "workers": workers}


def _same(a, b) -> bool:
    import torch

    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, torch.Tensor):
        return a.shape == b.shape and bool(torch.equal(a, b))
    return a == b


def test_forks_with_new_streams_are_repeats_of_their_own_and_each_repeat_is_reproducible(tmp_path):
    start = tmp_path / "start"
    run(load_config([DEBUG], [f"run.run_dir={start}", "replay.snapshot=true"]), LocalBackend())
    plain = _arm_after_resume(start, tmp_path / "plain", None)
    two = _arm_after_resume(start, tmp_path / "two", 2)
    two_again = _arm_after_resume(start, tmp_path / "two-again", 2)
    three = _arm_after_resume(start, tmp_path / "three", 3)
    # the same integer: the same run, bit for bit; another integer (or none): another run
    assert _same(two["actor"], two_again["actor"]) and _same(two["workers"], two_again["workers"])
    assert not _same(two["actor"], plain["actor"]) and not _same(two["actor"], three["actor"])
    assert not _same(two["workers"], three["workers"])
    # applied once, at the forked checkpoint: a later resume of the arm continues its own streams
    forked = json.loads((tmp_path / "two" / "fork.json").read_text())
    assert forked["new_streams"] == 2 and forked["checkpoint"] != two["checkpoint"].name
    assert fork_new_streams(tmp_path / "two", tmp_path / "two" / "checkpoints" / forked["checkpoint"]) == 2
    assert fork_new_streams(tmp_path / "two", two["checkpoint"]) is None
    assert fork_new_streams(tmp_path / "plain", two["checkpoint"]) is None
    assert fork_new_streams(tmp_path / "not-a-fork", two["checkpoint"]) is None


def test_a_fork_without_the_replay_refills_it_from_empty_and_keeps_the_learner(tmp_path, caplog):
    import torch

    start = tmp_path / "start"
    first = run(load_config([DEBUG], [f"run.run_dir={start}", "replay.snapshot=true"]), LocalBackend())
    arm, keep = tmp_path / "arm", tmp_path / "keep"
    keep.mkdir()
    origin = ladders.fork_start(start, arm, keep, replay=False)
    forked = arm / "checkpoints" / origin["checkpoint"]
    assert origin["replay"] is False and not list(forked.glob("replay-*.arrow"))
    assert list((start / "checkpoints" / origin["checkpoint"]).glob("replay-*.arrow"))  # the start keeps it
    saved = torch.load(forked / "learner.pt", weights_only=True)
    source = torch.load(start / "checkpoints" / origin["checkpoint"] / "learner.pt", weights_only=True)
    assert _same(saved["actor"], source["actor"])  # the learner is the start's
    cfg = load_config([arm / "config.yaml"], [f"run.run_dir={arm}", "train.total_env_steps=300"])
    with caplog.at_level("WARNING"):
        more = run(cfg, LocalBackend(), resume=True)
    assert "EMPTY replay buffer" in caplog.text  # said, not silent
    assert more.counters.updates > first.counters.updates  # it trains on the rows it refilled


def test_fork_refuses_a_used_folder_and_a_start_without_checkpoint(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "config.yaml").write_text("run: {}\n")
    with pytest.raises(RunDirError, match="no checkpoint"):
        fork_run(tmp_path / "empty", tmp_path / "new")
    with pytest.raises(RunDirError, match="already holds a run"):
        fork_run(tmp_path / "empty", tmp_path / "empty")
    with pytest.raises(SystemExit, match="make-start"):
        ladders.fork_start(tmp_path / "missing", tmp_path / "arm", tmp_path)


def test_the_start_point_stops_on_the_logged_curriculum_phase(tmp_path):
    assert ladders.read_phase(tmp_path) == -1
    (tmp_path / "metrics.csv").write_text(
        "step,wall_time,name,value\n10,1.0,curriculum/phase,1\n20,2.0,charts/success_rate,0.5\n"
        "30,3.0,curriculum/phase,2\n40,4.0,time/updates,9\n"
    )
    assert ladders.read_phase(tmp_path) == ladders.L4_START_PHASE == 2


def test_the_start_rule_counts_training_seconds_past_the_phase_across_a_resume(tmp_path):
    assert ladders.training_past_phase(tmp_path, 2) == (None, 0.0)
    (tmp_path / "metrics.csv").write_text(
        "step,wall_time,name,value\n"
        "10,5.0,time/wall_seconds,100\n10,5.0,curriculum/phase,1\n"
        "20,9.0,time/wall_seconds,200\n20,9.0,curriculum/phase,2\n"
        # a resumed segment: the host's clock starts again, the loop's clock goes on
        "30,1.0,time/wall_seconds,260\n30,1.0,curriculum/phase,2\n40,2.0,time/wall_seconds,900\n40,2.0,cur"
    )
    assert ladders.training_past_phase(tmp_path, 2) == (200.0, 900.0)
    assert ladders.training_past_phase(tmp_path, 3) == (None, 900.0)


def test_make_start_keeps_a_finished_start_and_refuses_a_folder_it_cannot_resume(tmp_path, capsys):
    record = {"seed": 1, "checkpoint": "ckpt-x", "curriculum_phase": 2}
    (tmp_path / "seed1-start.json").write_text(json.dumps(record))
    assert ladders.make_start(1, tmp_path, [], [], 60, 0) == record
    assert "made before" in capsys.readouterr().out
    (tmp_path / "seed2").mkdir()
    with pytest.raises(SystemExit, match="no checkpoint to resume"):
        ladders.make_start(2, tmp_path, [], [], 60, 0)


def test_a_start_cut_short_writes_no_record_so_the_same_command_resumes_it(tmp_path, monkeypatch, capsys):
    from types import SimpleNamespace

    def stopped(cmd, run_dir, keep, log_path, budget_s, **kwargs):  # a SIGINT before phase 2
        run_dir.mkdir(parents=True)
        (run_dir / "metrics.csv").write_text(
            "step,wall_time,name,value\n9,0,time/wall_seconds,300\n9,0,curriculum/phase,0\n"
        )
        return SimpleNamespace(returncode=130), None, 300.0

    monkeypatch.setattr(ladders.bench_learning, "supervise", stopped)
    with pytest.raises(SystemExit):
        ladders.make_start(1, tmp_path, [], [], 3600, 0)
    assert not (tmp_path / "seed1-start.json").exists()  # else the queue would skip the start
    assert "run the same command again" in capsys.readouterr().out


def test_l4_is_a_forking_rung_on_the_crossings():
    ladder = ladders.LADDERS["L4"]
    assert ladders.FORKING == {"L4"} and ladder.budget_s == 45 * 60
    assert {"2-3", "2-4"} <= set(ladder.scenes)
    cfg = load_config([ROOT / p for p in ladders.L4_START_CONFIGS], list(ladders.L4_START_SETS))
    # the start begins as the shipped run began (10 Hz, gate ratio 1/3, lr 5e-4) ...
    assert cfg.env.control.hz == 10 and cfg.env.gate_ratio is not None and cfg.sac.lr == 5e-4
    assert cfg.replay.snapshot and cfg.train.curriculum_gate > 0
    assert len(cfg.train.curriculum) > ladders.L4_START_PHASE
    # ... and its arms switch to what the shipped run switched to later (25 Hz, own gates, lr 2e-4)
    arm = load_config(
        [*(ROOT / p for p in ladders.L4_START_CONFIGS), ROOT / "configs" / "ladder_L4.yaml"],
        list(ladders.L4_START_SETS),
    )
    assert arm.env.control.hz == 25 and arm.env.gate_ratio is None and arm.sac.lr == 2e-4


def test_the_screens_rungs_live_here_and_the_tool_keeps_its_own():
    assert set(ladders.bench_learning.LADDERS) == {"L1", "L3"}
    assert set(ladders.LADDERS) == {"L1", "L2", "L3", "L4"}
    with pytest.raises(SystemExit):  # only L4 has a start point
        ladders.main(["--ladder", "L2", "--make-start"])
