"""tools/compare_results.py: the results table of docs/shipped-policy.md from eval results."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from compare_results import load_column, means_table, metric_names, only_scenes, table  # noqa: E402


def write(path: Path, scenes: dict[str, float], hz: float = 25.0) -> str:
    rows = {
        scene: {
            "robot_success_rate": value,
            "robot_success_rate_lo": value - 0.05,
            "robot_success_rate_hi": min(1.0, value + 0.05),
            "episode_success_rate": value / 2,
            "control_hz": hz,
        }
        for scene, value in scenes.items()
    }
    path.write_text(json.dumps(rows))
    return str(path)


def test_table_has_every_scene_a_mean_over_shared_scenes_and_the_thesis(tmp_path):
    ours = load_column("ours=" + write(tmp_path / "a.json", {"2-0": 0.9, "2-2": 1.0}))
    orca = load_column("orca=" + write(tmp_path / "b.json", {"2-0": 0.5}))
    text = table([ours, orca], thesis=True).splitlines()
    assert text[0] == (
        "| scene | ours: robot success | ours: episode success | orca: robot success | "
        "orca: episode success | thesis: success |"
    )
    assert text[2] == "| 2-0 | 0.900 [0.85, 0.95] | 0.450 | 0.500 [0.45, 0.55] | 0.250 | 0.982 |"
    assert text[3] == "| 2-2 | 1.000 [0.95, 1.00] | 0.500 | - | - | 1.000 |"
    assert len(text) == 4  # one shared scene: no mean row


def test_mean_row_averages_the_scenes_every_column_has(tmp_path):
    ours = load_column("ours=" + write(tmp_path / "a.json", {"2-0": 0.9, "2-2": 0.7}))
    last = table([ours], thesis=False).splitlines()[-1]
    assert last == "| mean of 2 | 0.800 | 0.400 |"


def test_different_protocols_are_refused(tmp_path):
    a = load_column("a=" + write(tmp_path / "a.json", {"2-0": 0.9}, hz=25.0))
    b = load_column("b=" + write(tmp_path / "b.json", {"2-0": 0.9}, hz=10.0))
    with pytest.raises(SystemExit, match="control_hz differ"):
        table([a, b], thesis=False)


def test_bad_column_names_the_problem(tmp_path):
    with pytest.raises(SystemExit, match="LABEL=PATH"):
        load_column("no-equals-sign")
    with pytest.raises(SystemExit, match="not a readable results.json"):
        load_column(f"x={tmp_path / 'missing.json'}")


def test_chosen_metrics_without_intervals_and_a_dash_for_what_a_run_did_not_record(tmp_path):
    rows = {"2-0": {"robot_collision_rate": 0.04, "time_to_goal": 12.5, "safety_acted_rate": 0.25}}
    (tmp_path / "f.json").write_text(json.dumps(rows))
    filtered = load_column(f"filter={tmp_path / 'f.json'}")
    raw = load_column("raw=" + write(tmp_path / "r.json", {"2-0": 0.9}))
    text = table(
        [raw, filtered],
        thesis=False,
        metrics=("robot_success", "collisions", "filter_acted"),
        intervals=False,
    ).splitlines()
    assert text[0] == (
        "| scene | raw: robot success | raw: collisions | raw: filter acted | filter: robot success | "
        "filter: collisions | filter: filter acted |"
    )
    assert text[2] == "| 2-0 | 0.900 | - | - | - | 0.040 | 0.250 |"


def test_unknown_metric_names_the_known_ones():
    with pytest.raises(SystemExit, match="unknown collision; known: robot_success"):
        metric_names("robot_success,collision")


def test_means_give_one_row_per_run_over_the_chosen_scenes(tmp_path):
    a = load_column("a=" + write(tmp_path / "a.json", {"2-0": 0.9, "2-2": 0.7, "circle:N=20,r=4": 0.1}))
    b = load_column("b=" + write(tmp_path / "b.json", {"2-0": 0.5, "2-2": 0.3, "circle:N=20,r=4": 0.1}))
    text = means_table(only_scenes([a, b], "2-0,2-2"), ("robot_success",))
    assert text.splitlines() == [
        "| mean of 2 scenes | robot success |",
        "|---|---|",
        "| a | 0.800 |",
        "| b | 0.400 |",
    ]
    with pytest.raises(SystemExit, match="--scenes: a has no 2-1, 2-3, 2-4, 5-0"):
        only_scenes([a, b], "all")
