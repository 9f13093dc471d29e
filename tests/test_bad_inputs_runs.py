"""Run folders: one writer at a time, crash-proof resume, nothing guessed at launch.

Each case is asserted on behaviour: the exit code, the one line on stderr, and what is on disk
before and after (``tree`` fingerprints a folder)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_bad_inputs import tree

from rvop_dist import cli
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint
from rvop_dist.train.sinks import read_metrics_csv

ROOT = Path(__file__).resolve().parents[1]
DEBUG = ROOT / "configs" / "debug.yaml"


def launch(*argv: str) -> int:
    return cli.main(["launch", "--local", "--config", str(DEBUG), *argv])


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("rvop-dist:")]
    assert len(lines) == 1 and "Traceback" not in err, err[-2000:]
    return lines[0]


@pytest.fixture
def finished_run(tmp_path) -> Path:
    run_dir = tmp_path / "run"
    assert launch("--run-dir", str(run_dir), "--set", "train.total_env_steps=100") == 0
    return run_dir


# --------------------------------------------------------------------------- one writer per run folder


def test_a_live_run_holds_its_folder(finished_run, capsys):
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = finished_run / "run.lock"
        lock.write_text(json.dumps({"pid": holder.pid, "host": os.uname().nodename, "since": "now"}))
        before = tree(finished_run)
        rc = launch("--resume", str(finished_run), "--set", "train.total_env_steps=200")
        line = one_line(capsys)
        assert rc == 2 and f"in use by process {holder.pid}" in line
        assert tree(finished_run) == before
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_of_a_process_that_is_gone_is_taken_over(finished_run, caplog):
    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    lock = finished_run / "run.lock"
    lock.write_text(json.dumps({"pid": int(gone.stdout), "host": os.uname().nodename, "since": "then"}))
    with caplog.at_level("WARNING"):
        assert launch("--resume", str(finished_run), "--set", "train.total_env_steps=200") == 0
    assert "taking over the lock of process" in caplog.text
    assert not lock.exists()  # released at the end
    assert load_checkpoint(finished_run)[1]["env_steps"] == 200


def test_an_unreadable_lock_is_named_as_such(finished_run, capsys):
    (finished_run / "run.lock").write_text("garbage{")
    before = tree(finished_run)
    rc = launch("--resume", str(finished_run), "--set", "train.total_env_steps=200")
    line = one_line(capsys)
    assert rc == 2 and "whose run.lock cannot be read" in line and "None" not in line
    assert tree(finished_run) == before


# --------------------------------------------------------------------------- crash-proof resume


def test_a_deleted_metrics_csv_starts_again_at_the_checkpoint(finished_run, caplog):
    (finished_run / "metrics.csv").unlink()
    with caplog.at_level("WARNING"):
        assert launch("--resume", str(finished_run), "--set", "train.total_env_steps=200") == 0
    assert "metrics.csv is missing: it starts again at this checkpoint (100 env steps)" in caplog.text
    steps = [step for series in read_metrics_csv(finished_run / "metrics.csv").values() for step, _ in series]
    assert steps and min(steps) > 100 and max(steps) == 200


def test_metrics_written_after_the_checkpoint_are_trimmed(finished_run):
    """As after a crash: rows the dead process wrote after its checkpoint are gone on resume."""
    metrics = finished_run / "metrics.csv"
    with open(metrics, "a") as fh:
        fh.write("120,0,alpha,99\n140,0,alpha,98\n")
    assert launch("--resume", str(finished_run), "--set", "train.total_env_steps=200") == 0
    alpha = read_metrics_csv(metrics)["alpha"]
    assert 99.0 not in [v for _, v in alpha] and 98.0 not in [v for _, v in alpha]
    steps = [s for s, _ in alpha]
    assert steps == sorted(steps) and steps[-1] == 200


def test_a_checkpoint_left_aside_by_a_crash_is_used_and_stale_writes_removed(finished_run, caplog):
    root = finished_run / "checkpoints"
    (name,) = [p.name for p in root.glob("ckpt-*")]
    (root / name).rename(root / f".{name}.old")  # crash between save_checkpoint's two renames
    (root / ".ckpt-0000000099-0000000099.tmp").mkdir()  # crash during a write
    (root / ".ckpt-0000000099-0000000099.tmp" / "learner.pt").write_bytes(b"half")
    with caplog.at_level("WARNING"):
        assert launch("--resume", str(finished_run), "--set", "train.total_env_steps=200") == 0
    assert "it is back as" in caplog.text
    assert not list(root.glob(".ckpt-*"))
    _, counters = load_checkpoint(finished_run)
    assert counters["env_steps"] == 200 and counters["updates"] > 50  # went on from 100, not from 0


def test_resuming_a_finished_run_names_the_budget(finished_run, capsys):
    before = tree(finished_run)
    capsys.readouterr()
    rc = launch("--resume", str(finished_run), "--set", "train.total_env_steps=100")
    line = one_line(capsys)
    assert rc == 2 and "finished" in line and "train.total_env_steps" in line
    assert tree(finished_run) == before


# --------------------------------------------------------------------------- nothing guessed


def test_a_changed_scene_file_is_refused_unless_accepted(tmp_path, capsys):
    scene = tmp_path / "pair.yaml"
    robots = [{"start": [-1.5, 0.0], "goal": [1.5, 0.0]}, {"start": [1.5, 0.0], "goal": [-1.5, 0.0]}]
    scene.write_text(yaml.safe_dump({"robots": robots}))
    run_dir = tmp_path / "run"
    assert (
        launch("--run-dir", str(run_dir), "--set", f"env.scene={scene}", "--set", "train.total_env_steps=60")
        == 0
    )
    capsys.readouterr()
    robots[0]["goal"] = [1.5, 0.5]
    scene.write_text(yaml.safe_dump({"robots": robots}))
    before = tree(run_dir)
    rc = launch("--resume", str(run_dir), "--set", "train.total_env_steps=120")
    line = one_line(capsys)
    assert rc == 2 and "pair.yaml changed" in line and "--accept-changed-scenes" in line
    assert tree(run_dir) == before
    assert (
        launch("--resume", str(run_dir), "--set", "train.total_env_steps=120", "--accept-changed-scenes") == 0
    )


@pytest.mark.parametrize(
    "argv, text",
    [
        (["--resume", "RUN", "--set", "run.run_dir=OTHER"], "name two run folders"),
        (["--run-dir", "RUN", "--set", "run.run_dir=OTHER"], "name two run folders"),
        (["--address", "auto"], "would be ignored"),
        (["--run-dir", "RUN", "--accept-changed-scenes"], "is for --resume"),
        (["--run-dir", "RUN", "--set", "replay.capacity=1000000000000"], "GiB"),
        (
            ["--run-dir", "RUN", "--set", "env.obs.max_entities=100000", "--set", "replay.capacity=2000000"],
            "GiB",
        ),
    ],
    ids=[
        "resume-and-run-dir",
        "run-dir-twice",
        "local-address",
        "accept-without-resume",
        "replay",
        "entities",
    ],
)
def test_conflicting_flags_and_sizes_beyond_the_machine_are_refused(tmp_path, capsys, argv, text):
    (tmp_path / "RUN").mkdir()
    argv = [a.replace("RUN", str(tmp_path / "RUN")).replace("OTHER", str(tmp_path / "OTHER")) for a in argv]
    before = tree(tmp_path)
    rc = launch(*argv)
    line = one_line(capsys)
    assert rc == 2 and text in line, line
    assert tree(tmp_path) == before  # nothing written


def test_a_chunk_larger_than_the_budget_ends_at_the_budget(tmp_path):
    run_dir = tmp_path / "run"
    assert launch("--run-dir", str(run_dir), "--set", "rollout.steps_per_chunk=100000000") == 0
    _, counters = load_checkpoint(latest_checkpoint(run_dir))
    assert counters["env_steps"] == 200  # debug.yaml's train.total_env_steps


def test_ctrl_c_while_the_command_line_is_imported_is_one_line():
    code = (
        "import builtins, sys\n"
        "real = builtins.__import__\n"
        "def slow(name, *a, **k):\n"
        "    if name == 'rvop_dist.cli': raise KeyboardInterrupt\n"
        "    return real(name, *a, **k)\n"
        "builtins.__import__ = slow\n"
        "from rvop_dist.entry import main\n"
        "sys.exit(main())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 130
    assert out.stderr.strip() == "rvop-dist: interrupted"


@pytest.mark.parametrize("command", ["eval", "export"])
def test_a_torch_file_that_is_no_learner_state_is_one_line(tmp_path, capsys, command):
    import torch

    folder = tmp_path / "ckpt"
    folder.mkdir()
    torch.save({"x": torch.zeros(2)}, folder / "learner.pt")
    (folder / "counters.json").write_text('{"counters": {}}')
    argv = {
        "eval": ["eval", "--checkpoint", str(folder), "--scenes", "2-2", "--episodes", "1", "--no-progress"],
        "export": ["export", "--checkpoint", str(folder), "--out", str(tmp_path / "p.onnx")],
    }[command]
    rc = cli.main(
        [*argv, "--allow-default-config", *(["--out", str(tmp_path / "e")] if command == "eval" else [])]
    )
    line = one_line(capsys)
    assert rc == 2 and "learner.pt is not an rvop-dist learner state: missing keys" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]  # nothing written


# --------------------------------------------------------------------------- the refusal walk


def fingerprint(root: Path) -> dict[str, str]:
    """Every file under ``root`` by its SHA-256 (and every folder): byte-identical or not."""
    import hashlib

    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(root.rglob("*"))
    }


def test_every_refused_command_leaves_the_run_byte_identical(finished_run, tmp_path, capsys):
    """A refused command changes nothing: walk the refusals a finished run can meet (resume with a
    config that does not fit it, relaunch into it, evaluate, render or export into it, flags that
    conflict) and compare every file's bytes before and after each."""
    run = str(finished_run)
    (tmp_path / "cfgdir").mkdir()
    more = ["--resume", run, "--set", "train.total_env_steps=400"]  # past the finish: the rest is checked
    refusals = {
        "resume a finished run": ["--resume", run],
        "resume with other network sizes": [*more, "--set", "sac.preset=cpu"],
        "resume with another critic": [*more, "--set", "sac.critic_layer_norm=true"],
        "resume with another actor": [*more, "--set", "sac.goal_features=true"],
        "resume with another capacity": [*more, "--set", "replay.capacity=5000"],
        "resume naming another folder": [*more, "--set", f"run.run_dir={tmp_path / 'x'}"],
        "resume with an unknown key": [*more, "--set", "sac.lrr=1"],
        "resume with a config folder": [*more, "--config", str(tmp_path / "cfgdir")],
        "resume with a bad value": [*more, "--set", "sac.gamma=1.5"],
        "resume and init-from": [*more, "--init-from", run],
        "relaunch into it": ["--config", str(DEBUG), "--run-dir", run],
    }
    outside = {
        "eval into it": ["eval", "--policy", "orca", "--scenes", "circle:N=2,r=1", "--out", run],
        "render into it": [
            "render",
            "--checkpoint",
            run,
            "--scene",
            "circle:N=2,r=1",
            "--out",
            f"{run}/a.gif",
        ],
        "export into it": ["export", "--checkpoint", run, "--out", f"{run}/policy.onnx"],
        "eval with a 64-bit seed": [
            "eval",
            "--checkpoint",
            run,
            "--seed",
            str(2**40),
            "--out",
            str(tmp_path / "o"),
        ],
    }
    before = fingerprint(finished_run)
    assert before and any(name.endswith("learner.pt") for name in before)
    for case, argv in [*refusals.items(), *outside.items()]:
        capsys.readouterr()
        # (not launch(): its debug.yaml on top of the saved config would raise the budget)
        code = cli.main(["launch", "--local", *argv] if case in refusals else argv)
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.startswith("rvop-dist:")]
        assert len(lines) == 1 and "Traceback" not in err, (case, code, err[-1500:])
        line = lines[0]
        assert code == 2, (case, line)
        assert fingerprint(finished_run) == before, f"{case}: {line}"
        if "another critic" in case or "another actor" in case:  # named, not a state_dict traceback
            assert "another structure" in line and ("critic_layer_norm" in line or "goal_features" in line)
    assert not (tmp_path / "x").exists() and not (tmp_path / "o").exists()
