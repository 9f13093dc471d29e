"""Bad input to the robot runtime and to ``rvop-dist export`` (issue 24): the runtime never turns
bad numbers into a command, and export never guesses a config, never writes into a run folder and
never replaces a file that is not an earlier export's. CLI cases: exit code 2, one line on stderr,
nothing on disk changed."""

from __future__ import annotations

import json
import logging
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rvop_dist import cli
from rvop_dist.deploy import Command, RobotPolicy, load_exported
from rvop_dist.layout import Obstacles
from tests.test_bad_inputs import make_run, remove_manifest, tree

OWN = [0.0, 0.0, 0.0, 0.1, 0.0, 0.0]
GOAL = [1.5, 0.0]
NEIGHBOURS = [
    [1.0, 0.5, 0.0, 0.0, -1.0, 0.5],
    [-1.0, 0.5, 0.1, 0.0, 1.0, 0.5],
    [0.5, -1.0, 0.0, 0.1, 0.5, 1.0],
]
OBSTACLES = Obstacles(
    circles=np.array([[0.0, 1.0, 0.1]]),
    polygons=(np.array([[2.0, 2.0], [2.5, 2.0], [2.5, 2.5]]),),
    walls=np.array([[-2.0, -2.0, 2.0, -2.0]]),
)


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory) -> Path:
    """A debug-config run and its export (policy.onnx / .npz / .json), made once."""
    root = tmp_path_factory.mktemp("runtime")
    make_run(root / "run")
    assert (
        cli.main(["export", "--checkpoint", str(root / "run"), "--out", str(root / "exp" / "policy.onnx")])
        == 0
    )
    return root / "exp"


@pytest.fixture
def export_copy(export_dir: Path, tmp_path: Path) -> Path:
    """A private copy of the export, free to edit: returns its policy.npz."""
    for p in export_dir.iterdir():
        shutil.copy(p, tmp_path / p.name)
    return tmp_path / "policy.npz"


@pytest.fixture(scope="module")
def policy(export_dir: Path) -> RobotPolicy:
    return RobotPolicy.load(export_dir / "policy.npz")


@pytest.fixture(scope="module")
def stopping(export_dir: Path) -> RobotPolicy:
    return RobotPolicy.load(export_dir / "policy.npz", on_bad_input="stop")


def with_value(rows, index, value):
    rows = [list(r) for r in rows]
    rows[index[0]][index[1]] = value
    return rows


def obstacles_with(kind: str, value: float) -> Obstacles:
    circles, walls, polygon = OBSTACLES.circles.copy(), OBSTACLES.walls.copy(), OBSTACLES.polygons[0].copy()
    {"circles": circles[0], "walls": walls[0], "polygons": polygon[1]}[kind][1] = value
    return Obstacles(circles=circles, polygons=(polygon,), walls=walls)


# --------------------------------------------------------------------------- non-finite inputs

NON_FINITE: list[tuple[str, dict, str]] = [
    # (case, arguments changed from the good call, the field the message names)
    ("own vx nan", {"own_state": with_value([OWN], (0, 3), np.nan)[0]}, "own_state.vx is nan"),
    ("own heading inf", {"own_state": with_value([OWN], (0, 2), np.inf)[0]}, "own_state.heading is inf"),
    ("own x -inf", {"own_state": with_value([OWN], (0, 0), -np.inf)[0]}, "own_state.x is -inf"),
    ("goal y nan", {"goal": [1.5, np.nan]}, "goal.y is nan"),
    ("neighbour vx nan", {"neighbours": with_value(NEIGHBOURS, (2, 2), np.nan)}, "neighbours[2].vx is nan"),
    (
        "neighbour goal inf",
        {"neighbours": with_value(NEIGHBOURS, (0, 5), np.inf)},
        "neighbours[0].goal_y is inf",
    ),
    ("circle nan", {"obstacles": obstacles_with("circles", np.nan)}, "obstacles.circles[0].cy is nan"),
    ("wall nan", {"obstacles": obstacles_with("walls", np.nan)}, "obstacles.walls[0].y1 is nan"),
    ("polygon inf", {"obstacles": obstacles_with("polygons", np.inf)}, "obstacles.polygons[0][1].y is inf"),
    # finite but so large that the observation overflows
    (
        "huge positions",
        {"own_state": [1e308, 0, 0, 0, 0, 0], "neighbours": [[-1e308, 0, 0, 0, 0, 0]]},
        "observation",
    ),
]


def call(policy: RobotPolicy, method: str = "act", **changed):
    args = {"own_state": OWN, "goal": GOAL, "neighbours": NEIGHBOURS, "obstacles": OBSTACLES, **changed}
    return getattr(policy, method)(args["own_state"], args["goal"], args["neighbours"], args["obstacles"])


def test_good_input_gives_a_finite_command(policy: RobotPolicy, stopping: RobotPolicy) -> None:
    command = call(policy)
    assert np.isfinite(command[:4]).all() and np.isfinite(command.action).all() and command.reason == ""
    np.testing.assert_array_equal(call(stopping).action, command.action)


@pytest.mark.parametrize(("case", "changed", "field"), NON_FINITE, ids=[c[0] for c in NON_FINITE])
@pytest.mark.parametrize("method", ["act", "observe"])
def test_non_finite_input_raises_naming_the_field(policy, case, changed, field, method) -> None:
    from rvop_dist.deploy import BadInputError

    with warnings.catch_warnings():  # the error is the whole report: no numpy overflow warning
        warnings.simplefilter("error")
        with pytest.raises(BadInputError, match=field.replace("[", r"\[").replace("]", r"\]")):
            call(policy, method, **changed)
    call(policy)  # the policy is not left in a bad state (obstacle contours, caches)


@pytest.mark.parametrize(("case", "changed", "field"), NON_FINITE, ids=[c[0] for c in NON_FINITE])
def test_stop_option_returns_zero_wheel_speeds_and_the_reason(stopping, case, changed, field) -> None:
    command = call(stopping, **changed)
    assert isinstance(command, Command)
    assert (command.v, command.omega, command.wheel_left, command.wheel_right) == (0.0, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(command.action, np.zeros(2, np.float32))
    assert field in command.reason
    assert call(stopping).reason == ""  # good input again: a normal command


def test_on_bad_input_must_be_raise_or_stop(export_dir: Path) -> None:
    with pytest.raises(ValueError, match="on_bad_input 'ignore'.*'raise' or 'stop'"):
        RobotPolicy.load(export_dir / "policy.npz", on_bad_input="ignore")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- wrong shapes

SHAPES: list[tuple[str, dict, str]] = [
    (
        "neighbours 5 wide",
        {"neighbours": [r[:5] for r in NEIGHBOURS]},
        r"neighbours: expected shape \(K, 6\)",
    ),
    ("neighbours 12 wide", {"neighbours": [NEIGHBOURS[0] * 2]}, r"got \(1, 12\)"),
    (
        "neighbours flat",
        {"neighbours": NEIGHBOURS[0] + NEIGHBOURS[1]},
        r"neighbours: expected shape \(K, 6\)",
    ),
    ("neighbours 3-D", {"neighbours": [NEIGHBOURS]}, r"got \(1, 3, 6\)"),
    ("own state 5", {"own_state": OWN[:5]}, r"own_state: expected 6 numbers.*got shape \(5,\)"),
    ("own state 7", {"own_state": [*OWN, 0.0]}, r"own_state: expected 6 numbers"),
    ("goal 3", {"goal": [1.0, 2.0, 3.0]}, r"goal: expected 2 numbers \(x, y\), got shape \(3,\)"),
    (
        "circles 2 wide",
        {"obstacles": Obstacles(circles=np.zeros((1, 2)))},
        r"obstacles.circles: expected shape \(N, 3\)",
    ),
    (
        "walls 3 wide",
        {"obstacles": Obstacles(walls=np.zeros((2, 3)))},
        r"obstacles.walls: expected shape \(N, 4\)",
    ),
    (
        "polygon 3-D points",
        {"obstacles": Obstacles(polygons=(np.zeros((4, 3)),))},
        r"obstacles.polygons\[0\]: expected shape \(k, 2\)",
    ),
    ("not obstacles", {"obstacles": [[0.0, 1.0, 0.1]]}, "obstacles: expected an Obstacles"),
    # the scene rules: a map that would give a wrong contour is refused, not used
    (
        "negative radius",
        {"obstacles": Obstacles(circles=[[2.0, 0.0, -0.3]])},
        "obstacles: obstacle cylinder 0: radius must be positive, got -0.3",
    ),
    ("zero radius", {"obstacles": Obstacles(circles=[[2.0, 0.0, 0.0]])}, "radius must be positive"),
    (
        "clockwise polygon",
        {"obstacles": Obstacles(polygons=(np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]),))},
        "obstacles: obstacle polygon 0: vertices are clockwise",
    ),
    (
        "zero-length wall",
        {"obstacles": Obstacles(walls=[[1.0, 1.0, 1.0, 1.0]])},
        "obstacle wall 0: has zero length",
    ),
]


@pytest.mark.parametrize(("case", "changed", "pattern"), SHAPES, ids=[c[0] for c in SHAPES])
@pytest.mark.parametrize("which", ["policy", "stopping"])
def test_wrong_shapes_raise_naming_the_argument(request, which, case, changed, pattern) -> None:
    """Shapes are a wiring bug, not a sensor glitch: an error even with on_bad_input='stop'."""
    from rvop_dist.deploy import BadInputError

    with pytest.raises(BadInputError, match=pattern):
        call(request.getfixturevalue(which), **changed)


def test_no_neighbours_is_fine(policy: RobotPolicy) -> None:
    empties: tuple[object, ...] = ((), [], np.zeros((0, 6)))
    for empty in empties:
        assert np.isfinite(call(policy, neighbours=empty).action).all()


# --------------------------------------------------------------------------- the network's output


def test_a_non_finite_network_output_never_becomes_a_command(export_dir: Path) -> None:
    from rvop_dist.deploy import BadInputError

    for mode in ("raise", "stop"):
        policy = RobotPolicy.load(export_dir / "policy.npz", on_bad_input=mode)
        policy.network = lambda obs: np.array([np.nan, 0.5], np.float32)  # type: ignore[assignment]
        if mode == "raise":
            with pytest.raises(BadInputError, match="network output"):
                call(policy)
        else:
            command = call(policy)
            assert command[:4] == (0.0, 0.0, 0.0, 0.0) and "network output" in command.reason


def test_command_refuses_a_non_finite_action(policy: RobotPolicy) -> None:
    from rvop_dist.deploy import BadInputError

    with pytest.raises(BadInputError, match="action"):
        policy.command([np.nan, 0.0])


# --------------------------------------------------------------------------- loading an export


def rewrite_npz(npz: Path, edit: Callable[[dict], None]) -> None:
    with np.load(npz) as f:
        arrays = dict(f)
    edit(arrays)
    with open(npz, "wb") as fh:
        np.savez(fh, **arrays)


def test_changed_weights_are_refused_naming_both_files(export_copy: Path) -> None:
    from rvop_dist.deploy import ExportFileError

    rewrite_npz(export_copy, lambda a: a["layer0_bias"].__iadd__(0.01))
    with pytest.raises(ExportFileError) as info:
        RobotPolicy.load(export_copy)
    message = str(info.value)
    assert str(export_copy) in message and "policy.json" in message and "weights_sha256" in message
    with pytest.raises(ExportFileError):
        load_exported(export_copy.with_suffix(".onnx"))


def test_an_old_export_without_a_hash_loads_with_one_warning(export_copy: Path, caplog) -> None:
    meta_path = export_copy.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    del meta["weights_sha256"]
    meta_path.write_text(json.dumps(meta))
    with caplog.at_level(logging.WARNING):
        RobotPolicy.load(export_copy)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "weights_sha256" in warnings[0] and "\n" not in warnings[0]


def test_non_finite_weights_are_refused_even_with_a_matching_hash(export_copy: Path) -> None:
    import hashlib

    from rvop_dist.deploy import ExportFileError

    rewrite_npz(export_copy, lambda a: a["layer1_weight"].__setitem__((0, 0), np.nan))
    meta_path = export_copy.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["weights_sha256"] = hashlib.sha256(export_copy.read_bytes()).hexdigest()
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ExportFileError, match="layer1_weight.*not finite"):
        RobotPolicy.load(export_copy)


@pytest.mark.parametrize(
    "damage, text",
    [
        (lambda meta_text: meta_text[: len(meta_text) // 2], "not valid JSON"),
        (lambda meta_text: "[1, 2]", "expected a JSON object, got list"),
        (
            lambda meta_text: json.dumps({k: v for k, v in json.loads(meta_text).items() if k != "network"}),
            "field 'network' is missing or malformed",
        ),
        (
            lambda meta_text: json.dumps({k: v for k, v in json.loads(meta_text).items() if k != "robot"}),
            "field 'robot' is missing or malformed",
        ),
    ],
    ids=["truncated", "a list", "no network", "no robot"],
)
def test_a_damaged_policy_json_is_named(export_copy: Path, damage, text) -> None:
    from rvop_dist.deploy import ExportFileError

    meta_path = export_copy.with_suffix(".json")
    meta_path.write_text(damage(meta_path.read_text()))
    with pytest.raises(ExportFileError) as info:
        RobotPolicy.load(export_copy)
    assert str(meta_path) in str(info.value) and text in str(info.value)


# --------------------------------------------------------------------------- rvop-dist export

Setup = Callable[[Path], None]


def _run(tmp: Path) -> None:
    make_run(tmp / "run")


def _run_and(write: Callable[[Path], None]) -> Setup:
    def setup(tmp: Path) -> None:
        make_run(tmp / "run")
        write(tmp)

    return setup


def _empty_config(tmp: Path) -> None:
    (tmp / "run" / "config.yaml").write_text("")


def _comment_config(tmp: Path) -> None:
    (tmp / "run" / "config.yaml").write_text("# nothing here\n")


def _no_config(tmp: Path) -> None:
    (tmp / "run" / "config.yaml").unlink()


def _copied_checkpoint(tmp: Path) -> None:
    """A checkpoint folder copied out of its run, below a folder that holds another config.yaml."""
    (folder,) = (tmp / "run" / "checkpoints").glob("ckpt-*")
    (tmp / "other").mkdir()
    (tmp / "other" / "config.yaml").write_text((tmp / "run" / "config.yaml").read_text())
    shutil.copytree(folder, tmp / "other" / "copies" / "ckpt")


def _foreign_learner(tmp: Path) -> None:
    import torch

    (folder,) = (tmp / "run" / "checkpoints").glob("ckpt-*")
    remove_manifest(folder)
    torch.save({"x": torch.zeros(3)}, folder / "learner.pt")


def _other_runs_learner(tmp: Path) -> None:
    """The run's checkpoint holds another run's learner.pt (a 24-wide network), without its manifest."""
    (other,) = make_run(tmp / "other", "sac.hidden_sizes=[24]")
    (folder,) = (tmp / "run" / "checkpoints").glob("ckpt-*")
    remove_manifest(folder)
    shutil.copy(other / "learner.pt", folder / "learner.pt")
    shutil.rmtree(tmp / "other")


def _unrelated(name: str) -> Callable[[Path], None]:
    def write(tmp: Path) -> None:
        (tmp / name).write_text('{"mine": true}\n')

    return write


EXPORT = ["export", "--checkpoint", "run"]
BAD_EXPORTS: list[tuple[str, Setup, list[str], str]] = [
    ("out in run folder", _run, [*EXPORT, "--out", "run/p.onnx"], "run: a run or model folder"),
    ("out below run folder", _run, [*EXPORT, "--out", "run/exports/p.onnx"], "run: a run or model folder"),
    ("out in checkpoints", _run, [*EXPORT, "--out", "run/checkpoints/p.onnx"], "a run or model folder"),
    ("unrelated json", _run_and(_unrelated("p.json")), [*EXPORT, "--out", "p.onnx"], "p.json"),
    ("unrelated npz", _run_and(_unrelated("p.npz")), [*EXPORT, "--out", "p.onnx"], "p.npz"),
    ("unrelated onnx", _run_and(_unrelated("p.onnx")), [*EXPORT, "--out", "p.onnx"], "p.onnx"),
    ("foreign learner", _run_and(_foreign_learner), [*EXPORT, "--out", "p.onnx"], "missing keys"),
    (
        "another run's learner",
        _run_and(_other_runs_learner),
        [*EXPORT, "--out", "p.onnx"],
        "hidden sizes [24], the config gives obs_dim 180 (env.obs) and hidden sizes [32, 32] (sac)",
    ),
    (
        "another run's learner, eval",
        _run_and(_other_runs_learner),
        ["eval", "--checkpoint", "run", "--scenes", "circle:N=2,r=1.5", "--episodes", "1", "--out", "o"],
        "weights from another run, or --config not the run's training config",
    ),
    ("empty run config", _run_and(_empty_config), [*EXPORT, "--out", "p.onnx"], "config.yaml is empty"),
    ("comment-only config", _run_and(_comment_config), [*EXPORT, "--out", "p.onnx"], "config.yaml is empty"),
    ("no run config", _run_and(_no_config), [*EXPORT, "--out", "p.onnx"], "--allow-default-config"),
    (
        "copied checkpoint",
        _run_and(_copied_checkpoint),
        ["export", "--checkpoint", "other/copies/ckpt", "--out", "p.onnx"],
        "--allow-default-config",
    ),
    (
        "only --set",
        _run_and(_no_config),
        [*EXPORT, "--out", "p.onnx", "--set", "env.robot.radius=0.3"],
        "--allow-default-config",
    ),
]


def refused_line(argv: list[str], root: Path, capsys) -> str:
    """Run the CLI: it must exit 2 with one ``rvop-dist:`` line on stderr, print nothing on
    stdout and leave ``root`` as it was. Returns that line."""
    capsys.readouterr()
    before = tree(root)
    code = cli.main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert (code, len(lines), out) == (2, 1, ""), err
    assert lines[0].startswith("rvop-dist: ") and "Traceback" not in err
    assert tree(root) == before
    return lines[0]


@pytest.mark.parametrize(("case", "setup", "argv", "expected"), BAD_EXPORTS, ids=[c[0] for c in BAD_EXPORTS])
def test_bad_export_is_one_line_exit_2_and_writes_nothing(
    case, setup, argv, expected, tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    setup(tmp_path)
    assert expected in refused_line(argv, tmp_path, capsys)


def test_foreign_learner_names_the_file_and_every_missing_key(tmp_path: Path) -> None:
    from rvop_dist.config import UserError
    from rvop_dist.export import load_actor

    _run(tmp_path)
    _foreign_learner(tmp_path)
    with pytest.raises(UserError) as info:
        load_actor(tmp_path / "run")
    message = str(info.value)
    assert "learner.pt" in message and "KeyError" not in message
    for key in ("obs_dim", "act_dim", "hidden_sizes", "actor"):
        assert repr(key) in message


def test_allow_default_config_exports_the_defaults_on_request(tmp_path: Path, monkeypatch) -> None:
    from rvop_dist.config import Config

    monkeypatch.chdir(tmp_path)
    _run(tmp_path)
    _empty_config(tmp_path)
    assert cli.main([*EXPORT, "--out", "p.onnx", "--allow-default-config"]) == 0
    meta = json.loads((tmp_path / "p.json").read_text())
    assert meta["robot"]["radius"] == Config().env.robot.radius


def test_a_re_export_to_the_same_out_replaces_nothing(tmp_path: Path, monkeypatch, capsys) -> None:
    """The rule for an existing .onnx (refused) holds for its .npz and .json too."""
    monkeypatch.chdir(tmp_path)
    _run(tmp_path)
    assert cli.main([*EXPORT, "--out", "p.onnx"]) == 0
    (tmp_path / "p.onnx").unlink()  # only the side files are left
    assert "p.npz already exists" in refused_line([*EXPORT, "--out", "p.onnx"], tmp_path, capsys)


def test_a_failed_export_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:
    """All three files are written to a temporary folder first: a failure writes none of them."""
    from rvop_dist import export

    monkeypatch.chdir(tmp_path)
    _run(tmp_path)
    before = tree(tmp_path)

    def broken(*args, **kwargs):
        raise RuntimeError("exporter crashed")

    monkeypatch.setattr(export, "_write_onnx", broken)
    with pytest.raises(RuntimeError, match="exporter crashed"):
        cli.main([*EXPORT, "--out", "p.onnx"])
    assert tree(tmp_path) == before


def test_a_folder_loads_its_policy_npz_or_says_what_it_lacks(export_copy: Path, tmp_path: Path) -> None:
    folder = export_copy.parent
    np.testing.assert_array_equal(
        call(RobotPolicy.load(folder)).action, call(RobotPolicy.load(export_copy)).action
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty: a folder without policy.npz; give an export's"):
        RobotPolicy.load(empty)


def test_a_checkpoint_without_its_manifest_is_said_to_have_none(tmp_path: Path, monkeypatch) -> None:
    """Results name what their hash is of: a checkpoint without manifest.json is named by its
    learner.pt, and the table's line says "no manifest" instead of "manifest sha256"."""
    monkeypatch.chdir(tmp_path)
    (folder,) = make_run(tmp_path / "run")
    remove_manifest(folder)
    argv = ["eval", "--checkpoint", "run", "--protocol", "training", "--scenes", "circle:N=2,r=1.5"]
    assert cli.main([*argv, "--episodes", "1", "--no-progress", "--out", "o"]) == 0
    row = json.loads((tmp_path / "o" / "results.json").read_text())["circle:N=2,r=1.5"]
    assert row["checkpoint_hashed"] == "learner.pt"
    text = (tmp_path / "o" / "results.md").read_text()
    assert "(no manifest; learner.pt sha256 " in text and "manifest sha256" not in text


def test_policy_json_names_counters_only_with_a_manifest(tmp_path: Path, monkeypatch) -> None:
    """counters.json belongs to the weights only through the manifest: without one, policy.json
    says so and names no update or step count."""
    monkeypatch.chdir(tmp_path)
    (folder,) = make_run(tmp_path / "run")
    assert cli.main([*EXPORT, "--out", "a.onnx"]) == 0
    source = json.loads((tmp_path / "a.json").read_text())["source"]
    assert source["updates"] == 10 and len(source["manifest_sha256"]) == 64
    remove_manifest(folder)
    assert cli.main([*EXPORT, "--out", "b.onnx"]) == 0
    source = json.loads((tmp_path / "b.json").read_text())["source"]
    assert source["updates"] is None and source["env_steps"] is None
    assert source["manifest_sha256"].startswith("none")
