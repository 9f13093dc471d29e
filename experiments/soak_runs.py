"""The fault soak's goal run: ``tools/soak_faults.py`` on many seeds, 5 minutes each, and the table.

Each seed writes ``OUT/seed-S.json``; a seed whose file exists is skipped, so a stopped batch goes
on where it was by running the same command again. ``--table`` only prints the markdown table of
the seeds done (for ``docs/what-happens-when.md``).

    .venv/bin/python experiments/soak_runs.py --seeds 0-19 --seconds 300 --kills 12 --out docs/soak
    .venv/bin/python experiments/soak_runs.py --out docs/soak --table
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("rollout", "shard", "learner", "driver")


def seeds(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def table(out: Path) -> str:
    rows = [
        "| seed | faults (rollout / shard / learner / driver) | survived | checkpoints consistent | "
        "tracebacks | Ray unhandled-error blocks | segments | budget reached | rows lost with shards |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    files = sorted(out.glob("seed-*.json"), key=lambda p: int(p.stem.split("-")[1]))
    totals = {"runs": 0, "passed": 0, "faults": 0, "survived": 0}
    for path in files:
        r = json.loads(path.read_text())
        kinds = " / ".join(str(sum(f["kind"] == k for f in r["faults"])) for k in KINDS)
        rows.append(
            f"| {path.stem.split('-')[1]} | {len(r['faults'])} ({kinds}) | {r['survived']} | "
            f"{r['consistent_checkpoints']} of {r['checkpoints']} | {r['tracebacks']} | "
            f"{r['unhandled_error_blocks']} | {r['segments']} | {'yes' if r['reached_budget'] else 'NO'} | "
            f"{r['checkpoint_audit'][-1]['replay_rows_lost'] if r['checkpoint_audit'] else 0} |"
        )
        totals["runs"] += 1
        totals["passed"] += bool(r["passed"])
        totals["faults"] += len(r["faults"])
        totals["survived"] += r["survived"]
    rows.append(
        f"\n{totals['passed']} of {totals['runs']} runs passed; {totals['survived']} of "
        f"{totals['faults']} faults survived."
    )
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=seeds, default=seeds("0-19"), help="A-B (inclusive)")
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--kills", type=int, default=12)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "soak")
    parser.add_argument("--table", action="store_true", help="only print the table of the seeds done")
    args = parser.parse_args()
    if not args.table:
        args.out.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:
            target = args.out / f"seed-{seed}.json"
            if target.exists():
                continue
            print(f"== soak seed {seed}", flush=True)
            subprocess.run(
                [
                    sys.executable,
                    str(ROOT / "tools" / "soak_faults.py"),
                    *("--seconds", str(args.seconds), "--kills", str(args.kills), "--seed", str(seed)),
                    *("--json", str(target)),
                ],
                check=False,
            )
    print(table(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
