"""experiments/l2_table.py: the L2 screen's per-arm medians and ranges, with "never" sorted last."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import l2_table  # noqa: E402


def result(tag: str, seed: int, hits: dict, final: float = 0.9, updates: int = 1800) -> dict:
    point = {"wall_s": 1800.0, "robot_success": final, "updates": updates, "robot_transitions": 900_000}
    return {
        "tag": tag,
        "seeds": [
            {
                "seed": seed,
                "points": [
                    {"wall_s": 120.0, "robot_success": 0.1, "updates": 10, "robot_transitions": 100_000},
                    point,
                ],
                "time_to_target": {
                    t: ({"wall_s": v, "robot_transitions": 1000 * v} if v is not None else None)
                    for t, v in hits.items()
                },
                "cpu": {
                    "roles": {"rollout": {"utilisation": [0.5]}, "learner": {"utilisation": [0.9]}},
                    "machine_core_busy_percent": [70.0, 90.0],
                },
            }
        ],
    }


def write(folder: Path, name: str, data: dict) -> None:
    (folder / f"{name}-1800s.json").write_text(json.dumps(data))


def test_median_and_range_count_never_as_later_than_any_time():
    assert l2_table.median_range([965.0, math.inf, 723.0]) == (965.0, 723.0, math.inf)
    assert l2_table.median_range([723.0, 965.0]) == (844.0, 723.0, 965.0)
    mid, _, _ = l2_table.median_range([723.0, math.inf])  # half never: the median is never
    assert math.isinf(mid)


def test_arms_group_their_seeds_and_missing_files_are_left_out(tmp_path):
    write(tmp_path, "a-seed2", result("a-seed2", 2, {"0.8": 400, "0.9": None, "0.95": None}, updates=3600))
    write(tmp_path, "a-seed1", result("a-seed1", 1, {"0.8": 200, "0.9": 900, "0.95": None}))
    arms = l2_table.load_arms(tmp_path, {"arm A": ["a-seed1", "a-seed2", "a-seed3"], "arm B": ["b-seed1"]})
    assert list(arms) == ["arm A"]
    rows = arms["arm A"]
    assert [r["seed"] for r in rows] == [1, 2]
    assert rows[0]["to_0.9"] == 900 and math.isinf(rows[1]["to_0.9"])
    assert rows[1]["updates_per_s"] == pytest.approx(2.0) and rows[0]["cores_busy"] == pytest.approx(0.8)
    table = l2_table.markdown(arms)
    row = "| arm A | 1,2 | 0.900 | 300 (200-400) | never (900-never) | never | never (900-never) "
    assert row + "| 0.100 | 2 (1-2) | 80% |" in table  # at 400 k transitions: the 100 k checkpoint


def test_success_at_a_sample_budget_is_the_last_checkpoint_before_it():
    points = [{"robot_transitions": k * 100_000, "robot_success": k / 10} for k in (1, 2, 5)]
    assert l2_table.success_at(points, 400_000) == 0.2
    assert l2_table.success_at(points, 500_000) == 0.5  # at the budget counts
    assert math.isnan(l2_table.success_at(points, 50_000))


def test_a_file_with_several_seeds_is_refused(tmp_path):
    data = result("x", 1, {"0.8": 1, "0.9": 2, "0.95": 3})
    data["seeds"] *= 2
    write(tmp_path, "x-seed1", data)
    with pytest.raises(ValueError, match="expected one seed per file"):
        l2_table.load_arms(tmp_path, {"x": ["x-seed1"]})


def test_the_plot_is_written(tmp_path):
    write(tmp_path, "L2-delay2-seed1", result("delay2-seed1", 1, {"0.8": 200, "0.9": None, "0.95": None}))
    l2_table.main(["--results", str(tmp_path), "--png", str(tmp_path / "screen.png")])
    assert (tmp_path / "screen.png").stat().st_size > 1000


def test_the_research_note_table_is_the_one_the_results_give():
    note = Path(__file__).resolve().parents[1] / "docs" / "research" / "learning-speed.md"
    text = note.read_text()
    table = l2_table.markdown(l2_table.load_arms())
    assert l2_table.replace_block(text, table) == text, (
        "the note's L2 table is stale: python experiments/l2_table.py --page docs/research/learning-speed.md"
    )


def test_replace_block_needs_the_markers():
    with pytest.raises(ValueError, match="markers"):
        l2_table.replace_block("no table here", "| x |")
    text = "a\n<!-- l2-table -->\nold\n<!-- /l2-table -->\nb"
    assert l2_table.replace_block(text, "new") == "a\n<!-- l2-table -->\nnew\n<!-- /l2-table -->\nb"
