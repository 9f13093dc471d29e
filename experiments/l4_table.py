"""The L4 objective screen (issue 28) as one table, from the per-arm result files.

Every arm of the screen is one ``experiments/ladders.py --ladder L4`` run (``experiments/l4_screen.sh``),
continuing the shared start point for 45 min on the gate crossings. Its result is copied from
``runs/bench_learning/L4-<tag>/result.json`` to ``docs/learning/L4-<tag>-2700s.json`` when it is
reported (a further seed: ``L4-<tag>-seed<S>-2700s.json``). Evaluation fails a robot on any contact,
so an arm is scored on both: held-out robot success and collisions per robot on 2-3, 2-4 and 5-3
(5-3 is not trained on), at the arm's last checkpoint; the median and range over its seeds.

The last checkpoint comes after 45 min of wall time, and how much an arm trains in 45 min depends on
the machine's pace that day (the recipe arm's learner ran 84 updates/s, the (b) arm's 141): so the
table also gives both figures at one sample budget, ``SAMPLE_BUDGET`` robot transitions from the
start, interpolated between the two checkpoints around it. That column compares objectives; the
last checkpoint's compares what 45 min bought.

    python experiments/l4_table.py                     # the markdown table
    python experiments/l4_table.py --page docs/research/contact-trade.md  # rewrite the table there
    python experiments/l4_table.py --png docs/learning/L4-screen.png  # every arm's curves in one plot
    python experiments/l4_table.py --curve L4-per_second  # one result file, checkpoint by checkpoint
    python experiments/l4_table.py --rule               # (d) against the recipe, by the rule fixed beforehand
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import l2_table
from l2_table import RESULTS, _cell

BUDGET_S = 2700
SAMPLE_BUDGET = 900_000  # robot transitions from the start: every arm so far trained at least 905 k
SCENES = ("2-3", "2-4", "5-3")


def three_seeds(tag: str) -> list[str]:
    """An arm's result files: seed 1 as ``L4-<tag>``, further seeds as ``L4-<tag>-seed<S>``."""
    return [f"L4-{tag}", f"L4-{tag}-seed2", f"L4-{tag}-seed3"]


# Arm name -> result files (names in RESULTS, without "-2700s.json"); tags as in experiments/l4_screen.sh
ARMS: dict[str, list[str]] = {
    "shipped model (no training)": ["L4-shipped"],
    "recipe (original objective)": three_seeds("recipe"),
    "(a) contact ends the robot": three_seeds("contact_ends"),
    "(a+c) contact ends, penalty 300": three_seeds("contact_ends_priced"),
    "(b) rate-invariant units": three_seeds("per_second"),
    "(b), discount per second too": three_seeds("per_second_gamma"),
    "(c) contact as one event": three_seeds("contact_event"),
    "(c) one event, penalty 300": three_seeds("contact_event300"),
    "(d) margin from step 0": three_seeds("margin"),
    # the control for the start's replay (rewarded under the original objective): refilled from empty
    "recipe, replay refilled": three_seeds("recipe_fresh"),
    "(a+c), replay refilled": three_seeds("contact_ends_priced_fresh"),
}
MARKERS = ("<!-- l4-table -->\n", "\n<!-- /l4-table -->")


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
        "points": seed["points"],  # for the plot
    }
    row["success_at_budget"] = at_transitions(seed["points"], "robot_success", SAMPLE_BUDGET)
    row["collisions_at_budget"] = at_transitions(seed["points"], "collision_rate", SAMPLE_BUDGET)
    for scene in SCENES:
        row[f"success_{scene}"] = last["per_scene"].get(scene, math.nan)
        row[f"collisions_{scene}"] = last["per_scene_collision"].get(scene, math.nan)
    return row


def at_transitions(points: list[dict], key: str, transitions: int) -> float:
    """``key`` at ``transitions`` robot transitions from the start, linear between the checkpoints
    either side (NaN if the arm did not train that far)."""
    for before, after in zip(points, points[1:], strict=False):
        a, b = before["robot_transitions"], after["robot_transitions"]
        if a <= transitions <= b:
            w = (transitions - a) / (b - a) if b > a else 1.0
            return before[key] + w * (after[key] - before[key])
    return math.nan


def load_arms(folder: Path = RESULTS, arms: dict[str, list[str]] = ARMS) -> dict[str, list[dict]]:
    """Arm -> its seeds' rows, for the result files that exist (an arm with none is left out)."""
    return l2_table.load_arms(folder, arms, budget_s=BUDGET_S, row=seed_row)


def _rate(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.3f}"


def _budget_cell(values: list[float]) -> str:
    """Median (range) over the seeds that trained to the sample budget; "-" if none did."""
    reached = [v for v in values if not math.isnan(v)]
    if not reached:
        return "-"
    short = "" if len(reached) == len(values) else f" ({len(reached)} of {len(values)} seeds)"
    return _cell(reached, _rate) + short


def markdown(arms: dict[str, list[dict]]) -> str:
    scenes = " | ".join(f"{s} success / coll." for s in SCENES)
    head = (
        f"| arm | seeds | robot success | collisions per robot | at {SAMPLE_BUDGET // 1000:,} k transitions: "
        f"success / coll. | {scenes} | lowest collisions of any checkpoint | k transitions trained |"
        "\n|---|---|---|---|---|" + "---|" * len(SCENES) + "---|---|"
    )
    lines = [head]
    for arm, rows in arms.items():
        col = {key: [r[key] for r in rows] for key in rows[0]}
        per_scene = " | ".join(
            f"{_cell(col[f'success_{s}'], _rate)} / {_cell(col[f'collisions_{s}'], _rate)}" for s in SCENES
        )
        lines.append(
            f"| {arm} | {','.join(str(s) for s in col['seed'])} | {_cell(col['success'], _rate)} | "
            f"{_cell(col['collisions'], _rate)} | {_budget_cell(col['success_at_budget'])} / "
            f"{_budget_cell(col['collisions_at_budget'])} | {per_scene} | "
            f"{_cell(col['best_collisions'], _rate)} | "
            f"{_cell(col['trained_k'], lambda v: f'{v:,.0f}')} |"
        )
    lines.append(
        "\nAt each arm's last checkpoint (45 min from the shared start point), and at one sample budget "
        '(interpolated between the checkpoints around it; "-": not trained that far); median (range) '
        "over the seeds listed; held-out layouts, 20 episodes per scene. "
        "Made by `python experiments/l4_table.py`."
    )
    return "\n".join(lines)


def curve(result: dict) -> str:
    """One seed's checkpoints as a markdown table: how an arm got where the screen's table shows it."""
    points = l2_table.only_seed(result)["points"]
    head = "| checkpoint (s from the start) | " + " | ".join(f"{p['wall_s']:,.0f}" for p in points) + " |"
    rows = [
        ("robot success", lambda p: f"{p['robot_success']:.3f}"),
        ("collisions per robot", lambda p: f"{p['collision_rate']:.3f}"),
        ("mean time to goal, s", lambda p: f"{p['time_to_goal']:.1f}"),
    ]
    lines = [head, "|---|" + "---|" * len(points)]
    lines += [f"| {name} | " + " | ".join(fmt(p) for p in points) + " |" for name, fmt in rows]
    return "\n".join(lines)


def plot(arms: dict[str, list[dict]], path: Path) -> list[str]:
    """Success and collisions per checkpoint against the transitions trained, for every arm of
    ``load_arms`` (each seed a line; an arm with one point, the shipped model, a dashed level),
    written atomically. Returns the arms drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    colour = {arm: f"C{i}" for i, arm in enumerate(ARMS)}  # an arm keeps its colour as arms are added
    for arm, rows in arms.items():
        for j, points in enumerate(r["points"] for r in rows):
            label = arm if j == 0 else None
            style = {"color": colour.get(arm, "k"), "lw": 1.8 if j == 0 else 0.9, "label": label}
            for ax, key in ((top, "robot_success"), (bottom, "collision_rate")):
                if len(points) == 1:
                    ax.axhline(points[0][key], ls="--", **style)
                else:
                    trained = [p["robot_transitions"] / 1e3 for p in points]
                    ax.plot(trained, [p[key] for p in points], marker="o", ms=3, **style)
    top.set_ylabel("held-out robot success")
    bottom.set_ylabel("collisions per robot")
    bottom.set_xlabel("k robot transitions trained from the shared start point (45 min each)")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.axvline(SAMPLE_BUDGET / 1e3, color="grey", ls=":", lw=1)  # the table's sample budget
    top.legend(fontsize=7, loc="best")
    fig.suptitle("L4 screen: 2-3, 2-4 and 5-3, 20 held-out episodes each per checkpoint", fontsize=9)
    l2_table.save_figure(fig, path)
    return list(arms)


# The rule that picks the retrain's objective (docs/research/contact-trade.md, section 3), written
# down before the seeds it decides on had finished: (d) against the recipe, three seeds each.
RULE_ARMS = ("(d) margin from step 0", "recipe (original objective)")
RULE_AFTER = 400_000  # the checkpoint mean counts checkpoints past this many transitions
RULE_SUCCESS_SLACK = 0.03  # (d)'s success at the budget may be this far below the recipe's median


def mean_after(points: list[dict], key: str, transitions: int = RULE_AFTER) -> float:
    """Mean of ``key`` over the checkpoints past ``transitions`` (NaN if there are none): it
    averages out the ±0.03 that one checkpoint swings by."""
    values = [p[key] for p in points if p["robot_transitions"] > transitions]
    return sum(values) / len(values) if values else math.nan


def rule(arms: dict[str, list[dict]]) -> tuple[str, str | None]:
    """The rule's figures per seed and their medians, as markdown, and the arm it picks (None
    while either arm lacks three seeds that reached the budget)."""
    candidate, control = RULE_ARMS
    at = f"{SAMPLE_BUDGET // 1000:,} k"
    names = (f"collisions at {at}", f"collisions, mean past {RULE_AFTER // 1000:,} k", f"success at {at}")
    figures = {}
    for arm in RULE_ARMS:
        rows = arms.get(arm, [])
        figures[arm] = {
            "seeds": [r["seed"] for r in rows],
            names[0]: [r["collisions_at_budget"] for r in rows],
            names[1]: [mean_after(r["points"], "collision_rate") for r in rows],
            names[2]: [r["success_at_budget"] for r in rows],
        }
    lines = ["| figure | " + " | ".join(f"{arm}, seeds {figures[arm]['seeds']}" for arm in RULE_ARMS) + " |"]
    lines.append("|---|---|---|")
    for name in names:
        lines.append(
            f"| {name} | " + " | ".join(_budget_cell(figures[arm][name]) for arm in RULE_ARMS) + " |"
        )

    def median(arm: str, name: str) -> float:
        return l2_table.median_range(figures[arm][name])[0]

    complete = all(
        len(figures[arm]["seeds"]) == 3 and not any(math.isnan(v) for n in names for v in figures[arm][n])
        for arm in RULE_ARMS
    )
    if not complete:
        return "\n".join(
            [*lines, "\nNot decided: the rule needs three seeds of each, trained to the budget."]
        ), None
    lower = all(median(candidate, n) < median(control, n) for n in names[:2])
    close = median(candidate, names[2]) >= median(control, names[2]) - RULE_SUCCESS_SLACK
    winner = candidate if lower and close else control
    overlap = [
        n
        for n in names[:2]
        if max(figures[candidate][n]) >= min(figures[control][n])
        and min(figures[candidate][n]) <= max(figures[control][n])
    ]
    verdict = (
        f"\nThe rule picks **{winner}**: (d)'s medians are {'lower' if lower else 'not lower'} on both "
        f"collision figures, and its success at {at} is {'no more' if close else 'more'} than "
        f"{RULE_SUCCESS_SLACK} below the recipe's median."
    )
    if overlap:
        verdict += f" The seed ranges overlap on: {', '.join(overlap)} (decided on the medians)."
    return "\n".join([*lines, verdict]), winner


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", type=Path, default=RESULTS, help="folder of L4-<tag>-2700s.json files")
    p.add_argument("--page", type=Path, default=None, help="rewrite the table between its markers there")
    p.add_argument("--png", type=Path, default=None, help="also plot every arm's checkpoints here")
    p.add_argument("--curve", metavar="NAME", help="print one result file's checkpoints (NAME: L4-<tag>)")
    p.add_argument("--rule", action="store_true", help="apply the retrain's rule: (d) against the recipe")
    args = p.parse_args(argv)
    if args.rule:
        print(rule(load_arms(args.results))[0])
        return
    if args.curve:
        file = args.results / f"{args.curve}-{BUDGET_S}s.json"
        if not file.is_file():
            raise SystemExit(f"--curve: no result file {file}")
        print(curve(json.loads(file.read_text())))
        return
    arms = load_arms(args.results)
    if not arms:
        raise SystemExit(f"no L4 screen results in {args.results} (expected L4-<tag>-{BUDGET_S}s.json)")
    table = markdown(arms)
    print(table)
    if args.page:
        l2_table.write_into_page(args.page, table, MARKERS)
    if args.png:
        plot(arms, args.png)
        print(f"plot: {args.png}")


if __name__ == "__main__":
    main()
