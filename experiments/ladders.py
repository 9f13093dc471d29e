"""The rungs of two finished screens, run with ``tools/bench_learning.py``'s protocol: L2, the lever
screen (curriculum phase 0, 4 robots), and L4, crossing traffic continued from a shared start point.
What they measured and where the results are: experiments/README.md.

    python experiments/ladders.py --ladder L2 --seeds 1 --set sac.critic_layer_norm=true
    python experiments/ladders.py --ladder L4 --make-start       # once: runs/l4_start/seed0, ~1.5 h
    python experiments/ladders.py --ladder L4 --tag recipe       # an arm: 45 min, then evaluation
    python experiments/ladders.py --ladder L4 --tag contact_ends --config configs/objective_contact_ends.yaml
    python experiments/ladders.py --ladder L4 --tag recipe-seed2 --first-seed 2 --seeds 1 --start-seed 1
    python experiments/ladders.py --ladder L4 --tag recipe_fresh --first-seed 1 --seeds 1 --fresh-replay

L4 (docs/research/contact-trade.md): every arm starts from one shared start point, a run of the
shipped recipe (``L4_START``: the ship configs at 10 Hz, as the shipped run began) trained by
``--make-start`` until the curriculum is past phase 1 (the success gate or the step count moves it
to 2-0...2-4) and ``--start-extra-s`` more, its final checkpoint with its replay snapshot kept
under ``--start-dir`` (runs/l4_start/seedS). An arm forks it (``run_dir.fork_run``: config,
counters, learner, workers and replay) and continues with ``launch --resume`` plus
configs/ladder_L4.yaml (crossing scenes only) and the arm's ``--config``/``--set``; seed S is the
start point seedS, or with ``--start-seed N`` start point N on random streams of its own drawn
from S (``fork_run(new_streams=S)``: repeats of an arm from one start, which measure the arm's own
spread and need no further start point). The start checkpoint is the first point of every arm's
curve, and wall times, transitions and updates count from it.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import bench_learning  # noqa: E402
from bench_learning import Fork, Ladder, launch_command  # noqa: E402

from rvop_dist.train.sinks import MetricRow, read_metric_rows  # noqa: E402

# L4's start point: today's shipped run as it began (models/rvop-sac-cpu/TRAINING.md, segments 1-2:
# the ship configs at the curriculum's 10 Hz and gate ratio 1/3, lr 5e-4) from step 0, with replay
# snapshots, no idle evaluation. ``--make-start`` stops it once the curriculum is past phase 1. The
# arms then switch to what the shipped run switched to later (25 Hz, each scene's own gate ratio,
# lr 2e-4: configs/ladder_L4.yaml). A 25 Hz start was tried first: 2.5x the steps per second of
# driving, still in phase 0 after 40 min of training, where the shipped run had passed it at 25 min.
L4_START_CONFIGS = (
    "configs/curriculum.yaml",
    "configs/train_cpu.yaml",
    "configs/recipe_cpu.yaml",
    "configs/ship_cpu.yaml",
)
L4_START_SETS = (
    "replay.snapshot=true",
    'train.idle_eval_scenes=""',
)
L4_START_PHASE = 2  # past phase 1: the curriculum has moved on to 2-0...2-4

LADDERS = {
    **bench_learning.LADDERS,
    "L2": Ladder(
        ("configs/curriculum.yaml", "configs/train_cpu.yaml", "configs/ladder_L2.yaml"),
        ("0-0", "0-1", "0-2", "0-3", "0-4"),
        seeds=3,
        budget_s=1800,
        checkpoint_s=120,
        episodes=10,
    ),
    # Crossing traffic (issue 28): 2-3 and 2-4 (and the 1-3/1-4 crossings) from the shared start;
    # held-out layouts of 2-3, 2-4 and of 5-3 (the crossing with a central cylinder, not trained on).
    "L4": Ladder(
        ("configs/ladder_L4.yaml",),
        ("2-3", "2-4", "5-3"),
        seeds=1,
        budget_s=2700,
        checkpoint_s=450,
        episodes=20,
    ),
}
FORKING = {"L4"}  # the rungs whose seeds continue a shared start point


def start_for(start_dir: Path | None, seed: int) -> Path:
    return (start_dir or ROOT / "runs" / "l4_start") / f"seed{seed}"


def read_phase(run_dir: Path) -> int:
    """The last ``curriculum/phase`` the run logged (-1: none yet)."""
    phases = [row.value for row in _metric_rows(run_dir) if row.name == "curriculum/phase"]
    return int(phases[-1]) if phases else -1


def training_past_phase(run_dir: Path, phase: int) -> tuple[float | None, float]:
    """(the training wall seconds at which the run first logged curriculum ``phase`` or later, or
    None; the last training wall seconds it logged). Both are the loop's clock
    (``time/wall_seconds``), which goes on over resumed segments, so a stop rule built on them
    holds across a resume."""
    wall, reached = 0.0, None
    for row in _metric_rows(run_dir):
        if row.name == "time/wall_seconds":
            wall = row.value
        elif row.name == "curriculum/phase" and reached is None and row.value >= phase:
            reached = wall
    return reached, wall


def _metric_rows(run_dir: Path) -> list[MetricRow]:
    """The run's metrics.csv rows (none before the run wrote it)."""
    path = run_dir / "metrics.csv"
    return list(read_metric_rows(path)) if path.is_file() else []


def make_start(
    seed: int,
    start_dir: Path | None,
    extra_configs: list[str],
    extra_sets: list[str],
    budget_s: float,
    extra_s: float,
) -> dict:
    """Train L4's start point: the shipped recipe until the curriculum is past phase 1, then
    ``extra_s`` more training seconds (or ``budget_s`` in all); its final checkpoint keeps the
    replay snapshot. A start cut short (a stop, a crash) is resumed from its last checkpoint by
    running the same command again; a finished one (its record written) is left as it is."""
    from rvop_dist.train.checkpoint import latest_checkpoint

    run_dir = start_for(start_dir, seed)
    record_path = run_dir.parent / f"seed{seed}-start.json"
    if record_path.is_file():
        print(f"start seed {seed}: made before ({record_path}), kept", flush=True)
        return json.loads(record_path.read_text())
    resume = latest_checkpoint(run_dir) if run_dir.exists() else None
    if run_dir.exists() and resume is None:
        raise SystemExit(f"--make-start: {run_dir} exists with no checkpoint to resume; delete it")
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    log_path = run_dir.parent / f"seed{seed}-launch.log"
    if resume is not None:
        done_s = json.loads((resume / "counters.json").read_text())["counters"]["wall_seconds"]
        budget_s = max(0.0, budget_s - done_s)
        print(f"start seed {seed}: resuming {resume.name} at {done_s:.0f} s of training", flush=True)
        log_path = log_path.with_name(f"seed{seed}-launch-resumed-at-{done_s:.0f}s.log")
        cmd = launch_command([], [], resume=run_dir)  # the run folder holds its config and settings

        def started() -> bool:
            return log_path.is_file() and "resumed from" in log_path.read_text()
    else:
        sets = [
            *L4_START_SETS,
            f"run.seed={seed}",
            f"run.run_dir={run_dir}",
            "run.progress=false",
            "run.checkpoint_minutes=20",  # each checkpoint writes the replay snapshot: seldom
            *extra_sets,
        ]
        cmd = launch_command([*L4_START_CONFIGS, *extra_configs], sets)

        def started() -> bool:
            return (run_dir / "metrics.csv").is_file()

    announced: list[bool] = []

    def enough() -> bool:
        reached_at, wall = training_past_phase(run_dir, L4_START_PHASE)
        if reached_at is not None and not announced:
            announced.append(True)
            print(
                f"start seed {seed}: curriculum phase {L4_START_PHASE} reached at {reached_at:.0f} s",
                flush=True,
            )
        return reached_at is not None and wall - reached_at >= extra_s

    total_budget_s = budget_s + (done_s if resume is not None else 0.0)
    proc, monitor, wall = bench_learning.supervise(
        cmd, run_dir, None, log_path, budget_s, started=started, enough=enough
    )
    _, trained_s = training_past_phase(run_dir, L4_START_PHASE)
    if not (enough() or trained_s >= total_budget_s):  # a stop or a crash cut it short: no record
        print(
            f"start seed {seed}: cut short at {trained_s:.0f} s of training (return code "
            f"{proc.returncode}); run the same command again to resume it",
            flush=True,
        )
        raise SystemExit(1)
    final = latest_checkpoint(run_dir)
    counters = json.loads((final / "counters.json").read_text())["counters"] if final else {}
    record = {
        "seed": seed,
        "run_dir": str(run_dir),
        "returncode": proc.returncode,
        "process_wall_s": wall,
        "resumed_from": resume.name if resume is not None else None,
        "command": cmd,
        "checkpoint": str(final),
        "curriculum_phase": read_phase(run_dir),
        "past_phase_1": read_phase(run_dir) >= L4_START_PHASE,
        "replay_snapshot": bool(final and list(final.glob("replay-*.arrow"))),
        "counters": counters,
        "cpu": monitor.summary(),
    }
    tmp = record_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(record_path)
    return record


def fork_start(
    start: Path, run_dir: Path, keep: Path, new_streams: int | None = None, replay: bool = True
) -> dict:
    """A new run folder from the start point (``run_dir.fork_run``, with ``new_streams`` and without
    the replay if asked), its checkpoint copied aside as the curve's first point; returns the
    start's counters (the origin of the arm's times)."""
    from rvop_dist.train.run_dir import fork_run

    if not (start / "config.yaml").is_file():
        raise SystemExit(f"no L4 start point at {start}: make it first with --ladder L4 --make-start")
    ckpt = fork_run(start, run_dir, new_streams=new_streams, replay=replay)
    (keep / ckpt.name).mkdir()
    for file in ("learner.pt", "counters.json"):
        shutil.copy2(ckpt / file, keep / ckpt.name / file)
    counters = json.loads((ckpt / "counters.json").read_text())["counters"]
    return {
        "path": str(start),
        "checkpoint": ckpt.name,
        "counters": counters,
        "new_streams": new_streams,
        "replay": replay,
    }


def main(argv: list[str] | None = None) -> int:
    p = bench_learning.build_parser(LADDERS, __doc__)
    p.add_argument("--make-start", action="store_true", help="L4: train the shared start point(s), then stop")
    p.add_argument("--start-dir", type=Path, default=None, help="L4 start points (default: runs/l4_start)")
    p.add_argument(
        "--start-extra-s", type=float, default=600, help="--make-start: training seconds past phase 1"
    )
    p.add_argument(
        "--start-seed",
        type=int,
        default=None,
        help="L4: every seed forks this start point, with random streams of its own (default: seed S "
        "forks start point S)",
    )
    p.add_argument(
        "--fresh-replay",
        action="store_true",
        help="L4: the arm forks the start without its replay and refills it under its own objective",
    )
    args = p.parse_args(argv)
    forks = args.ladder in FORKING
    if (args.start_seed is not None or args.fresh_replay or args.make_start) and not forks:
        p.error(f"--make-start/--start-seed/--fresh-replay: {args.ladder} has no start point (L4 has)")
    ladder = LADDERS[args.ladder]
    if args.make_start:
        for seed in range(args.first_seed, args.first_seed + (args.seeds or ladder.seeds)):
            made = make_start(
                seed, args.start_dir, args.config, args.sets, args.budget_s or 3 * 3600, args.start_extra_s
            )
            print(
                f"start seed {seed}: {made['checkpoint']} (phase {made['curriculum_phase']}, "
                f"replay snapshot {made['replay_snapshot']}, return code {made['returncode']})"
            )
        return 0

    def fork_for(seed: int) -> Fork:
        # seed S forks start point S, or (--start-seed N) start point N with streams of its own from S
        from_seed = seed if args.start_seed is None else args.start_seed
        new_streams = None if from_seed == seed else seed
        start = start_for(args.start_dir, from_seed)
        return lambda run_dir, keep: fork_start(
            start, run_dir, keep, new_streams=new_streams, replay=not args.fresh_replay
        )

    return bench_learning.run_ladder(args, ladder, fork_for if forks else None)


if __name__ == "__main__":
    sys.exit(main())
