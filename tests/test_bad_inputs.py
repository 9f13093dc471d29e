"""Bad input never costs a run or a result: exit code 2, one line on stderr, no traceback, nothing
written. Plus the run-folder, checkpoint and resume faults that used to lose or mix up runs."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from rvop_dist import cli
from rvop_dist.config import dump_config, load_config
from rvop_dist.sac.learner import SACLearner
from rvop_dist.train.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]
DEBUG = ROOT / "configs" / "debug.yaml"
LAUNCH = ["launch", "--local", "--config", str(DEBUG)]
ORCA = ["eval", "--policy", "orca", "--scenes", "circle:N=2,r=1.5", "--episodes", "1", "--no-progress"]


# --------------------------------------------------------------------------- fixtures: runs on disk


def make_run(run_dir: Path, *overrides: str, checkpoints: int = 1, snapshot: bool = False) -> list[Path]:
    """A run folder as ``launch`` leaves it (config.yaml, metrics.csv, checkpoints), without training."""
    cfg = load_config([DEBUG], [f"run.run_dir={run_dir}", *overrides])
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, run_dir / "config.yaml")
    (run_dir / "metrics.csv").write_text("step,wall_time,name,value\n0,0,alpha,1\n")
    learner = SACLearner(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2, seed=0)
    folders = []
    for k in range(1, checkpoints + 1):
        counters = {
            "env_steps": 20 * k,
            "robot_transitions": 40 * k,
            "updates": 10 * k,
            "episodes": k,
            "wall_seconds": 1.0,
        }

        def write_replay(folder: Path) -> None:
            from rvop_dist.train.replay import ReplayBuffer

            ReplayBuffer(cfg.replay.capacity, cfg.env.obs.obs_dim, 2).save_snapshot(folder / "replay-0.arrow")

        folders.append(
            save_checkpoint(
                run_dir,
                learner_state=learner.state_dict(),
                counters={"counters": counters, **counters},
                write_replay=write_replay if snapshot else None,
            )
        )
    return folders


def _state(**marks: int) -> dict:
    """A learner state with the keys every reader needs, and ``marks`` to tell checkpoints apart."""
    return {"format": "test", "obs_dim": 1, "act_dim": 2, "hidden_sizes": [], "actor": {}, **marks}


def tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``root`` with its size and modification time: a fingerprint of what is written."""
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))
    }


def damage_truncate(folder: Path) -> None:
    data = (folder / "learner.pt").read_bytes()
    (folder / "learner.pt").write_bytes(data[: len(data) // 2])


def damage_random(folder: Path) -> None:
    size = (folder / "learner.pt").stat().st_size
    (folder / "learner.pt").write_bytes(os.urandom(size))


def damage_counters(folder: Path) -> None:
    (folder / "counters.json").write_text('{"env_steps": 4')


def remove_manifest(folder: Path) -> None:  # as a checkpoint written before manifests existed
    (folder / "manifest.json").unlink()


# --------------------------------------------------------------------------- the table

Setup = Callable[[Path], None]


def _nothing(tmp: Path) -> None:
    pass


def _a_file(tmp: Path) -> None:
    (tmp / "a_file").write_text("not a folder")


def _old_run(tmp: Path) -> None:
    make_run(tmp / "run")


def _damaged_run(tmp: Path) -> None:
    for folder in make_run(tmp / "run"):
        damage_random(folder)
        remove_manifest(folder)


def _eval_results(tmp: Path) -> None:
    (tmp / "out").mkdir()
    (tmp / "out" / "results.json").write_text("{}\n")
    (tmp / "out" / "partial.jsonl").write_text("")


def _duplicate_key_config(tmp: Path) -> None:
    (tmp / "dup.yaml").write_text("sac:\n  lr: 0.1\n  lr: 0.2\n")


def _start_on_goal_scene(tmp: Path) -> None:
    (tmp / "s.yaml").write_text(yaml.safe_dump({"robots": [{"start": [1, 1], "goal": [1, 1]}]}))


BAD_INPUTS: list[tuple[str, Setup, list[str], str]] = [
    # (case, setup, argv, text the one stderr line must hold)
    ("gamma", _nothing, [*LAUNCH, "--set", "sac.gamma=1.5"], "sac.gamma: must be < 1"),
    ("negative budget", _nothing, [*LAUNCH, "--set", "train.total_env_steps=-1"], "train.total_env_steps"),
    ("zero-width net", _nothing, [*LAUNCH, "--set", "sac.hidden_sizes=[0]"], "sac.hidden_sizes"),
    (
        "reach distance",
        _nothing,
        [*LAUNCH, "--set", "env.reward.reach_distance=-1"],
        "env.reward.reach_distance",
    ),
    (
        "checkpoint interval",
        _nothing,
        [*LAUNCH, "--set", "run.checkpoint_minutes=-1"],
        "run.checkpoint_minutes",
    ),
    ("episode length 0", _nothing, [*LAUNCH, "--set", "env.episode_seconds=0"], "env.episode_seconds"),
    ("episode length nan", _nothing, [*LAUNCH, "--set", "env.episode_seconds=.nan"], "finite"),
    ("steps per chunk", _nothing, [*LAUNCH, "--set", "rollout.steps_per_chunk=0"], "rollout.steps_per_chunk"),
    ("torch threads", _nothing, [*LAUNCH, "--set", "resources.torch_threads=0"], "resources.torch_threads"),
    ("device gpu", _nothing, [*LAUNCH, "--learner-device", "gpu"], "resources.learner_device"),
    ("tau", _nothing, [*LAUNCH, "--set", "sac.tau=2"], "sac.tau: must be <= 1"),
    ("negative seed", _nothing, [*LAUNCH, "--set", "run.seed=-1"], "run.seed: must be >= 0"),
    ("64-bit seed", _nothing, [*LAUNCH, "--set", "run.seed=4294967296"], "run.seed: must be < 4294967296"),
    ("bad scene", _nothing, [*LAUNCH, "--set", "env.scene=2-22"], "env.scene: unknown scene"),
    (
        "workers 0",
        _nothing,
        ["launch", "--config", str(DEBUG), "--workers", "0"],
        "--workers 0: must be >= 1",
    ),
    ("workers -1", _nothing, ["launch", "--config", str(DEBUG), "--workers", "-1"], "--local"),
    ("duplicate key", _duplicate_key_config, [*LAUNCH, "--config", "dup.yaml"], "key 'lr' given twice"),
    ("run dir is a file", _a_file, [*LAUNCH, "--set", "run.run_dir=a_file"], "a_file: is a file"),
    ("relaunch", _old_run, [*LAUNCH, "--set", "run.run_dir=run"], "--resume run"),
    ("resume nothing", _nothing, ["launch", "--local", "--resume", "nowhere"], "no run there"),
    (
        "resume other nets",
        _old_run,
        ["launch", "--local", "--resume", "run", "--set", "sac.hidden_sizes=[64]"],
        "learner.pt holds networks",
    ),
    (
        "resume scene typo",
        _old_run,
        ["launch", "--local", "--resume", "run", "--set", "env.scene=6-9"],
        "env.scene: unknown scene",
    ),
    ("resume damaged", _damaged_run, ["launch", "--local", "--resume", "run"], "learner.pt is damaged"),
    (
        "resume and run-dir",
        _old_run,
        ["launch", "--local", "--resume", "run", "--run-dir", "x"],
        "drop --run-dir",
    ),
    (
        "eval damaged checkpoint",
        _damaged_run,
        ["eval", "--checkpoint", "run", "--episodes", "1", "--out", "o"],
        "learner.pt is damaged",
    ),
    ("orca margin nan", _nothing, [*ORCA, "--orca-margin", "nan", "--out", "o"], "--orca-margin nan"),
    ("eval seed", _nothing, [*ORCA, "--seed", "-3", "--out", "o"], "--seed -3: must be in [0, 2^32)"),
    # above 32 bits an episode seed would repeat a smaller seed's layouts (and the column overflow)
    ("eval big seed", _nothing, [*ORCA, "--seed", str(10**23), "--out", "o"], "(seeds are 32-bit)"),
    ("eval out is a file", _a_file, [*ORCA, "--out", "a_file"], "a_file: is a file"),
    (
        "eval out below a file",
        _a_file,
        [*ORCA, "--out", "a_file/sub"],
        "is a file, so nothing can be written",
    ),
    ("eval rerun", _eval_results, [*ORCA, "--out", "out"], "--overwrite"),
    ("eval resume no out", _nothing, [*ORCA, "--resume"], "--resume needs --out"),
    ("eval scenes", _nothing, [*ORCA[:4], "nope", "--out", "o"], "--scenes nope"),
    (
        "eval overwrite bad set",
        _eval_results,
        [*ORCA, "--out", "out", "--overwrite", "--set", "env.control.hz=0"],
        "env.control.hz: must be > 0",
    ),
    ("eval sweep", _nothing, [*ORCA, "--sweep", "bogus=1", "--out", "o"], "--sweep key 'bogus'"),
    ("render suffix", _nothing, ["render", "--policy", "orca", "--out", "x.txt"], "use a .gif, .mp4 or .png"),
    ("scene show out", _a_file, ["scene", "show", "2-0", "--out", "a_file/x.png"], "is a file"),
    ("scene show name", _nothing, ["scene", "show", "2-22", "--out", "x.png"], "unknown scene"),
    ("scene show seed", _nothing, ["scene", "show", "2-0", "--seed", "-1"], "--seed -1"),
    ("scene show big seed", _nothing, ["scene", "show", "2-0", "--seed", str(2**40)], "must be in [0, 2^32)"),
    (
        "scene start on goal",
        _start_on_goal_scene,
        ["scene", "show", "s.yaml", "--out", "x.png"],
        "start and goal are the same point",
    ),
]


@pytest.mark.parametrize(("case", "setup", "argv", "expected"), BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    case: str,
    setup: Setup,
    argv: list[str],
    expected: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    setup(tmp_path)
    capsys.readouterr()
    before = tree(tmp_path)
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rvop-dist: "), captured.err
    assert expected in lines[0]
    assert "Traceback" not in captured.err and "weights_only" not in captured.err
    assert captured.out == ""
    assert tree(tmp_path) == before  # nothing created, nothing changed


def test_debug_shows_the_traceback_of_a_user_error(tmp_path: Path) -> None:
    from rvop_dist.config import ConfigError

    with pytest.raises(ConfigError, match="sac.gamma"):
        cli.main(["--debug", *LAUNCH, "--set", "sac.gamma=1.5"])


def test_a_real_bug_keeps_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    from rvop_dist.scenes import registry

    def broken():
        raise ValueError("a bug, not bad input")

    monkeypatch.setattr(registry, "list_scenes", broken)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["scenes"])


@pytest.mark.parametrize("argv", [["launch", "--workers", "0"], ["scene", "show", "2-22"]])
def test_in_a_real_process_stderr_is_one_line(argv: list[str], tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-m", "rvop_dist.cli", *argv],
        check=False,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr, done.stderr
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- run folders and checkpoints


def test_relaunch_refuses_and_leaves_the_old_run_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    make_run(tmp_path / "run")
    before = tree(tmp_path)
    assert cli.main([*LAUNCH, "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert f"--resume {tmp_path / 'run'}" in err and "--set run.run_dir=" in err
    assert tree(tmp_path) == before


def test_failed_resume_keeps_config_yaml(tmp_path: Path) -> None:
    make_run(tmp_path / "run")
    saved = (tmp_path / "run" / "config.yaml").read_text()
    for bad in (["sac.hidden_sizes=[64]"], ["env.scene=6-9"], ["env.obs.max_entities=4"]):
        assert (
            cli.main(
                [
                    "launch",
                    "--local",
                    "--resume",
                    str(tmp_path / "run"),
                    *[a for b in bad for a in ("--set", b)],
                ]
            )
            == 2
        )
        assert (tmp_path / "run" / "config.yaml").read_text() == saved


def test_clean_up_never_deletes_the_checkpoint_just_written(tmp_path: Path) -> None:
    """An old run's higher-named checkpoints in the folder must not win over the new one."""
    run_dir = tmp_path / "run"
    for updates in (500, 600):  # another run's, with larger counters
        save_checkpoint(
            run_dir, learner_state=_state(w=updates), counters={"updates": updates, "env_steps": 10 * updates}
        )
    new = save_checkpoint(run_dir, learner_state=_state(w=1), counters={"updates": 1, "env_steps": 10})
    root = run_dir / "checkpoints"
    assert new.is_dir() and (root / "LATEST").read_text() == new.name
    assert latest_checkpoint(run_dir) == new and load_checkpoint(run_dir)[0]["w"] == 1
    assert sorted(p.name for p in root.glob("ckpt-*")) == [new.name, "ckpt-0000000600-0000006000"]


def test_latest_never_points_at_a_missing_folder(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    for k in range(1, 6):
        save_checkpoint(run_dir, learner_state=_state(k=k), counters={"updates": k, "env_steps": k})
        latest = (run_dir / "checkpoints" / "LATEST").read_text()
        assert (run_dir / "checkpoints" / latest / "learner.pt").is_file()
    assert len(list((run_dir / "checkpoints").glob("ckpt-*"))) == 2
    # Same counters again (a resume stopped at once): the checkpoint is replaced, not lost.
    save_checkpoint(run_dir, learner_state=_state(k=6), counters={"updates": 5, "env_steps": 5})
    assert load_checkpoint(run_dir)[0]["k"] == 6


@pytest.mark.parametrize("damage", [damage_truncate, damage_random, damage_counters])
def test_a_damaged_checkpoint_falls_back_to_the_previous_one_with_a_warning(
    damage, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    older, newer = make_run(tmp_path / "run", checkpoints=2)
    damage(newer)
    with caplog.at_level(logging.WARNING):
        assert latest_checkpoint(tmp_path / "run") == older
        _, counters = load_checkpoint(tmp_path / "run")
    assert counters["env_steps"] == 20
    warning = " ".join(r.getMessage() for r in caplog.records)
    assert str(newer) in warning and "previous checkpoint" in warning
    with pytest.raises(CheckpointError, match=str(newer)) as info:  # named directly: an error, no fallback
        load_checkpoint(newer)
    assert "weights_only" not in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("damage", [damage_truncate, damage_random, damage_counters])
def test_damage_is_named_without_a_manifest_too(damage, tmp_path: Path) -> None:
    (folder,) = make_run(tmp_path / "run")
    remove_manifest(folder)
    damage(folder)
    name = "counters.json" if damage is damage_counters else "learner.pt"
    with pytest.raises(CheckpointError, match=rf"{folder / name} is damaged") as info:
        load_checkpoint(folder)
    assert "weights_only" not in str(info.value)


def test_a_pickled_object_is_refused_without_suggesting_unpickling(tmp_path: Path) -> None:
    import torch

    (folder,) = make_run(tmp_path / "run")
    remove_manifest(folder)
    torch.save({"obj": Path("x")}, folder / "learner.pt")  # not a tensor or plain container
    with pytest.raises(CheckpointError, match="learner.pt holds objects other than tensors") as info:
        load_checkpoint(folder)
    assert "weights_only" not in str(info.value)


def test_resume_without_a_replay_snapshot_warns_of_the_empty_buffer(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from rvop_dist.train.run_dir import check_run_dir

    make_run(tmp_path / "run", snapshot=False)  # replay.snapshot is true in the config
    cfg = load_config([tmp_path / "run" / "config.yaml"])
    with caplog.at_level(logging.WARNING):
        plan = check_run_dir(cfg, resume=True)
    assert plan.checkpoint is not None
    assert any(
        "replay-0.arrow" in r.getMessage() and "EMPTY replay buffer" in r.getMessage() for r in caplog.records
    )


def test_resume_with_another_replay_capacity_is_refused_before_writing(tmp_path: Path) -> None:
    make_run(tmp_path / "run", snapshot=True)
    before = tree(tmp_path)
    assert (
        cli.main(["launch", "--local", "--resume", str(tmp_path / "run"), "--set", "replay.capacity=5000"])
        == 2
    )
    assert tree(tmp_path) == before


@pytest.mark.parametrize("name", ["checkpoints", "metrics.csv"])
def test_a_read_only_part_of_the_run_is_refused_before_training(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """--resume once trained the whole segment, then lost it at the final checkpoint's
    PermissionError. os.access is what the check asks (patched: this suite may run as root, whom
    permissions do not stop)."""
    import os

    from rvop_dist.train import run_dir

    make_run(tmp_path / "run")
    blocked = tmp_path / "run" / name
    real = os.access
    monkeypatch.setattr(run_dir.os, "access", lambda p, mode: Path(p) != blocked and real(p, mode))
    before = tree(tmp_path)
    capsys.readouterr()
    assert cli.main(["launch", "--local", "--resume", str(tmp_path / "run")]) == 2
    assert f"{blocked} is not writable" in capsys.readouterr().err
    assert tree(tmp_path) == before


def test_non_finite_losses_stop_with_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A reward of -1e30 per step overflows the float32 critic loss at the first update.
    rc = cli.main(
        [
            *LAUNCH,
            "--run-dir",
            str(tmp_path / "r"),
            "--set",
            "env.reward.time=-1e30",
            "--set",
            "sac.max_nonfinite_in_a_row=2",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("rvop-dist:")]
    assert len(lines) == 1 and lines[0].startswith("rvop-dist: training stopped: 2 SAC updates in a row")
    assert "Traceback" not in err
    assert latest_checkpoint(tmp_path / "r") is not None  # the last finite state is kept


def test_eval_default_folders_are_unique_and_reruns_need_a_flag(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    short = [*ORCA, "--set", "env.episode_seconds=1", "--json"]
    assert cli.main(short) == 0 and cli.main(short) == 0
    first, second = sorted((tmp_path / "eval_results").iterdir())
    assert first != second and (first / "results.json").is_file() and (second / "results.json").is_file()
    result = (first / "results.json").read_text()
    assert cli.main([*short, "--out", str(first)]) == 2  # refused: the first result stays
    assert (first / "results.json").read_text() == result
    assert cli.main([*short, "--out", str(first), "--overwrite"]) == 0
    assert cli.main([*short, "--out", str(first), "--resume"]) == 0
    capsys.readouterr()
    assert json.loads((first / "results.json").read_text()).keys() == json.loads(result).keys()
