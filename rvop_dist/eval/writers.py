"""The result files of ``eval`` and what it prints: the Parquet tables, the Markdown table and
the resolved config (``write_outputs``), the JSON object on stdout or beside the files (``emit``),
and the Markdown table itself (``markdown_table``)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rvop_dist.config import dump_config
from rvop_dist.io import atomic_write, atomic_write_text

MARKDOWN_COLUMNS: tuple[tuple[str, str], ...] = (
    ("robot_success_rate", "robot success [95 %]"),
    ("episode_success_rate", "episode success [95 %]"),
    ("arrival_rate", "arrival"),
    ("robot_collision_rate", "robot coll."),
    ("episode_collision_rate", "episode coll."),
    ("avg_speed", "speed (m/s)"),
    ("avg_speed_norm", "speed / v_max"),
    ("extra_distance", "extra dist."),
    ("time_to_goal", "time to goal (s)"),
    ("min_separation", "min sep. (m)"),
)


def write_outputs(
    out: Path, stem: str, rows: list[dict], episodes: list[dict], cfg: Any, header: str, footer: str = ""
) -> None:
    """``OUT/STEM.parquet`` (scene rows), the episode rows, ``OUT/STEM.md`` (``header``, the table,
    ``footer``) and the resolved ``config.yaml``, each written atomically."""
    import pyarrow as pa  # here, not at the top: every rvop-dist command imports this module
    import pyarrow.parquet as pq

    def table(items: list[dict]) -> Any:
        # Columns are the union over rows (rows resumed from an older partial.jsonl may lack some).
        names = list(dict.fromkeys(k for item in items for k in item))
        return pa.table({name: [item.get(name) for item in items] for name in names})

    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / f"{stem}.parquet", lambda tmp: pq.write_table(table(rows), tmp))
    episodes_name = "episodes.parquet" if stem == "results" else f"{stem}-episodes.parquet"
    atomic_write(out / episodes_name, lambda tmp: pq.write_table(table(episodes), tmp))
    first = ("sweep_value", f"swept {rows[0]['sweep_key']}") if "sweep_key" in rows[0] else None
    footer = f"\n{footer}\n" if footer else ""
    atomic_write_text(out / f"{stem}.md", header + "\n\n" + markdown_table(rows, first=first) + "\n" + footer)
    dump_config(cfg, out / "config.yaml")


def emit(args: argparse.Namespace, table: str, payload: dict, json_path: Path) -> None:
    """``payload`` as JSON to ``json_path``; the table on stdout, or with ``--json`` the JSON on
    stdout and the table on stderr (stdout then holds exactly one JSON document)."""
    text = json.dumps(payload, indent=None if args.json else 2, allow_nan=False)
    atomic_write_text(json_path, text + "\n")
    if args.json:
        print(table, file=sys.stderr)
        print(text)
    else:
        print(table)
        print(f"\nresults in {Path(args.out).resolve()}")


def _clean(value: Any) -> Any:  # JSON has no NaN or inf (json.dumps(allow_nan=False) would fail)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_row(row: dict[str, Any]) -> dict[str, Any]:
    """A scene row for the JSON object: keyed by its scene elsewhere, NaN and inf as null."""
    return {k: _clean(v) for k, v in row.items() if k != "scene"}


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def markdown_table(rows: Sequence[dict[str, Any]], *, first: tuple[str, str] | None = None) -> str:
    """One Markdown row per scene row; rates with their 95 % interval."""
    head = (
        ["scene"]
        + ([first[1]] if first else [])
        + ["robots", "episodes"]
        + [title for _, title in MARKDOWN_COLUMNS]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["scene"])] + ([_fmt(r[first[0]], 4).rstrip("0").rstrip(".")] if first else [])
        cells += [str(int(r["num_robots"] // max(r["num_episodes"], 1))), str(int(r["num_episodes"]))]
        for key, _ in MARKDOWN_COLUMNS:
            cell = _fmt(r.get(key))
            if f"{key}_lo" in r and key.endswith("rate"):
                cell += f" [{_fmt(r[f'{key}_lo'], 2)}, {_fmt(r[f'{key}_hi'], 2)}]"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
