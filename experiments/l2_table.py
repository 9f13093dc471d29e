"""The L2 lever screen (issue 26) as one table and one plot, from the per-seed result files.

Every arm and seed of the screen is one ``tools/bench_learning.py`` run whose result lies in
``docs/learning/L2-<tag>-1800s.json`` (copied there from ``runs/bench_learning/L2-<tag>/result.json``
when the run is reported). This groups them by arm and gives, per arm, the median and range over
its seeds of the time to 0.8 / 0.9 / 0.95, the final held-out success, updates/s and cores busy.

A seed that never reached a target counts as later than any that did ("never"), so the median of
723 s, 965 s and never is 965 s; it is "never" once half the seeds or more never got there.

    python experiments/l2_table.py                     # the markdown table
    python experiments/l2_table.py --png docs/learning/L2-screen.png
    python experiments/l2_table.py --page docs/research/learning-speed.md  # rewrite the table there
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "learning"
TARGETS = ("0.8", "0.9", "0.95")
BUDGET_S = 1800
# Robot transitions at which every run is compared (the slowest-paced run collected 497 k in 1,800 s)
SAMPLE_BUDGET = 400_000

# Arm name -> result files (names in RESULTS, without "-1800s.json"). The control is the recipe's
# three "shard in the learner" runs of 2026-12-15 (commit 10d0433).
ARMS: dict[str, list[str]] = {
    "control (recipe)": [
        "L2-recipe_utd025-seed1-inlearner",
        "L2-recipe_utd025-seed2",
        "L2-recipe_utd025-seed3",
    ],
    "policy delay 2": ["L2-delay2-seed1", "L2-delay2-seed2", "L2-delay2-seed3"],
    "policy delay 3": ["L2-delay3-seed1", "L2-delay3-seed2", "L2-delay3-seed3"],
    "LayerNorm critics": ["L2-layernorm-seed1", "L2-layernorm-seed2", "L2-layernorm-seed3"],
    "batch 128, 2x updates": ["L2-batch128x2-seed1", "L2-batch128x2-seed2", "L2-batch128x2-seed3"],
    "n-step 2": ["L2-nstep2-seed1", "L2-nstep2-seed2", "L2-nstep2-seed3"],
    "CrossQ-128": ["L2-crossq-seed1", "L2-crossq-seed2", "L2-crossq-seed3"],
    # configs/recipe_cpu.yaml since 2026-12-17: delay 2 with the same-maths fast path
    "new recipe (delay 2 + fast path)": ["L2-recipe2-seed1", "L2-recipe2-seed2", "L2-recipe2-seed3"],
    # The batch screen of issue 46 (experiments/l2_screen.sh): 64 sampled rows per inserted row at
    # every batch, learning rates by the square-root rule, run seed by seed on the same days.
    "batch screen: control, same days": [f"L2-batch-control-seed{s}" for s in (1, 2, 3)],
    "batch screen: recipe, batch 256": [f"L2-batch256-seed{s}" for s in (1, 2, 3)],
    "batch screen: batch 1,024": [f"L2-batch1024-seed{s}" for s in (1, 2, 3)],
    "batch screen: batch 4,096": [f"L2-batch4096-seed{s}" for s in (1, 2, 3)],
}


def only_seed(result: dict) -> dict:
    """The one seed of a bench_learning result file (the screens keep one seed per file)."""
    if len(result["seeds"]) != 1:
        raise ValueError(f"{result['tag']}: expected one seed per file, found {len(result['seeds'])}")
    return result["seeds"][0]


def seed_row(result: dict) -> dict:
    """One seed's figures from a bench_learning result file holding that one seed."""
    seed = only_seed(result)
    last = seed["points"][-1]
    roles = seed["cpu"]["roles"]
    busy = seed["cpu"].get("machine_core_busy_percent") or []
    row = {
        "seed": seed["seed"],
        "final": last["robot_success"],
        "updates": last["updates"],
        "updates_per_s": last["updates"] / last["wall_s"],
        "cores_busy": statistics.fmean(busy) / 100.0 if busy else math.nan,
        "rollout_cpu": _utilisation(roles, "rollout"),
        "learner_cpu": _utilisation(roles, "learner"),
    }
    for target in TARGETS:
        hit = seed["time_to_target"].get(target)
        row[f"to_{target}"] = hit["wall_s"] if hit else math.inf
    # the machine's pace moves between sessions; robot transitions to a target do not depend on it
    hit = seed["time_to_target"].get("0.9")
    row["transitions_to_0.9"] = hit["robot_transitions"] / 1e3 if hit else math.inf
    # success at one sample budget every run reached, also independent of the machine's pace
    row["success_at_budget"] = success_at(seed["points"], SAMPLE_BUDGET)
    return row


def success_at(points: list[dict], transitions: int) -> float:
    """Held-out success of the last checkpoint at or before ``transitions`` robot transitions
    (NaN when the run's first checkpoint is already past it)."""
    before = [p for p in points if p["robot_transitions"] <= transitions]
    return before[-1]["robot_success"] if before else math.nan


def _utilisation(roles: dict, role: str) -> float:
    values = roles.get(role, {}).get("utilisation") or []
    return statistics.fmean(values) if values else math.nan


def load_arms(
    folder: Path = RESULTS,
    arms: dict[str, list[str]] = ARMS,
    *,
    budget_s: int = BUDGET_S,
    row: Callable[[dict], dict] | None = None,
) -> dict[str, list[dict]]:
    """Arm -> its seeds' rows (``row``, default ``seed_row``, of each file ``NAME-<budget_s>s.json``),
    for the result files that exist (an arm with none is left out). l4_table.py shares it."""
    row = row or seed_row
    out: dict[str, list[dict]] = {}
    for arm, names in arms.items():
        rows = [
            row(json.loads(path.read_text()))
            for name in names
            if (path := folder / f"{name}-{budget_s}s.json").is_file()
        ]
        if rows:
            out[arm] = sorted(rows, key=lambda r: r["seed"])
    return out


def median_range(values: list[float]) -> tuple[float, float, float]:
    """Median, min and max, with ``inf`` for "never" sorting after every reached time."""
    ordered = sorted(values)
    return statistics.median(ordered), ordered[0], ordered[-1]  # inf in the middle pair: never


def _time(value: float) -> str:
    return "never" if math.isinf(value) else f"{value:,.0f}"


def _cell(values: list[float], fmt=_time) -> str:
    mid, low, high = median_range(values)
    return fmt(mid) if len(values) == 1 or low == high else f"{fmt(mid)} ({fmt(low)}-{fmt(high)})"


def markdown(arms: dict[str, list[dict]]) -> str:
    head = (
        "| arm | seeds | final success | s to 0.8 | s to 0.9 | s to 0.95 | k transitions to 0.9 "
        f"| success at {SAMPLE_BUDGET // 1000} k transitions | updates/s | cores busy "
        "| rollout / learner CPU |\n|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for arm, rows in arms.items():
        col = {key: [r[key] for r in rows] for key in rows[0]}
        seeds = ",".join(str(s) for s in col["seed"])
        lines.append(
            f"| {arm} | {seeds} | {_cell(col['final'], lambda v: f'{v:.3f}')} | "
            + " | ".join(_cell(col[f"to_{t}"]) for t in TARGETS)
            + f" | {_cell(col['transitions_to_0.9'])}"
            + f" | {_cell(col['success_at_budget'], lambda v: f'{v:.3f}')}"
            + f" | {_cell(col['updates_per_s'], lambda v: f'{v:.0f}')}"
            + f" | {_cell(col['cores_busy'], lambda v: f'{v:.0%}')}"
            + f" | {statistics.median(col['rollout_cpu']):.2f}"
            + f" / {statistics.median(col['learner_cpu']):.2f} |"
        )
    lines.append(
        '\nMedian (range) over the seeds listed; "never": not within the 1,800 s budget, and it sorts '
        "after every time reached. Wall times and the final success depend on the machine's pace on "
        "the day (delay 2 logged 95-126 updates/s on three days); transitions to 0.9 and success at "
        f"{SAMPLE_BUDGET // 1000} k transitions do not. Made by `python experiments/l2_table.py`."
    )
    return "\n".join(lines)


MARKERS = ("<!-- l2-table -->\n", "\n<!-- /l2-table -->")


def replace_block(text: str, table: str, markers: tuple[str, str] = MARKERS) -> str:
    """``text`` with the part between the table markers replaced by ``table``."""
    start, end = markers
    if start not in text or end not in text:
        raise ValueError(f"no {start.strip()} ... {end.strip()} markers to replace")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}{table}{end}{tail}"


def write_into_page(page: Path, table: str, markers: tuple[str, str] = MARKERS) -> None:
    """Rewrite ``page``'s block between ``markers`` with ``table`` (temporary file, then rename)."""
    text = replace_block(page.read_text(), table, markers)
    tmp = page.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(page)
    print(f"table written into {page}")


def plot(arms: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TARGETS), figsize=(12, 0.5 * len(arms) + 1.6), sharey=True)
    names = list(arms)
    never_x = BUDGET_S * 1.08
    for ax, target in zip(axes, TARGETS, strict=True):
        for y, arm in enumerate(names):
            times = [r[f"to_{target}"] for r in arms[arm]]
            for i, t in enumerate(times):  # seeds a little apart, so equal times stay visible
                dy = 0.12 * (i - (len(times) - 1) / 2)
                if math.isinf(t):
                    ax.scatter([never_x], [y + dy], marker="x", color="C3", zorder=3)
                else:
                    ax.scatter([t], [y + dy], color="C0", zorder=3)
            mid = median_range(times)[0]
            ax.plot([min(mid, never_x)] * 2, [y - 0.3, y + 0.3], color="k", lw=2)
        control = median_range([r[f"to_{target}"] for r in arms.get(names[0], [])])[0]
        if not math.isinf(control):
            ax.axvline(control, color="grey", ls=":", lw=1)
        ax.set_xlim(0, never_x * 1.04)
        ax.set_title(f"wall s to held-out success {target}  (x: never)", fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_yticks(range(len(names)), names, fontsize=8)
    axes[0].invert_yaxis()
    fig.suptitle("L2 lever screen: each dot a seed, bar the median, dotted the control's median", fontsize=9)
    save_figure(fig, path)


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` (temporary file, then rename) and close it. l4_table.py shares it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", type=Path, default=RESULTS, help="folder of L2-<tag>-1800s.json files")
    p.add_argument("--png", type=Path, default=None, help="also write the plot here")
    p.add_argument("--page", type=Path, default=None, help="rewrite the table between its markers there")
    args = p.parse_args(argv)
    arms = load_arms(args.results)
    if not arms:
        raise SystemExit(f"no L2 screen results in {args.results} (expected L2-<tag>-{BUDGET_S}s.json)")
    table = markdown(arms)
    print(table)
    if args.page:
        write_into_page(args.page, table)
    if args.png:
        plot(arms, args.png)
        print(f"plot: {args.png}")


if __name__ == "__main__":
    main()
