"""User scene YAML files: loading, defaults, round trip and every error case."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from rvop_dist.scenes.generators import SCENES, make_layout
from rvop_dist.scenes.scene_file import load_scene_file, parse_scene, save_scene_file
from rvop_dist.scenes.validation import SceneError

EXAMPLE = Path(__file__).resolve().parents[1] / "configs" / "scenes" / "example.yaml"


def write(tmp_path: Path, text: str, name: str = "scene.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def base() -> dict:
    return {
        "name": "t",
        "robots": [{"start": [-4, 0], "goal": [4, 0]}, {"start": [4, 0], "heading": 1.0, "goal": [-4, 0]}],
        "obstacles": [
            {"type": "cylinder", "center": [0, 2], "radius": 0.3},
            {"type": "polygon", "vertices": [[1, -2], [2, -2], [1.5, -1]]},
            {"type": "wall", "from": [-6, -3], "to": [6, -3]},
        ],
    }


def test_example_file_loads() -> None:
    layout = make_layout(str(EXAMPLE), 0)
    assert layout.name == "example-crossing" and layout.num_robots == 4
    assert layout.view == (12.0, 10.0)
    assert len(layout.obstacles.circles) == 1 and len(layout.obstacles.polygons) == 1
    assert len(layout.obstacles.walls) == 2


def test_defaults_heading_name_view(tmp_path: Path) -> None:
    data = base()
    del data["name"]
    path = write(tmp_path, yaml.safe_dump(data), "crossing.yml")
    layout = load_scene_file(path)
    assert layout.name == "crossing"
    np.testing.assert_allclose(layout.headings, [0.0, 1.0])  # robot 0 faces its goal (+x)
    w, h = layout.view
    assert w >= 2 * 4 and h >= 2 * 2.3  # fits starts, goals and the cylinder
    data["robots"][0]["goal"] = [-4, 3]  # straight up from its start
    assert load_scene_file(write(tmp_path, yaml.safe_dump(data))).headings[0] == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("name", ["2-0", "5-4", "6-3", "circle:N=8,r=3,obstacles=4"])
def test_round_trip(tmp_path: Path, name: str) -> None:
    original = make_layout(name, 3)
    path = tmp_path / "out" / "scene.yaml"
    save_scene_file(original, path)
    loaded = load_scene_file(path)
    assert loaded.name == original.name and loaded.view == original.view
    for field in ("starts", "headings", "goals"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(original, field))
    np.testing.assert_array_equal(loaded.obstacles.circles, original.obstacles.circles)
    np.testing.assert_array_equal(loaded.obstacles.walls, original.obstacles.walls)
    assert len(loaded.obstacles.polygons) == len(original.obstacles.polygons)
    for p, q in zip(loaded.obstacles.polygons, original.obstacles.polygons, strict=True):
        np.testing.assert_array_equal(p, q)


def test_every_named_scene_saves_and_reloads(tmp_path: Path) -> None:
    for name in SCENES:
        save_scene_file(make_layout(name, 0), tmp_path / f"{name}.yaml")
        assert load_scene_file(tmp_path / f"{name}.yaml").num_robots == make_layout(name, 0).num_robots


def mutate(edit) -> dict:
    data = base()
    edit(data)
    return data


ERRORS = [
    (lambda d: d["robots"][1].pop("goal"), r"robots\[1\]: missing field 'goal'"),
    (lambda d: d.pop("robots"), r"missing field 'robots'"),
    (
        lambda d: d["robots"][0].update(strat=[0, 0]),
        r"robots\[0\]: unknown field 'strat' \(did you mean 'start'\?\)",
    ),
    (lambda d: d.update(obstacle=[]), r"unknown field 'obstacle' \(did you mean 'obstacles'\?\)"),
    (
        lambda d: d["obstacles"][0].update(type="cylnder"),
        r"obstacles\[0\]: unknown obstacle type 'cylnder' \(did you mean 'cylinder'\?\)",
    ),
    (lambda d: d["obstacles"][0].pop("type"), r"obstacles\[0\]: missing field 'type'"),
    (lambda d: d["obstacles"][2].update(radius=1), r"obstacles\[2\]: unknown field 'radius'"),
    (lambda d: d["obstacles"][0].pop("radius"), r"obstacles\[0\]: missing field 'radius'"),
    (
        lambda d: d["robots"][0].update(start=[1, 2, 3]),
        r"robots\[0\]\.start: expected \[x, y\], got \[1, 2, 3\]",
    ),
    (lambda d: d["robots"][0].update(start="here"), r"robots\[0\]\.start: expected \[x, y\]"),
    (
        lambda d: d["robots"][0].update(heading=True),
        r"robots\[0\]\.heading: expected a finite number, got True",
    ),
    (lambda d: d["robots"][0].update(goal=[1, "x"]), r"robots\[0\]\.goal: expected a finite number, got 'x'"),
    (
        lambda d: d["obstacles"][1].update(vertices=[[1, 2], [3]]),
        r"obstacles\[1\]\.vertices\[1\]: expected \[x, y\]",
    ),
    (lambda d: d.update(view=[10]), r"view: expected \[x, y\]"),
    (lambda d: d.update(view=[10, -1]), r"view: width and height must be positive"),
    (lambda d: d.update(robots=[]), r"robots: expected a non-empty list"),
    (lambda d: d.update(obstacles={"type": "wall"}), r"obstacles: expected a list"),
    (lambda d: d["robots"].append("robot"), r"robots\[2\]: expected a mapping"),
    (
        lambda d: d["robots"][1].update(start=[-3.7, 0.1]),
        r"robot 1: start overlaps robot 0 \(distance 0\.32 m < 0\.40 m\)",
    ),
    (
        lambda d: d["robots"][0].update(goal=[1.5, -1.7]),
        r"robot 0: goal \(1\.50, -1\.70\) is inside obstacles\[1\] \(polygon\)",
    ),
    (
        lambda d: d["robots"][0].update(goal=[0.0, 2.45]),
        r"robot 0: goal \(0\.00, 2\.45\) touches obstacles\[0\] \(cylinder\)",
    ),
    (
        lambda d: d["obstacles"][1].update(vertices=[[1, -2], [1.5, -1], [2, -2]]),
        r"obstacles\[1\]: vertices are clockwise",
    ),
    (lambda d: d["obstacles"][0].update(radius=0), r"obstacles\[0\]\.radius: must be positive"),
    (lambda d: d["obstacles"][2].update(to=[-6, -3]), r"obstacles\[2\]: wall has zero length"),
    (lambda d: d.update(name=""), r"name: expected a non-empty string"),
]


@pytest.mark.parametrize(("edit", "message"), ERRORS)
def test_errors_name_file_and_item(tmp_path: Path, edit, message: str) -> None:
    path = write(tmp_path, yaml.safe_dump(mutate(edit)))
    with pytest.raises(SceneError, match=message) as info:
        load_scene_file(path)
    assert str(info.value).startswith(f"{path}: ")


def test_base_is_valid_and_errors_mean_nothing_returned(tmp_path: Path) -> None:
    assert load_scene_file(write(tmp_path, yaml.safe_dump(base()))).num_robots == 2
    # A problem in the last item still fails the whole file: nothing half-built comes back.
    bad = mutate(lambda d: d["obstacles"].append({"type": "wall", "from": [0, 0], "to": [0, 0]}))
    with pytest.raises(SceneError, match=r"obstacles\[3\]"):
        parse_scene(bad, source="mem")


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene_file(tmp_path / "missing.yaml")
    with pytest.raises(SceneError, match=r"bad\.yaml: not valid YAML"):
        load_scene_file(write(tmp_path, "robots: [start: [1, 2}", "bad.yaml"))
    with pytest.raises(SceneError, match=r"list\.yaml: expected a mapping"):
        load_scene_file(write(tmp_path, "- 1\n- 2\n", "list.yaml"))
    with pytest.raises(SceneError, match="overlaps"):  # robot radius is honoured
        load_scene_file(write(tmp_path, yaml.safe_dump(base())), robot_radius=4.5)


def test_numbers_in_exponent_form_load(tmp_path: Path) -> None:
    text = yaml.safe_dump(base()).replace("radius: 0.3", "radius: 3e-1")
    assert "3e-1" in text
    layout = load_scene_file(write(tmp_path, text))
    assert layout.obstacles.circles[0, 2] == pytest.approx(0.3)


def test_a_key_given_twice_is_an_error(tmp_path: Path) -> None:
    text = "name: a\nname: b\nrobots:\n  - {start: [-4, 0], goal: [4, 0]}\n"
    with pytest.raises(SceneError, match=r"scene\.yaml: not valid YAML: .*key 'name' given twice"):
        load_scene_file(write(tmp_path, text))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["robots"][0].update(goal=[-4, 0]), r"robots\[0\]: start and goal are the same point"),
        (lambda d: d["robots"][0].update(goal=[1e6, 0]), r"robots\[0\]\.goal: .* outside the ±1000 m"),
        (
            lambda d: d["obstacles"][0].update(center=[0, -1e6]),
            r"obstacles\[0\]\.center: .* outside the ±1000 m",
        ),
    ],
)
def test_start_on_goal_and_absurd_coordinates_are_rejected(tmp_path: Path, edit, message: str) -> None:
    with pytest.raises(SceneError, match=message):
        load_scene_file(write(tmp_path, yaml.safe_dump(mutate(edit))))


def test_a_scene_file_of_more_robots_than_mujoco_can_hold_fails_at_validation(tmp_path):
    """10,000 robots once passed validation and failed in MuJoCo about 250 s later."""
    from rvop_dist.scenes.validation import MAX_ROBOTS

    rows = "\n".join(f"  - {{start: [{i}, 0], goal: [{i}, 5]}}" for i in range(MAX_ROBOTS + 1))
    path = tmp_path / "crowd.yaml"
    path.write_text("robots:\n" + rows + "\n")
    with pytest.raises(ValueError, match=f"{MAX_ROBOTS + 1} robots, more than the {MAX_ROBOTS}"):
        make_layout(str(path), 0)
