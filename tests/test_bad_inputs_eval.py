"""Issue 24, evaluation side: eval, render and scene show never write into a run or model folder,
results name what they measured, nothing is guessed (control rates, run configs), sizes are
bounded before anything is built, pictures are written atomically to the path asked for."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

from rvop_dist import cli
from rvop_dist.config import load_config
from rvop_dist.sac.learner import SACLearner
from rvop_dist.train.checkpoint import save_checkpoint
from tests.test_bad_inputs import LAUNCH, ORCA, Setup, make_run, tree
from tests.test_bad_inputs import test_bad_input_is_one_line_exit_2_and_writes_nothing as _check_bad_input

TINY = "circle:N=2,r=1.5"
RENDER = ["render", "--policy", "orca", "--scene", TINY, "--set", "env.episode_seconds=1"]
SHOW = ["scene", "show", TINY]
# A checkpoint evaluated under its run's own (debug: 4 s at 10 Hz) settings: seconds, not minutes.
CKPT = ["eval", "--checkpoint", "run", "--protocol", "training", "--episodes", "1", "--no-progress"]


def _nothing(tmp: Path) -> None:
    pass


def _old_run(tmp: Path) -> None:
    make_run(tmp / "run")


def _run_here(tmp: Path) -> None:  # the current folder is a run: eval's default out is inside it
    make_run(tmp)


def _empty_run_config(tmp: Path) -> None:
    make_run(tmp / "run")
    (tmp / "run" / "config.yaml").write_text("")


def _checkpoint_copied_away(tmp: Path) -> None:
    (folder,) = make_run(tmp / "run")
    shutil.copytree(folder, tmp / "ckpt")
    shutil.rmtree(tmp / "run")


def _existing_picture(tmp: Path) -> None:
    (tmp / "img").mkdir()
    (tmp / "img" / "s.png").write_bytes(b"an older picture")


BAD_INPUTS: list[tuple[str, Setup, list[str], str]] = [
    # (case, setup, argv, text the one stderr line must hold)
    ("eval out is a run", _old_run, [*ORCA, "--out", "run"], "holds a run"),
    ("eval out in a run", _old_run, [*ORCA, "--out", "run/eval"], "holds a run"),
    ("eval out in checkpoints", _old_run, [*ORCA, "--out", "run/checkpoints"], "holds a run"),
    ("eval default out in a run", _run_here, ORCA, "holds a run"),
    ("render into a run", _old_run, [*RENDER, "--out", "run/demo.gif"], "holds a run"),
    ("scene show into a run", _old_run, [*SHOW, "--out", "run/s.png"], "holds a run"),
    ("eval 400 Hz", _nothing, [*ORCA, "--control-hz", "400", "--out", "o"], "500 Hz or 250 Hz"),
    ("eval 30 Hz set", _nothing, [*ORCA, "--set", "env.control.hz=30", "--out", "o"], "31.25 Hz"),
    ("eval sweep 30 Hz", _nothing, [*ORCA, "--sweep", "control_hz=25,30", "--out", "o"], "31.25 Hz"),
    ("train 30 Hz", _nothing, [*LAUNCH, "--set", "env.control.hz=30"], "31.25 Hz or 29.41176471 Hz"),
    ("render 400 Hz", _nothing, [*RENDER, "--control-hz", "400", "--out", "d.gif"], "500 Hz"),
    ("eval empty run config", _empty_run_config, [*CKPT, "--scenes", TINY, "--out", "o"], "is empty"),
    ("render empty run config", _empty_run_config, [*RENDER[:1], *CKPT[1:3], "--out", "d.gif"], "is empty"),
    (
        "eval checkpoint away from its run",
        _checkpoint_copied_away,
        ["eval", "--checkpoint", "ckpt", "--episodes", "1", "--scenes", TINY, "--out", "o"],
        "--allow-default-config",
    ),
    ("eval huge episodes", _nothing, [*ORCA, "--episodes", "99999999999999999999", "--out", "o"], "GB"),
    ("eval huge family", _nothing, [*ORCA[:4], "circle:N=100000000,r=4", "--out", "o"], "robots"),
    ("scene show huge family", _nothing, ["scene", "show", "circle:N=100000000,r=4"], "robots"),
    ("scene show txt", _nothing, [*SHOW, "--out", "x.txt"], ".png"),
    ("scene show no suffix", _existing_picture, [*SHOW, "--out", "img/s"], ".png"),
    ("render every huge", _nothing, [*RENDER, "--every", "100000", "--out", "d.gif"], "--every 100000"),
    ("render no suffix", _nothing, [*RENDER, "--out", "demo"], ".gif"),
    # a cluster address that does not answer: one line at once, not retries for ever or a traceback
    (
        "launch address",
        _nothing,
        ["launch", "--workers", "1", *LAUNCH[2:], "--address", "127.0.0.1:1"],
        "no Ray cluster",
    ),
    (
        "launch ray://",
        _nothing,
        ["launch", "--workers", "1", *LAUNCH[2:], "--address", "ray://127.0.0.1:1"],
        "answers",
    ),
    (
        "eval ray address",
        _nothing,
        [*ORCA, "--backend", "ray", "--address", "127.0.0.1:1", "--out", "o"],
        "no Ray cluster",
    ),
    (
        "eval address form",
        _nothing,
        [*ORCA, "--backend", "ray", "--address", "head", "--out", "o"],
        "HOST:PORT",
    ),
    # a setting that would do nothing, yet be listed as a change
    (
        "eval safety set, no filter",
        _nothing,
        [*ORCA, "--set", "safety.margin=0.5", "--out", "o"],
        "--safety-filter",
    ),
    (
        "render safety set, no filter",
        _nothing,
        [*RENDER, "--set", "safety.horizon=2", "--out", "d.gif"],
        "filter is off",
    ),
    (
        "eval sweep margin, goal",
        _nothing,
        ["eval", "--policy", "goal", *ORCA[3:], "--sweep", "orca_margin=0.1,0.2"],
        "--policy orca",
    ),
    (
        "eval config is a folder",
        _existing_picture,
        [*ORCA, "--config", "img", "--out", "o"],
        "img: a folder; expected a YAML file",
    ),
]


@pytest.mark.parametrize(("case", "setup", "argv", "expected"), BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    case, setup, argv, expected, tmp_path, monkeypatch, capsys
):  # noqa: E501
    """The same checks as tests/test_bad_inputs.py's table."""
    _check_bad_input(case, setup, argv, expected, tmp_path, monkeypatch, capsys)


# --------------------------------------------------------------------------- what results record


def _results(out: Path) -> dict:
    return json.loads((out / "results.json").read_text())


def test_results_name_the_checkpoint_the_control_period_and_the_changed_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    (folder,) = make_run(tmp_path / "run")
    argv = [*CKPT, "--scenes", TINY, "--out", "o", "--set", "env.episode_seconds=2", "--json"]
    assert cli.main(argv) == 0
    import hashlib

    sha = hashlib.sha256((folder / "manifest.json").read_bytes()).hexdigest()
    row = _results(tmp_path / "o")[TINY]
    assert row["checkpoint"] == str(folder.resolve()) and row["checkpoint_sha256"] == sha
    assert row["physics_steps_per_control"] == 50 and row["control_period_s"] == pytest.approx(0.1)
    assert json.loads(row["config_changes"]) == {"env.episode_seconds": {"run": 4.0, "eval": 2.0}}
    for name in ("results.parquet", "episodes.parquet"):
        table = pq.read_table(tmp_path / "o" / name).to_pylist()
        assert {r["checkpoint_sha256"] for r in table} == {sha} and table[0]["control_period_s"] == 0.1
    assert sha[:12] in (tmp_path / "o" / "results.md").read_text()


def test_orca_results_record_the_control_period_and_no_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main([*ORCA, "--set", "env.episode_seconds=1", "--out", "o"]) == 0
    row = _results(tmp_path / "o")[TINY]
    assert row["checkpoint"] is None and row["control_period_s"] == pytest.approx(0.04)
    assert row["physics_steps_per_control"] == 20


def test_resume_refuses_another_checkpoint_and_keeps_the_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    make_run(tmp_path / "run")
    assert cli.main([*CKPT, "--scenes", TINY, "--out", "o"]) == 0
    cfg = load_config([tmp_path / "run" / "config.yaml"])  # the run trains on: a newer checkpoint
    learner = SACLearner(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2, seed=1)
    save_checkpoint(tmp_path / "run", learner_state=learner.state_dict(), counters={"env_steps": 999})
    capsys.readouterr()
    before = tree(tmp_path / "o")
    assert cli.main([*CKPT, "--scenes", f"{TINY},circle:N=3,r=1.5", "--out", "o", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint" in err[0] and "fresh --out" in err[0]
    assert tree(tmp_path / "o") == before


def test_resume_refuses_another_protocol(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    short = [*ORCA, "--set", "env.episode_seconds=1", "--out", "o"]
    assert cli.main(short) == 0
    capsys.readouterr()
    before = tree(tmp_path / "o")
    for change in (["--control-hz", "10"], ["--seed", "3"], ["--set", "env.robot.radius=0.18"]):
        assert cli.main([*short, "--resume", *change]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "fresh --out" in err[0], err
        assert tree(tmp_path / "o") == before


def test_resume_with_other_scenes_keeps_the_earlier_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    other = "circle:N=3,r=1.5"
    base = [*ORCA[:4], TINY, *ORCA[5:], "--set", "env.episode_seconds=1", "--out", "o"]
    assert cli.main(base) == 0
    first = _results(tmp_path / "o")[TINY]
    base[4] = other
    assert cli.main([*base, "--resume"]) == 0
    results = _results(tmp_path / "o")
    assert list(results) == [TINY, other] and results[TINY] == first
    scenes = [r["scene"] for r in pq.read_table(tmp_path / "o" / "results.parquet").to_pylist()]
    assert scenes == [TINY, other]
    assert {r["scene"] for r in pq.read_table(tmp_path / "o" / "episodes.parquet").to_pylist()} == {
        TINY,
        other,
    }


# --------------------------------------------------------------------------- run configs


def test_allow_default_config_evaluates_a_lone_checkpoint_with_the_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    (folder,) = make_run(tmp_path / "run")
    shutil.copytree(folder, tmp_path / "ckpt")
    argv = ["eval", "--checkpoint", "ckpt", "--episodes", "1", "--scenes", TINY, "--no-progress"]
    argv += ["--set", "env.episode_seconds=0.2", "--out", "o", "--allow-default-config"]
    assert cli.main(argv) == 0
    row = _results(tmp_path / "o")[TINY]
    assert row["config_base"] == "defaults" and row["checkpoint"] == str((tmp_path / "ckpt").resolve())
    assert json.loads(row["config_changes"]) == {"env.episode_seconds": {"run": 30.0, "eval": 0.2}}


# --------------------------------------------------------------------------- pictures


def test_a_gif_rendered_again_to_its_path_is_replaced_atomically(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    _existing_picture(tmp_path)
    assert cli.main([*RENDER, "--out", "img/d.gif"]) == 0 and cli.main([*RENDER, "--out", "img/d.gif"]) == 0
    assert cli.main([*RENDER, "--out", "img/s.png"]) == 0  # a summary picture replaces the older one
    assert (tmp_path / "img" / "d.gif").read_bytes().startswith(b"GIF8")
    assert (tmp_path / "img" / "s.png").read_bytes().startswith(b"\x89PNG")
    assert sorted(p.name for p in (tmp_path / "img").iterdir()) == ["d.gif", "s.png"]  # no temp files


def test_a_second_render_to_the_same_picture_is_refused_naming_the_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """While a live process renders OUT (OUT.lock beside it), another render to OUT is one line
    naming it and writes nothing; a gone process's lock is taken over; a render leaves no lock."""
    import socket
    import subprocess

    monkeypatch.chdir(tmp_path)
    _existing_picture(tmp_path)
    first = subprocess.Popen(["sleep", "60"])
    try:
        lock = {"pid": first.pid, "host": socket.gethostname(), "since": "2026-12-24 10:00:00"}
        (tmp_path / "img" / "d.gif.lock").write_text(json.dumps(lock))
        before = tree(tmp_path)
        capsys.readouterr()
        assert cli.main([*RENDER, "--out", "img/d.gif"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"in use by process {first.pid}" in err[0] and "d.gif" in err[0]
        assert tree(tmp_path) == before
    finally:
        first.kill()
        first.wait()
    assert cli.main([*RENDER, "--out", "img/d.gif"]) == 0
    assert sorted(p.name for p in (tmp_path / "img").iterdir()) == ["d.gif", "s.png"]


def test_a_scene_picture_drawn_again_to_its_path_is_replaced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    _existing_picture(tmp_path)
    assert cli.main([*SHOW, "--out", "img/s.png"]) == 0
    assert (tmp_path / "img" / "s.png").read_bytes().startswith(b"\x89PNG")
    assert [p.name for p in (tmp_path / "img").iterdir()] == ["s.png"]


def test_show_scene_replaces_its_own_picture_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rvop_dist.io import OutputPathError
    from rvop_dist.scenes.draw import show_scene

    monkeypatch.chdir(tmp_path)
    _existing_picture(tmp_path)
    assert show_scene(TINY, 0, Path("img/s.png")) == Path("img/s.png")
    assert (tmp_path / "img" / "s.png").read_bytes().startswith(b"\x89PNG")
    with pytest.raises(OutputPathError, match="use a .png file name"):
        show_scene(TINY, 0, Path("img/s"))
    assert [p.name for p in (tmp_path / "img").iterdir()] == ["s.png"]


def test_the_run_markers_are_the_training_side_ones() -> None:
    from rvop_dist.outputs import RUN_FILES
    from rvop_dist.train import run_dir

    assert RUN_FILES == run_dir.RUN_FILES


def test_the_simulator_never_rounds_a_control_rate() -> None:
    import dataclasses

    from rvop_dist.config import ConfigError, EnvConfig
    from rvop_dist.sim.simulator import Simulator

    env = EnvConfig()  # replace() skips validation, as code building an EnvConfig by hand may
    with pytest.raises(ConfigError, match="500 Hz or 250 Hz"):
        Simulator(dataclasses.replace(env, control=dataclasses.replace(env.control, hz=400.0)))


@pytest.mark.timeout(60)
def test_a_scene_spread_over_2_km_is_drawn(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    scene = {"robots": [{"start": [-1000, 0], "goal": [1000, 0]}], "view": [2, 1000]}
    (tmp_path / "wide.yaml").write_text(yaml.safe_dump(scene))
    assert cli.main(["scene", "show", "circle:N=2,r=1000", "--out", "a.png"]) == 0
    assert cli.main(["scene", "show", "wide.yaml", "--out", "b.png"]) == 0
    assert (tmp_path / "a.png").stat().st_size < 5_000_000 and (tmp_path / "b.png").is_file()


@pytest.mark.timeout(40)
def test_a_large_scene_file_loads_in_seconds_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rvop_dist.scenes.scene_file import load_scene_file

    cylinders = [
        f"  - {{type: cylinder, center: [{x}.5, {y}.5], radius: 0.1}}"
        for x in range(-100, 100)
        for y in range(5, 105)
    ]
    text = "robots:\n  - {start: [-3, 0], goal: [3, 0]}\nobstacles:\n" + "\n".join(cylinders) + "\n"
    (tmp_path / "big.yaml").write_text(text)
    layout = load_scene_file(tmp_path / "big.yaml")
    assert len(layout.obstacles.circles) == 20_000
    assert "big.yaml" in capsys.readouterr().err  # a progress line for a file this size


def test_a_second_eval_into_the_same_out_is_refused_naming_the_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """One writer per results folder: while a live process holds OUT/eval.lock, another eval into
    OUT is one line naming it and leaves OUT as it was; the lock of a process that is gone is
    taken over, and a finished eval leaves no lock."""
    import json as _json
    import socket
    import subprocess

    monkeypatch.chdir(tmp_path)
    (tmp_path / "o").mkdir()
    first = subprocess.Popen(["sleep", "60"])
    try:
        lock = {"pid": first.pid, "host": socket.gethostname(), "since": "2026-12-24 10:00:00"}
        (tmp_path / "o" / "eval.lock").write_text(_json.dumps(lock))
        before = tree(tmp_path)
        capsys.readouterr()
        assert cli.main([*ORCA, "--out", "o"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"o is in use by process {first.pid}" in err[0]
        assert "one evaluation at a time writes a results folder" in err[0]
        assert tree(tmp_path) == before
    finally:
        first.kill()
        first.wait()
    assert cli.main([*ORCA, "--out", "o"]) == 0  # its process is gone: the lock is taken over
    assert (tmp_path / "o" / "results.json").is_file() and not (tmp_path / "o" / "eval.lock").exists()
