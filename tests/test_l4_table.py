"""experiments/l4_table.py: the L4 screen's arms scored on success and collisions, per scene."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import l4_table  # noqa: E402


def point(success: float, collisions: float, transitions: int, per_scene: dict) -> dict:
    return {
        "wall_s": 0.0,
        "robot_success": success,
        "collision_rate": collisions,
        "robot_transitions": transitions,
        "per_scene": {s: v[0] for s, v in per_scene.items()},
        "per_scene_collision": {s: v[1] for s, v in per_scene.items()},
    }


def result(tag: str, seed: int, points: list[dict]) -> dict:
    return {"tag": tag, "seeds": [{"seed": seed, "points": points}]}


def write(folder: Path, name: str, data: dict) -> None:
    (folder / f"{name}-2700s.json").write_text(json.dumps(data))


def test_an_arm_is_scored_at_its_last_checkpoint_with_its_lowest_collisions(tmp_path):
    scenes = {"2-3": (0.9, 0.05), "2-4": (0.8, 0.10), "5-3": (0.7, 0.20)}
    early = point(0.80, 0.02, 100_000, scenes)  # fewer collisions early, less success
    last = point(0.85, 0.12, 700_000, scenes)
    write(tmp_path, "L4-a", result("a", 1, [early, last]))
    write(tmp_path, "L4-a-seed2", result("a-seed2", 2, [point(0.95, 0.04, 650_000, scenes)]))
    arms = l4_table.load_arms(tmp_path, {"arm A": ["L4-a", "L4-a-seed2", "L4-a-seed3"], "B": ["L4-b"]})
    assert list(arms) == ["arm A"]
    first, second = arms["arm A"]
    assert (first["success"], first["collisions"], first["best_collisions"]) == (0.85, 0.12, 0.02)
    assert first["trained_k"] == 700 and first["collisions_2-4"] == 0.10
    table = l4_table.markdown(arms)
    row = (
        "| arm A | 1,2 | 0.900 (0.850-0.950) | 0.080 (0.040-0.120) | - / - | 0.900 / 0.050 | 0.800 / 0.100 "
        "| 0.700 / 0.200 | 0.030 (0.020-0.040) | 675 (650-700) |"
    )  # neither seed trained to the 900 k sample budget
    assert row in table


def test_a_scene_the_arm_was_not_scored_on_shows_a_dash(tmp_path):
    write(tmp_path, "L4-a", result("a", 1, [point(0.9, 0.0, 0, {"2-3": (0.9, 0.0)})]))
    row = l4_table.load_arms(tmp_path, {"A": ["L4-a"]})["A"][0]
    assert math.isnan(row["success_5-3"])
    assert "| - / - |" in l4_table.markdown({"A": [row]})


def test_a_file_with_several_seeds_is_refused(tmp_path):
    data = result("a", 1, [point(0.9, 0.0, 0, {})])
    data["seeds"] *= 2
    write(tmp_path, "L4-a", data)
    with pytest.raises(ValueError, match="one seed per file"):
        l4_table.load_arms(tmp_path, {"A": ["L4-a"]})


def test_the_table_block_is_replaced_between_the_l4_markers():
    text = "x\n<!-- l4-table -->\nold\n<!-- /l4-table -->\ny"
    assert l4_table.l2_table.replace_block(text, "new", l4_table.MARKERS) == (
        "x\n<!-- l4-table -->\nnew\n<!-- /l4-table -->\ny"
    )


def test_a_curve_lists_every_checkpoint_of_one_seed():
    points = [point(0.5, 0.1, 0, {}), point(0.75, 0.05, 1000, {})]
    points[1]["wall_s"] = 450.4
    for p, t in zip(points, (21.13, 18.47), strict=True):
        p["time_to_goal"] = t
    table = l4_table.curve(result("a", 1, points)).splitlines()
    assert table[0] == "| checkpoint (s from the start) | 0 | 450 |"
    assert table[2:] == [
        "| robot success | 0.500 | 0.750 |",
        "| collisions per robot | 0.100 | 0.050 |",
        "| mean time to goal, s | 21.1 | 18.5 |",
    ]


def test_the_plot_draws_every_arm_with_a_result_and_replaces_the_file_whole(tmp_path):
    write(tmp_path, "L4-a", result("a", 1, [point(0.5, 0.1, 0, {}), point(0.8, 0.05, 10, {})]))
    write(tmp_path, "L4-s", result("s", 0, [point(0.9, 0.1, 0, {})]))  # one point: a level
    out = tmp_path / "screen.png"
    arms = l4_table.load_arms(tmp_path, {"A": ["L4-a"], "shipped": ["L4-s"], "none yet": ["L4-x"]})
    drawn = l4_table.plot(arms, out)
    assert drawn == ["A", "shipped"]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [f.name for f in tmp_path.iterdir() if "tmp" in f.name] == []


def test_curve_names_a_missing_result_file(tmp_path, capsys):
    with pytest.raises(SystemExit, match="no result file .*L4-nope-2700s.json"):
        l4_table.main(["--results", str(tmp_path), "--curve", "L4-nope"])


def test_the_sample_budget_column_interpolates_between_the_checkpoints_around_it(tmp_path):
    points = [point(0.5, 0.2, 0, {}), point(0.7, 0.1, 600_000, {}), point(0.9, 0.3, 1_200_000, {})]
    assert l4_table.at_transitions(points, "robot_success", 900_000) == pytest.approx(0.8)
    assert l4_table.at_transitions(points, "collision_rate", 900_000) == pytest.approx(0.2)
    assert l4_table.at_transitions(points, "robot_success", 600_000) == pytest.approx(0.7)
    assert math.isnan(l4_table.at_transitions(points, "robot_success", 1_300_000))
    write(tmp_path, "L4-a", result("a", 1, points))
    table = l4_table.markdown(l4_table.load_arms(tmp_path, {"A": ["L4-a"]}))
    assert "| A | 1 | 0.900 | 0.300 | 0.800 / 0.200 |" in table
    write(tmp_path, "L4-a-seed2", result("a", 2, points[:2]))  # stopped short of the budget
    table = l4_table.markdown(l4_table.load_arms(tmp_path, {"A": ["L4-a", "L4-a-seed2"]}))
    assert "| 0.800 (1 of 2 seeds) / 0.200 (1 of 2 seeds) |" in table


def test_every_arm_the_queue_runs_has_a_row_in_the_table():
    """An arm in experiments/l4_screen.sh that l4_table.ARMS lacks would run for an hour and never
    reach the table (docs/research/contact-trade.md)."""
    import re

    queue = (Path(__file__).resolve().parents[1] / "experiments" / "l4_screen.sh").read_text()
    queued = {re.sub(r"-seed(\d+|\$\w+)$", "", tag) for tag in re.findall(r"^\s*arm (\S+)", queue, re.M)}
    tabled = {name.removeprefix("L4-") for names in l4_table.ARMS.values() for name in names}
    assert queued and "margin" in queued
    assert queued <= tabled, sorted(queued - tabled)


def _three_seeds(folder: Path, tag: str, collisions: list[float], success: float) -> list[str]:
    names = []
    for seed, c in enumerate(collisions, start=1):
        name = f"L4-{tag}" if seed == 1 else f"L4-{tag}-seed{seed}"
        points = [point(0.5, 0.2, 0, {}), point(success, c, 500_000, {}), point(success, c, 1_000_000, {})]
        write(folder, name, result(tag, seed, points))
        names.append(name)
    return names


def test_the_rule_picks_d_only_when_both_collision_medians_are_lower_and_success_holds(tmp_path):
    d, recipe = l4_table.RULE_ARMS
    arms = {d: _three_seeds(tmp_path, "d", [0.05, 0.09, 0.06], 0.80)}
    arms[recipe] = _three_seeds(tmp_path, "r", [0.08, 0.12, 0.10], 0.82)
    text, winner = l4_table.rule(l4_table.load_arms(tmp_path, arms))
    assert winner == d, text
    assert "| collisions at 900 k | 0.060 (0.050-0.090) | 0.100 (0.080-0.120) |" in text
    assert "overlap on: collisions at 900 k, collisions, mean past 400 k" in text  # 0.09 > 0.08
    # (d)'s success more than 0.03 below the recipe's median: the recipe, though (d) collides less
    arms[recipe] = _three_seeds(tmp_path, "r2", [0.08, 0.12, 0.10], 0.84)
    assert l4_table.rule(l4_table.load_arms(tmp_path, arms))[1] == recipe
    # not lower on the medians: the recipe
    arms[recipe] = _three_seeds(tmp_path, "r3", [0.06, 0.05, 0.20], 0.80)
    assert l4_table.rule(l4_table.load_arms(tmp_path, arms))[1] == recipe
    # two seeds of one arm: no decision yet
    arms[d] = arms[d][:2]
    text, winner = l4_table.rule(l4_table.load_arms(tmp_path, arms))
    assert winner is None and "Not decided" in text


def test_the_checkpoint_mean_counts_only_checkpoints_past_400k():
    points = [point(0.5, 0.9, 0, {}), point(0.5, 0.9, 400_000, {}), point(0.5, 0.1, 400_001, {})]
    points.append(point(0.5, 0.2, 900_000, {}))
    assert l4_table.mean_after(points, "collision_rate") == pytest.approx(0.15)
    assert math.isnan(l4_table.mean_after(points[:2], "collision_rate"))
