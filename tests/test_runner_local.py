"""Local single-process mode end to end: run dir, metrics, checkpoints, resume, Ctrl-C, errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rvop_dist import cli
from rvop_dist.config import load_config
from rvop_dist.train.backend import Done, LocalBackend
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint
from rvop_dist.train.driver import run
from rvop_dist.train.rollout import RolloutWorker
from rvop_dist.train.sinks import read_metrics_csv
from rvop_dist.types import Batch

DEBUG = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"


def debug_config(run_dir: Path, *extra: str):
    return load_config([DEBUG], [f"run.run_dir={run_dir}", *extra])


def test_local_run_writes_everything(tmp_path):
    summary = run(debug_config(tmp_path / "r"), LocalBackend())
    run_dir = summary.run_dir
    assert (run_dir / "config.yaml").is_file()
    assert list((run_dir / "tb").glob("events.*"))
    series = read_metrics_csv(run_dir / "metrics.csv")
    for key in (
        "charts/episode_return",
        "charts/success_rate",
        "charts/collision_rate",
        "reward/goal",
        "reward/robot_proximity",
        "losses/critic",
        "losses/actor",
        "alpha",
        "entropy",
        "time/updates_per_s",
        "time/robot_steps_per_s",
    ):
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


def test_a_training_time_budget_stops_the_run_and_holds_across_a_resume(tmp_path):
    """train.max_training_hours ends the run like a stop (final checkpoint, not interrupted) long
    before total_env_steps; a resume within it is refused by name, and a larger budget trains on."""
    from rvop_dist.train.run_dir import RunDirError

    run_dir, hours = tmp_path / "r", 1.5 / 3600
    steps = "train.total_env_steps=1000000"
    first = run(debug_config(run_dir, steps, f"train.max_training_hours={hours}"), LocalBackend())
    _, counters = load_checkpoint(run_dir)
    assert not first.interrupted
    assert 0 < counters["env_steps"] < 1_000_000
    assert counters["wall_seconds"] >= 1.5
    with pytest.raises(RunDirError, match="max_training_hours"):
        run(debug_config(run_dir, steps, f"train.max_training_hours={hours}"), LocalBackend(), resume=True)
    run(debug_config(run_dir, steps, f"train.max_training_hours={2 * hours}"), LocalBackend(), resume=True)
    _, resumed = load_checkpoint(run_dir)
    assert resumed["env_steps"] > counters["env_steps"] and resumed["wall_seconds"] >= 3.0


def test_keep_weights_keeps_every_checkpoints_learner_past_clean_up(tmp_path):
    """run.keep_weights: clean-up leaves two checkpoints, kept/ holds one learner state per
    checkpoint written, each loadable, the newest byte for byte the run's last."""
    run_dir = tmp_path / "r"
    run(debug_config(run_dir, "run.checkpoint_minutes=0.00001", "run.keep_weights=true"), LocalBackend())
    checkpoints = sorted((run_dir / "checkpoints").glob("ckpt-*"))
    kept = sorted((run_dir / "kept").glob("ckpt-*"))
    assert len(checkpoints) == 2 and len(kept) > 2
    counters = [load_checkpoint(folder)[1] for folder in kept]
    pairs = [(c["updates"], c["env_steps"]) for c in counters]  # one per checkpoint, in order
    assert pairs == sorted(set(pairs)) and pairs[-1][1] == 200
    assert sorted(p.name for p in kept[0].iterdir()) == ["counters.json", "learner.pt", "manifest.json"]
    last = latest_checkpoint(run_dir)
    assert (kept[-1] / "learner.pt").read_bytes() == (last / "learner.pt").read_bytes()
    run(debug_config(tmp_path / "plain", "run.checkpoint_minutes=0.00001"), LocalBackend())
    assert not (tmp_path / "plain" / "kept").exists()  # off by default


def _adam_steps(state) -> int:
    opt = state["actor_opt"]["state"]
    return int(next(iter(opt.values()))["step"])


def test_ctrl_c_finishes_the_chunk_then_writes_a_final_checkpoint(tmp_path, monkeypatch):
    import os
    import signal

    calls = {"n": 0}
    original = RolloutWorker.collect

    def interrupting(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:  # Ctrl-C while the 4th chunk is collected: it is finished, then the stop
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(RolloutWorker, "collect", interrupting)
    summary = run(debug_config(tmp_path / "r"), LocalBackend())
    assert summary.interrupted
    _, counters = load_checkpoint(summary.run_dir)
    assert counters["env_steps"] == 80


def test_a_second_ctrl_c_stops_at_once_keeping_the_last_checkpoint(tmp_path, monkeypatch, caplog):
    import os
    import signal

    calls = {"n": 0}
    original = RolloutWorker.collect

    def interrupting(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:  # Ctrl-C, and again before the chunk is done
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(RolloutWorker, "collect", interrupting)
    run_dir = tmp_path / "r"
    with pytest.raises(KeyboardInterrupt), caplog.at_level("WARNING"):
        run(debug_config(run_dir, "run.checkpoint_minutes=0.00001"), LocalBackend())
    assert "stopped without a final checkpoint" in caplog.text and "continues from" in caplog.text
    assert load_checkpoint(run_dir)[1]["env_steps"] == 60  # the one written before the 4th chunk
    assert not (run_dir / "run.lock").exists()


def test_a_signal_during_the_final_checkpoint_lets_it_finish(tmp_path, monkeypatch, caplog):
    import os
    import signal

    from rvop_dist.train import checkpoint, resume

    original = checkpoint.save_checkpoint

    def signalled(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # twice: both wait for the write
        os.kill(os.getpid(), signal.SIGTERM)
        return original(*args, **kwargs)

    monkeypatch.setattr(resume, "save_checkpoint", signalled)
    with caplog.at_level("WARNING"):
        summary = run(debug_config(tmp_path / "r"), LocalBackend())
    assert "a checkpoint is being written; it finishes first" in caplog.text
    assert load_checkpoint(summary.run_dir)[1]["env_steps"] == 200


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


def test_local_loop_caps_train_calls_and_keeps_the_exact_schedule(tmp_path, monkeypatch):
    """4 updates per transition: 160 owed per chunk, more than one train call. The cap splits them,
    and no chunk is collected while updates are owed (the learner is the brake)."""
    from rvop_dist.train.backend import MAX_UPDATES_PER_TRAIN_CALL
    from rvop_dist.train.learner_loop import LearnerLoop

    events: list[tuple[str, int]] = []
    train, collect = LearnerLoop.train, RolloutWorker.collect

    def recording_train(self, num_updates, **kwargs):
        events.append(("train", num_updates))
        return train(self, num_updates, **kwargs)

    def recording_collect(self, num_steps, **kwargs):
        batch, stats = collect(self, num_steps, **kwargs)
        events.append(("collect", len(batch)))
        return batch, stats

    monkeypatch.setattr(LearnerLoop, "train", recording_train)
    monkeypatch.setattr(RolloutWorker, "collect", recording_collect)
    cfg = debug_config(tmp_path / "r", "train.updates_per_transition=4")
    summary = run(cfg, LocalBackend())
    calls = [n for kind, n in events if kind == "train"]
    assert max(calls) == MAX_UPDATES_PER_TRAIN_CALL and summary.counters.updates == sum(calls)
    assert summary.counters.updates == summary.counters.robot_transitions * 4
    transitions = updates = chunks = 0
    for kind, n in events:
        if kind == "collect":  # everything owed for the chunks before was trained first
            env_steps = chunks * cfg.rollout.steps_per_chunk
            owed = transitions * 4 if env_steps >= cfg.train.update_after_env_steps else 0
            assert updates == owed, (chunks, updates, owed)
            transitions, chunks = transitions + n, chunks + 1
        else:
            updates += n


class _WorkerLost(Exception):
    pass


class _LostChunk:
    def result(self):
        raise _WorkerLost("the actor went away")


def _no_rows(obs_dim: int) -> Batch:
    empty = np.zeros((0, obs_dim), np.float32)
    return Batch(
        empty,
        np.zeros((0, 2), np.float32),
        np.zeros(0, np.float32),
        empty,
        np.zeros(0, np.float32),
        np.zeros(0, np.int64),
    )


class _CrashingBackend(LocalBackend):
    """Loses worker 0's third chunk, as a crashed actor would: the worker that comes back is a
    fresh one without weights."""

    failures = (_WorkerLost,)

    def __init__(self):
        super().__init__()
        self.versions: list[int] = []  # policy version of every chunk that arrived

    def rollout_worker(self, *args, **kwargs):
        backend, start = self, super().rollout_worker

        class Crashing:
            def __init__(self):
                self.inner, self.calls = start(*args, **kwargs), 0

            def collect(self, num_steps, *, env_steps_so_far, **options):
                self.calls += 1
                if self.calls == 3:
                    self.inner = start(*args, **kwargs)
                    return Done(_no_rows(args[0].obs.obs_dim)), _LostChunk()
                batch, stats = self.inner.collect(num_steps, env_steps_so_far=env_steps_so_far, **options)
                backend.versions.append(stats.result().policy_version)
                return batch, stats

            def set_weights(self, weights):
                return self.inner.set_weights(weights)

            def state_dict(self):
                return self.inner.state_dict()

        return Crashing()


def test_a_restarted_worker_gets_the_weights_again_before_its_next_chunk(tmp_path):
    # No training: the weights are published once, at the start; only the re-send reaches the new worker.
    backend = _CrashingBackend()
    cfg = debug_config(tmp_path / "r", "train.update_after_env_steps=1000000", "train.warmup_env_steps=0")
    summary = run(cfg, backend)
    assert summary.worker_restarts == 1 and summary.counters.env_steps == 200
    assert read_metrics_csv(summary.run_dir / "metrics.csv")["workers/lost_calls"][-1][1] == 1
    assert len(backend.versions) == 200 // cfg.rollout.steps_per_chunk
    assert backend.versions == [0] * len(backend.versions)  # -1 would be a chunk of random actions


def test_resume_trains_the_updates_a_killed_run_still_owed(tmp_path):
    """A driver killed while train calls were in flight checkpointed fewer updates than its data
    calls for: the resumed run trains them first, even with no env steps left to collect."""
    run_dir = tmp_path / "r"
    run(debug_config(run_dir), LocalBackend())
    folder = latest_checkpoint(run_dir)
    counters = json.loads((folder / "counters.json").read_text())
    counters["updates"] -= 30
    counters["counters"]["updates"] -= 30
    (folder / "counters.json").write_text(json.dumps(counters))
    manifest = json.loads((folder / "manifest.json").read_text())  # a deliberate edit, not damage
    manifest["files"]["counters.json"] = {"bytes": (folder / "counters.json").stat().st_size}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    resumed = run(debug_config(run_dir), LocalBackend(), resume=True)
    assert resumed.counters.env_steps == 200
    assert resumed.counters.updates == int(resumed.counters.robot_transitions * 0.25)


def test_a_resume_with_a_new_update_ratio_applies_it_from_there(tmp_path):
    """Lowering train.updates_per_transition on --resume must not leave the learner idle until the
    whole run's transitions catch up with the new ratio: it counts from the checkpoint on."""
    run_dir = tmp_path / "r"
    first = run(debug_config(run_dir), LocalBackend()).counters  # 0.25 updates per transition
    assert first.updates == int(first.robot_transitions * 0.25) > 0
    lower = debug_config(run_dir, "train.updates_per_transition=0.1", "train.total_env_steps=400")
    resumed = run(lower, LocalBackend(), resume=True).counters
    new_rows = resumed.robot_transitions - first.robot_transitions
    assert new_rows > 0 and resumed.schedule_origin == (first.robot_transitions, first.updates)
    assert resumed.updates - first.updates == int(new_rows * 0.1) > 0
    saved = json.loads((latest_checkpoint(run_dir) / "counters.json").read_text())["counters"]
    assert saved["updates_per_transition"] == 0.1
    assert saved["schedule_origin"] == [first.robot_transitions, first.updates]

    again = run(
        debug_config(run_dir, "train.updates_per_transition=0.1", "train.total_env_steps=500"),
        LocalBackend(),
        resume=True,
    ).counters  # same ratio: the origin stays
    assert again.schedule_origin == resumed.schedule_origin
    assert again.updates - first.updates == int((again.robot_transitions - first.robot_transitions) * 0.1)


@pytest.mark.parametrize(
    "mode",
    [
        pytest.param(["--local"], id="local"),
        pytest.param(["--workers", "1"], marks=pytest.mark.ray, id="ray"),
    ],
)
def test_sigterm_stops_like_ctrl_c_even_with_sigint_ignored(tmp_path, mode):
    """``nohup launch &`` starts with SIGINT ignored; SIGTERM (kill, timeout, schedulers) must still
    end the run with a final checkpoint and exit code 130, not kill it mid-write. On Ray too, whose
    ``ray.init`` swaps in its own SIGTERM handler (``sys.exit``)."""
    import signal
    import subprocess
    import time

    run_dir = tmp_path / "bg"
    cmd = [sys.executable, "-m", "rvop_dist.cli", "launch", *mode, "--config", str(DEBUG)]
    cmd += ["--run-dir", str(run_dir), "--set", "train.total_env_steps=10000000"]
    proc = subprocess.Popen(
        cmd, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN), stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 180
        while not (run_dir / "metrics.csv").is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3)  # a few chunks in
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=180)
    finally:
        proc.kill()
    assert proc.returncode == 130, err.decode()[-2000:]
    _, counters = load_checkpoint(run_dir)
    assert counters["env_steps"] > 0
