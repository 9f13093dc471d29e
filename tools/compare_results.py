"""Side-by-side table of ``rvop-dist eval`` results: the results tables of README.md and docs/results.md.

    python tools/compare_results.py \\
        "RVOp-SAC (models/rvop-sac-cpu)=eval_results/ship/results.json" \\
        "ORCA 0.1 m=docs/orca_baseline_tuned/results.json" \\
        "ORCA 0.03 m (original)=docs/orca_baseline/results.json" --thesis [--out docs/results.md]

Each ``LABEL=PATH`` is a ``results.json`` written by ``rvop-dist eval`` (one entry per scene).
Per scene, robot success and episode success with their 95 % intervals (``--metrics`` picks
others, e.g. ``--metrics robot_success,collisions,arrival,timeouts,time_to_goal``;
``--no-intervals`` keeps a wide table narrow); ``--thesis`` adds the original's published
success (docs/reference.md#published-results, 100 trials at 25 Hz, its own collision rule). A
last row gives the mean over the scenes every column has; ``--means`` prints only the means, one
row per run (``--scenes`` as in eval: ``all`` keeps the 15 evaluation scenes). Scenes a column
lacks, and metrics a run did not record (the filter's on a raw run), show "-". Runs whose
evaluation protocols differ are refused: a table compares like with like.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# Thesis Tables 5-4…5-6 (docs/reference.md#published-results): success per scene, 100 random
# trials each, 25 Hz.
THESIS_SUCCESS = {
    "2-0": 0.9821, "2-1": 0.99, "2-2": 1.0, "2-3": 0.9893, "2-4": 0.9914,
    "5-0": 0.9899, "5-1": 0.9893, "5-2": 0.9764, "5-3": 0.9979, "5-4": 0.9879,
    "6-0": 1.0, "6-1": 0.9915, "6-2": 0.9950, "6-3": 0.9995, "6-4": 0.9903,
}  # fmt: skip
# Short metric names (the table's headings) -> the key in results.json.
METRICS = {
    "robot_success": "robot_success_rate",
    "episode_success": "episode_success_rate",
    "arrival": "arrival_rate",
    "collisions": "robot_collision_rate",
    "timeouts": "timeout_rate",
    "time_to_goal": "time_to_goal",
    "min_separation": "min_separation",
    "filter_acted": "safety_acted_rate",
    "filter_change": "safety_mean_change",
}
HEADINGS = {"time_to_goal": "time to goal (s)", "filter_change": "filter change"}
PROTOCOL_KEYS = (
    "protocol", "control_hz", "episode_seconds", "physics", "reach_distance", "action_delay_steps"
)  # fmt: skip


def load_column(spec: str) -> tuple[str, dict[str, dict]]:
    label, sep, path = spec.partition("=")
    if not sep or not label or not path:
        raise SystemExit(f"{spec!r}: expected LABEL=PATH/results.json")
    file = Path(path)
    if file.is_dir():
        file = file / "results.json"
    try:
        results = json.loads(file.read_text())
    except (OSError, ValueError) as err:
        raise SystemExit(f"{file}: not a readable results.json ({err})") from None
    if not isinstance(results, dict) or not all(isinstance(v, dict) for v in results.values()):
        raise SystemExit(f"{file}: expected one entry per scene, as rvop-dist eval writes")
    return label, results


def protocol_of(row: dict, keys: list[str]) -> tuple:
    return tuple(json.dumps(row.get(key), sort_keys=True) for key in keys)


def metric_names(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in METRICS]
    if unknown or not names:
        raise SystemExit(
            f"--metrics: unknown {', '.join(unknown) or '(none given)'}; known: {', '.join(METRICS)}"
        )
    return names


def cell(row: dict | None, key: str, *, intervals: bool = True) -> str:
    if row is None or row.get(key) is None:
        return "-"
    lo, hi = row.get(f"{key}_lo"), row.get(f"{key}_hi")
    interval = f" [{lo:.2f}, {hi:.2f}]" if intervals and lo is not None and hi is not None else ""
    return f"{row[key]:.3f}{interval}"


def mean(results: dict[str, dict], scenes: list[str], key: str) -> str:
    values = [results[s].get(key) for s in scenes]
    return "-" if any(v is None for v in values) else f"{sum(values) / len(values):.3f}"


def check_same_protocol(columns: list[tuple[str, dict[str, dict]]]) -> None:
    rows = [row for _, results in columns for row in results.values()]
    shared = [key for key in PROTOCOL_KEYS if all(key in row for row in rows)]  # older runs store fewer
    protocols = {protocol_of(row, shared) for row in rows}
    if len(protocols) > 1:
        raise SystemExit(
            f"the results were evaluated under different protocols ({', '.join(shared)} differ); "
            "compare like with like"
        )


def common_scenes(columns: list[tuple[str, dict[str, dict]]]) -> list[str]:
    return sorted(set.intersection(*(set(results) for _, results in columns)))


def table(
    columns: list[tuple[str, dict[str, dict]]],
    *,
    thesis: bool,
    metrics: tuple[str, ...] = ("robot_success", "episode_success"),
    intervals: bool = True,
) -> str:
    check_same_protocol(columns)
    scenes = sorted({scene for _, results in columns for scene in results})
    head = ["scene"]
    for label, _ in columns:
        head += [f"{label}: {HEADINGS.get(name, name.replace('_', ' '))}" for name in metrics]
    if thesis:
        head.append("thesis: success")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scene in scenes:
        row = [scene]
        for _, results in columns:
            found = results.get(scene)
            row += [cell(found, METRICS[name], intervals=intervals) for name in metrics]
        if thesis:
            row.append(f"{THESIS_SUCCESS[scene]:.3f}" if scene in THESIS_SUCCESS else "-")
        lines.append("| " + " | ".join(row) + " |")
    common = common_scenes(columns)
    if len(common) > 1:
        row = [f"mean of {len(common)}"]
        for _, results in columns:
            row += [mean(results, common, METRICS[name]) for name in metrics]
        if thesis:
            known = [THESIS_SUCCESS[s] for s in common if s in THESIS_SUCCESS]
            row.append(f"{sum(known) / len(known):.3f}" if len(known) == len(common) else "-")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def means_table(columns: list[tuple[str, dict[str, dict]]], metrics: tuple[str, ...]) -> str:
    """One row per run: its mean of each metric over the scenes every run has (like with like)."""
    check_same_protocol(columns)
    common = common_scenes(columns)
    if not common:
        raise SystemExit("the runs share no scene: nothing to average")
    head = [f"mean of {len(common)} scenes"] + [HEADINGS.get(m, m.replace("_", " ")) for m in metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, results in columns:
        lines.append("| " + " | ".join([label] + [mean(results, common, METRICS[m]) for m in metrics]) + " |")
    return "\n".join(lines)


def only_scenes(columns: list[tuple[str, dict[str, dict]]], spec: str) -> list[tuple[str, dict[str, dict]]]:
    """Keep the scenes of ``spec``, read as ``rvop-dist eval --scenes`` reads it (``all``, groups,
    names, ``circle:N=20,r=4``); every run must have each of them."""
    from rvop_dist.scenes.registry import resolve_scenes

    try:
        wanted = resolve_scenes(spec)
    except ValueError as err:
        raise SystemExit(f"--scenes: {err}") from None
    for label, results in columns:
        missing = [s for s in wanted if s not in results]
        if missing:
            raise SystemExit(f"--scenes: {label} has no {', '.join(missing)}")
    return [(label, {s: results[s] for s in wanted}) for label, results in columns]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("columns", nargs="+", metavar="LABEL=PATH", help="results.json of one eval run")
    parser.add_argument(
        "--thesis",
        action="store_true",
        help="add the original's success (docs/reference.md#published-results)",
    )
    parser.add_argument(
        "--metrics",
        type=metric_names,
        default=["robot_success", "episode_success"],
        help=f"comma-separated, from: {', '.join(METRICS)} (default: robot_success,episode_success)",
    )
    parser.add_argument("--means", action="store_true", help="one row per run: its means over the scenes")
    parser.add_argument(
        "--scenes",
        default=None,
        help="only these scenes, as eval's --scenes (all: the 15 evaluation scenes; groups, names, "
        "circle:N=20,r=4)",
    )
    parser.add_argument("--no-intervals", action="store_true", help="leave out the 95 %% intervals")
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this markdown file")
    args = parser.parse_args(argv)
    columns = [load_column(spec) for spec in args.columns]
    if args.scenes is not None:
        columns = only_scenes(columns, args.scenes)
    if args.means:
        text = means_table(columns, tuple(args.metrics))
    else:
        text = table(
            columns, thesis=args.thesis, metrics=tuple(args.metrics), intervals=not args.no_intervals
        )
    print(text)
    if args.out is not None:
        from rvop_dist.io import atomic_write_text

        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
