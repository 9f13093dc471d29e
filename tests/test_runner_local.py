"""Local single-process mode end to end: run dir, metrics, checkpoints, resume, Ctrl-C, errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

from rvop_dist import cli
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint
from rvop_dist.config import load_config
from rvop_dist.train.sinks import read_metrics_csv
from rvop_dist.train.rollout import RolloutWorker
from rvop_dist.train.driver import run

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"


def debug_config(run_dir: Path, *extra: str):
    return load_config([DEBUG], [f"run.run_dir={run_dir}", *extra])


def test_local_run_writes_everything(tmp_path):
    summary = run(debug_config(tmp_path / "r"), LocalBackend())
    run_dir = summary.run_dir
    assert (run_dir / "config.yaml").is_file()
    assert list((run_dir / "tb").glob("events.*"))
    series = read_metrics_csv(run_dir / "metrics.csv")
    for key in ("charts/episode_return", "charts/success_rate", "charts/collision_rate", "reward/goal",
                "reward/robot_proximity", "losses/critic", "losses/actor", "alpha", "entropy",
                "time/updates_per_s", "time/robot_steps_per_s"):
        assert key in series, key
    c = summary.counters
    assert c.env_steps == 200 and c.episodes >= 1
    assert c.updates == int(c.robot_transitions * 0.25)
    ckpt = latest_checkpoint(run_dir)
    assert ckpt is not None and (ckpt / "replay-0.arrow").is_file()


def test_local_mode_does_not_import_ray(tmp_path):
    import subprocess

    code = (
        "import sys; from rvop_dist import cli; "
        f"rc = cli.main(['launch', '--local', '--config', r'{DEBUG}', '--run-dir', r'{tmp_path / 'x'}', "
        "'--set', 'train.total_env_steps=40']); "
        "assert rc == 0, rc; assert 'ray' not in sys.modules, 'local mode imported ray'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_same_seed_same_learning(tmp_path):
    a = run(debug_config(tmp_path / "a"), LocalBackend())
    b = run(debug_config(tmp_path / "b"), LocalBackend())
    sa, sb = (read_metrics_csv(s.run_dir / "metrics.csv") for s in (a, b))
    for key in ("losses/critic", "alpha", "charts/episode_return"):
        assert [v for _, v in sa[key]] == [v for _, v in sb[key]], key
    state_a, _ = load_checkpoint(a.run_dir)
    state_b, _ = load_checkpoint(b.run_dir)
    for name, tensor in state_a["actor"].items():
        assert torch.equal(tensor, state_b["actor"][name]), name


def test_resume_continues_counters_alpha_and_optimisers(tmp_path):
    run_dir = tmp_path / "r"
    first = run(debug_config(run_dir), LocalBackend())
    state1, counters1 = load_checkpoint(run_dir)
    # Resume with a larger budget: counters carry on, the learner starts from the saved state.
    cfg = debug_config(run_dir, "train.total_env_steps=400")
    second = run(cfg, LocalBackend(), resume=True)
    state2, counters2 = load_checkpoint(run_dir)
    assert counters1["env_steps"] == 200 and counters2["env_steps"] == 400
    assert counters2["updates"] == int(second.counters.robot_transitions * 0.25)
    assert second.counters.robot_transitions > first.counters.robot_transitions
    assert counters2["episodes"] > counters1["episodes"]
    # Adam's step counters continue from the first segment rather than restarting at zero.
    step1 = _adam_steps(state1)
    step2 = _adam_steps(state2)
    assert step2 == step1 + (counters2["updates"] - counters1["updates"])
    assert float(state2["log_alpha"]) != float(state1["log_alpha"])


def _adam_steps(state) -> int:
    opt = state["actor_opt"]["state"]
    return int(next(iter(opt.values()))["step"])


def test_ctrl_c_writes_a_final_checkpoint(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = RolloutWorker.collect

    def interrupting(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(RolloutWorker, "collect", interrupting)
    summary = run(debug_config(tmp_path / "r"), LocalBackend())
    assert summary.interrupted
    _, counters = load_checkpoint(summary.run_dir)
    assert counters["env_steps"] == 60


def test_cli_config_errors_name_the_key(tmp_path, capsys):
    rc = cli.main(["launch", "--local", "--config", str(DEBUG), "--set", "sac.bacth_size=3"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "sac.bacth_size" in err and "batch_size" in err
    rc = cli.main(["launch", "--local", "--config", str(tmp_path / "missing.yaml")])
    assert rc == 2 and "missing.yaml" in capsys.readouterr().err


def test_resolved_config_is_saved_and_reloads(tmp_path):
    summary = run(debug_config(tmp_path / "r", "sac.lr=3e-4"), LocalBackend())
    again = load_config([summary.run_dir / "config.yaml"])
    assert again.sac.lr == 3e-4 and again.env.scene == "circle:N=2,r=1.5"
    assert json.loads((latest_checkpoint(summary.run_dir) / "counters.json").read_text())["env_steps"] == 200
