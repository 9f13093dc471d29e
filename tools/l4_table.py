"""The L4 objective screen (issue 28) as one table, from the per-arm result files.

Every arm of the screen is one ``tools/bench_learning.py --ladder L4`` run (``tools/l4_screen.sh``),
continuing the shared start point for 45 min on the gate crossings. Its result is copied from
``runs/bench_learning/L4-<tag>/result.json`` to ``docs/learning/L4-<tag>-2700s.json`` when it is
reported (a further seed: ``L4-<tag>-seed<S>-2700s.json``). Evaluation fails a robot on any contact,
so an arm is scored on both: held-out robot success and collisions per robot on 2-3, 2-4 and 5-3
(5-3 is not trained on), at the arm's last checkpoint; the median and range over its seeds.

    python tools/l4_table.py                     # the markdown table
    python tools/l4_table.py --readme README.md  # rewrite the table between the README's markers
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import l2_table
from l2_table import RESULTS, _cell

BUDGET_S = 2700
SCENES = ("2-3", "2-4", "5-3")


def three_seeds(tag: str) -> list[str]:
    """An arm's result files: seed 1 as ``L4-<tag>``, further seeds as ``L4-<tag>-seed<S>``."""
    return [f"L4-{tag}", f"L4-{tag}-seed2", f"L4-{tag}-seed3"]


# Arm name -> result files (names in RESULTS, without "-2700s.json"); tags as in tools/l4_screen.sh
ARMS: dict[str, list[str]] = {
    "shipped model (no training)": ["L4-shipped"],
    "recipe (original objective)": three_seeds("recipe"),
    "(a) contact ends the robot": three_seeds("contact_ends"),
    "(a+c) contact ends, penalty 300": three_seeds("contact_ends_priced"),
    "(b) rate-invariant units": three_seeds("per_second"),
    "(c) contact as one event": three_seeds("contact_event"),
    "(c) one event, penalty 300": three_seeds("contact_event300"),
    "(d) margin from step 0": three_seeds("margin"),
}
README_MARKERS = ("<!-- l4-table -->\n", "\n<!-- /l4-table -->")


def seed_row(result: dict) -> dict:
    """One seed's figures at its last checkpoint, from a result file holding that one seed."""
    seed = l2_table.only_seed(result)
    last = seed["points"][-1]
    row = {
        "seed": seed["seed"],
        "success": last["robot_success"],
        "collisions": last["collision_rate"],
        # the lowest collision rate any checkpoint had: what the arm could reach if one picked its
        # checkpoint on collisions
        "best_collisions": min(p["collision_rate"] for p in seed["points"]),
        "trained_k": last["robot_transitions"] / 1e3,  # from the start point (0: no training)
    }
    for scene in SCENES:
        row[f"success_{scene}"] = last["per_scene"].get(scene, math.nan)
        row[f"collisions_{scene}"] = last["per_scene_collision"].get(scene, math.nan)
    return row


def load_arms(folder: Path = RESULTS, arms: dict[str, list[str]] = ARMS) -> dict[str, list[dict]]:
    """Arm -> its seeds' rows, for the result files that exist (an arm with none is left out)."""
    return l2_table.load_arms(folder, arms, budget_s=BUDGET_S, row=seed_row)


def _rate(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.3f}"


def markdown(arms: dict[str, list[dict]]) -> str:
    scenes = " | ".join(f"{s} success / coll." for s in SCENES)
    head = (
        f"| arm | seeds | robot success | collisions per robot | {scenes} | lowest collisions of any "
        "checkpoint | k transitions trained |\n|---|---|---|---|" + "---|" * len(SCENES) + "---|---|"
    )
    lines = [head]
    for arm, rows in arms.items():
        col = {key: [r[key] for r in rows] for key in rows[0]}
        per_scene = " | ".join(
            f"{_cell(col[f'success_{s}'], _rate)} / {_cell(col[f'collisions_{s}'], _rate)}" for s in SCENES
        )
        lines.append(
            f"| {arm} | {','.join(str(s) for s in col['seed'])} | {_cell(col['success'], _rate)} | "
            f"{_cell(col['collisions'], _rate)} | {per_scene} | {_cell(col['best_collisions'], _rate)} | "
            f"{_cell(col['trained_k'], lambda v: f'{v:,.0f}')} |"
        )
    lines.append(
        "\nAt each arm's last checkpoint (45 min from the shared start point); median (range) over the "
        "seeds listed; held-out layouts, 20 episodes per scene. Made by `python tools/l4_table.py`."
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", type=Path, default=RESULTS, help="folder of L4-<tag>-2700s.json files")
    p.add_argument("--readme", type=Path, default=None, help="rewrite the table between its markers")
    args = p.parse_args(argv)
    arms = load_arms(args.results)
    if not arms:
        raise SystemExit(f"no L4 screen results in {args.results} (expected L4-<tag>-{BUDGET_S}s.json)")
    table = markdown(arms)
    print(table)
    if args.readme:
        l2_table.write_into_readme(args.readme, table, README_MARKERS)


if __name__ == "__main__":
    main()
