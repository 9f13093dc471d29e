"""Time to target: train through ``rvop-dist launch`` (Ray, one rollout actor), then evaluate.

    python tools/bench_learning.py --ladder L1                      # 5 seeds of reach, ~30 min
    python tools/bench_learning.py --ladder L1 --train-only   # then, later:
    python tools/bench_learning.py --ladder L1 --eval-only
    python tools/bench_learning.py --ladder L1 --config configs/recipe_cpu.yaml --tag recipe
    python tools/bench_learning.py --ladder L2 --seeds 1 --set sac.critic_layer_norm=true
    python tools/bench_learning.py --ladder L3 --checkpoints runs/ship_cpu_kept/* --tag ship
    python tools/bench_learning.py --ladder L4 --make-start       # once: runs/l4_start/seed0, ~1.5 h
    python tools/bench_learning.py --ladder L4 --tag recipe       # an arm: 45 min, then evaluation
    python tools/bench_learning.py --ladder L4 --tag contact_ends --config configs/objective_contact_ends.yaml
    python tools/bench_learning.py --ladder L4 --tag recipe-seed2 --first-seed 2 --seeds 1 --start-seed 1
    python tools/bench_learning.py --ladder L4 --tag recipe_fresh --first-seed 1 --seeds 1 --fresh-replay

Protocol (issue 10), per seed:
1. ``python -m rvop_dist.cli launch --workers 1`` with the ladder's configs, a wall-clock budget
   (SIGINT when it is spent: the run writes its final checkpoint), a checkpoint every
   ``checkpoint_s`` and no replay snapshots. Training owns both cores: one Ray rollout actor, the
   learner actor and its replay shard (and the driver). While it runs, this process only copies
   each new checkpoint aside (KEEP=2 deletes older ones) and samples every process of the run's
   tree with psutil: its role (Ray actor class, driver, Ray services), CPU time and the core it
   last ran on.
2. After training, every copied checkpoint is evaluated like ``rvop-dist eval`` does: the
   deterministic actor (``CheckpointPolicy``), ``eval.episodes.evaluate`` on the ladder's scenes,
   episode seeds from ``EVAL_SEED`` (training draws its layouts from the run seed's own stream),
   the run's config with the scene's evaluation gate ratio. Evaluating after training keeps the
   training cores free of evaluation work, so wall times are training times.
3. Time to target = the first checkpoint whose robot success (reached, never collided) reaches
   0.5 / 0.8 / 0.9 / 0.95: its wall seconds (training loop time from the run's counters),
   robot transitions and updates.

L4 (issue 28, crossing traffic; docs/research-contact-trade.md): every arm starts from one shared
start point, a run of today's shipped recipe (``L4_START``: the ship configs at 10 Hz, as the
shipped run began) trained by ``--make-start`` until the curriculum is past phase 1 (the success
gate or the step count moves it to 2-0...2-4) and ``--start-extra-s`` more, its final checkpoint
with its replay snapshot kept under ``--start-dir`` (runs/l4_start/seedS). An arm forks it
(``run_dir.fork_run``: config, counters, learner, workers and replay) and continues with ``launch
--resume`` plus configs/ladder_L4.yaml (crossing scenes only) and the arm's ``--config``/``--set``;
seed S is the start point seedS, or with ``--start-seed N`` start point N on random streams of
its own drawn from S (``fork_run(new_streams=S)``: repeats of an arm from one start, which
measure the arm's own spread and need no further start point). The start checkpoint is the
first point of every arm's curve, and wall times, transitions and updates count from it. Each point
is scored on robot collisions (``collision_rate``, per scene) as well as robot success.

``--checkpoints PATH ...`` skips training and evaluates checkpoints of a longer run instead (each
PATH a checkpoint folder or a run folder; e.g. the copies kept of the shipped policy's training):
the same protocol, one curve, wall times from that run's counters. Each checkpoint's point goes
to OUT/points.jsonl as it is made; the same command again skips the checkpoints already there.

Writes OUT/result.json (per seed and median/min/max over seeds) and OUT/curves.png, and prints
the table. Wall times depend on the machine and on whatever else runs on it: the JSON records
the machine-wide per-core load next to the run's own utilisation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvop_dist.protocol import HELD_OUT_SEED  # noqa: E402

TARGETS = (0.5, 0.8, 0.9, 0.95)
EVAL_SEED = HELD_OUT_SEED  # the rollout workers' idle evaluation uses the same layouts
ROLES = {"RolloutActor": "rollout", "LearnerActor": "learner", "ReplayShardActor": "replay"}


@dataclass(frozen=True)
class Ladder:
    configs: tuple[str, ...]
    scenes: tuple[str, ...]
    seeds: int
    budget_s: float
    checkpoint_s: float
    episodes: int  # evaluation episodes per scene and checkpoint
    overrides: tuple[str, ...] = ()
    forks_start: bool = False  # every seed continues from a shared start point (L4, ``--make-start``)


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
    "L1": Ladder(
        ("configs/reach.yaml",),
        ("random:N=2,size=3",),
        seeds=5,
        budget_s=180,
        checkpoint_s=15,
        episodes=20,
        overrides=("train.total_env_steps=1000000",),
    ),
    "L2": Ladder(
        ("configs/curriculum.yaml", "configs/train_cpu.yaml", "configs/ladder_L2.yaml"),
        ("0-0", "0-1", "0-2", "0-3", "0-4"),
        seeds=3,
        budget_s=1800,
        checkpoint_s=120,
        episodes=10,
    ),
    "L3": Ladder(
        ("configs/curriculum.yaml", "configs/train_cpu.yaml", "configs/ladder_L3.yaml"),
        ("2-0", "2-1", "2-2", "2-3", "2-4"),
        seeds=1,
        budget_s=7200,
        checkpoint_s=600,
        episodes=20,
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
        forks_start=True,
    ),
}


@dataclass
class ProcessUsage:
    role: str
    pid: int
    cpu_s: float = 0.0
    first_seen: float = 0.0
    last_seen: float = 0.0
    cores: dict[int, int] = field(default_factory=dict)  # core -> samples


def role_of(proc: psutil.Process, root_pid: int) -> str:
    if proc.pid == root_pid:
        return "driver"
    try:
        cmd = " ".join(proc.cmdline())
    except (psutil.Error, OSError):
        return "ray-services"
    for name, role in ROLES.items():
        if f"ray::{name}" in cmd:
            return role
    return "ray-idle-worker" if "default_worker.py" in cmd else "ray-services"


class Monitor(threading.Thread):
    """Copies new checkpoints aside and samples the run's process tree once a second."""

    def __init__(self, pid: int, run_dir: Path, keep_dir: Path | None) -> None:
        super().__init__(daemon=True)
        self.root, self.run_dir, self.keep_dir = psutil.Process(pid), run_dir, keep_dir
        self.stop = threading.Event()
        self.usage: dict[int, ProcessUsage] = {}
        self.copied: list[str] = []
        self.core_busy: list[list[float]] = []  # machine-wide per-core percent, per sample
        psutil.cpu_percent(percpu=True)

    def run(self) -> None:
        while not self.stop.wait(1.0):
            self.sample()
        self.sample()

    def sample(self) -> None:
        self.copy_checkpoint()
        now = time.monotonic()
        try:
            procs = [self.root, *self.root.children(recursive=True)]
        except psutil.Error:
            return
        for proc in procs:
            try:
                with proc.oneshot():
                    times, core = proc.cpu_times(), proc.cpu_num()
                usage = self.usage.get(proc.pid)
                if usage is None:
                    usage = self.usage[proc.pid] = ProcessUsage(
                        role_of(proc, self.root.pid), proc.pid, first_seen=now
                    )
                if usage.role in ("ray-idle-worker", "ray-services"):  # a worker becomes an actor
                    usage.role = role_of(proc, self.root.pid)
                usage.cpu_s, usage.last_seen = times.user + times.system, now
                usage.cores[core] = usage.cores.get(core, 0) + 1
            except psutil.Error:
                continue
        self.core_busy.append(psutil.cpu_percent(percpu=True))

    def copy_checkpoint(self) -> None:
        if self.keep_dir is None:
            return
        marker = self.run_dir / "checkpoints" / "LATEST"
        try:
            name = marker.read_text().strip()
        except OSError:
            return
        if not name or name in self.copied:
            return
        source, target = self.run_dir / "checkpoints" / name, self.keep_dir / name
        try:
            target.mkdir(parents=True, exist_ok=True)
            for file in ("learner.pt", "counters.json"):
                shutil.copy2(source / file, target / file)
        except OSError:  # deleted under us (KEEP): the next one will do
            shutil.rmtree(target, ignore_errors=True)
            return
        self.copied.append(name)

    def summary(self) -> dict:
        by_role: dict[str, dict] = {}
        for u in self.usage.values():
            alive = max(u.last_seen - u.first_seen, 1e-9)
            entry = by_role.setdefault(u.role, {"processes": 0, "cpu_s": 0.0, "utilisation": [], "cores": {}})
            entry["processes"] += 1
            entry["cpu_s"] += u.cpu_s
            entry["utilisation"].append(round(u.cpu_s / alive, 3) if u.role in ROLES.values() else None)
            for core, n in u.cores.items():
                entry["cores"][str(core)] = entry["cores"].get(str(core), 0) + n
        for entry in by_role.values():
            entry["utilisation"] = [x for x in entry["utilisation"] if x is not None]
            entry["cpu_s"] = round(entry["cpu_s"], 1)
        busy = (
            [sum(c) / len(self.core_busy) for c in zip(*self.core_busy, strict=True)]
            if self.core_busy
            else []
        )
        return {"roles": by_role, "machine_core_busy_percent": [round(b, 1) for b in busy]}


def launch_command(configs: list[str], sets: list[str], resume: Path | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "rvop_dist.cli", "launch", "--workers", "1"]
    if resume is not None:
        cmd += ["--resume", str(resume)]
    for path in configs:
        cmd += ["--config", str(ROOT / path) if not Path(path).is_absolute() else path]
    for item in sets:
        cmd += ["--set", item]
    return cmd


def supervise(
    cmd: list[str],
    run_dir: Path,
    keep: Path | None,
    log_path: Path,
    budget_s: float,
    *,
    started: Callable[[], bool],
    enough: Callable[[], bool] | None = None,
    watch_pid: int | None = None,
) -> tuple[subprocess.Popen, Monitor, float]:
    """Run ``cmd``; once ``started()`` (the loop's clock runs), give it ``budget_s`` wall seconds (or
    stop it earlier once ``enough()``), then SIGTERM: like Ctrl-C, a final checkpoint, then exit.
    The monitor samples ``cmd``'s process tree, or ``watch_pid``'s when given."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    start = time.monotonic()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        monitor = Monitor(watch_pid or proc.pid, run_dir, keep)
        monitor.start()
        try:
            while not started() and proc.poll() is None:
                time.sleep(0.2)
            deadline = time.monotonic() + budget_s
            while proc.poll() is None and time.monotonic() < deadline and not (enough and enough()):
                time.sleep(1.0)
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=300)  # the final checkpoint may write a replay snapshot
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        finally:
            monitor.stop.set()
            monitor.join()
    return proc, monitor, round(time.monotonic() - start, 1)


def machine_pace(seconds: float = 10.0) -> dict:
    """How fast this machine runs the learner just now: SAC updates/s of one fixed update (2x128
    networks, batch 256, the default SAC settings, one thread, one random batch) in this process.

    Why: the same code and recipe logged 69 to 126 learner updates/s on different days here, so
    wall-clock times to target from different days mix the arm with the machine. Each seed records
    this pace just before it trains; a reader compares arms by it, or by transitions to target."""
    import torch
    from bench_learner import ACT_DIM, OBS_DIM, filled_replay  # the learner benchmark's random data

    from rvop_dist.config import SACConfig
    from rvop_dist.sac.learner import SACLearner

    rows = 256
    batch = filled_replay(rows).sample(rows)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = SACConfig(preset="custom", hidden_sizes=(128, 128), batch_size=rows)
        learner = SACLearner(cfg, obs_dim=OBS_DIM, act_dim=ACT_DIM, device="cpu", seed=0)
        for _ in range(10):  # allocator and Adam state
            learner.update(batch)
        updates, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds:
            learner.update(batch)
            updates += 1
    finally:
        torch.set_num_threads(threads)
    return {"updates_per_s": round(updates / elapsed, 1), "seconds": round(elapsed, 1)}


def train_seed(
    ladder: Ladder,
    seed: int,
    out: Path,
    extra_configs: list[str],
    extra_sets: list[str],
    budget_s: float,
    start_dir: Path | None = None,
    start_seed: int | None = None,
    fresh_replay: bool = False,
) -> dict:
    seed_dir = out / f"seed{seed}"
    run_dir, keep = seed_dir / "run", seed_dir / "checkpoints"
    shutil.rmtree(seed_dir, ignore_errors=True)
    keep.mkdir(parents=True)
    pace = machine_pace()
    print(f"seed {seed}: machine pace {pace['updates_per_s']} updates/s (1 thread, 2x128)", flush=True)
    sets = [*ladder.overrides]
    if not ladder.forks_start:  # a fork keeps its start's seed and streams, and --resume names the folder
        sets += [f"run.seed={seed}", f"run.run_dir={run_dir}"]
    sets += [
        "run.progress=false",
        f"run.checkpoint_minutes={ladder.checkpoint_s / 60}",
        "replay.snapshot=false",
        *extra_sets,
    ]
    configs = [*ladder.configs, *extra_configs]
    start: dict | None = None
    if ladder.forks_start:
        # seed S forks start point S, or (--start-seed N) start point N with streams of its own from S
        from_seed = seed if start_seed is None else start_seed
        new_streams = None if from_seed == seed else seed
        start = fork_start(
            start_for(start_dir, from_seed), run_dir, keep, new_streams=new_streams, replay=not fresh_replay
        )
        cmd = launch_command(configs, sets, resume=run_dir)
        log_path = seed_dir / "launch.log"
        # the driver logs "resumed from" as it restores the start, just before the loop's clock runs
        proc, monitor, wall = supervise(
            cmd, run_dir, keep, log_path, budget_s, started=lambda: "resumed from" in log_path.read_text()
        )
    else:
        cmd = launch_command(configs, sets)
        # metrics.csv opens once the actors are up, when the loop's clock (counters.wall_seconds)
        # starts: the budget counts training time, not Ray's start-up
        proc, monitor, wall = supervise(
            cmd,
            run_dir,
            keep,
            seed_dir / "launch.log",
            budget_s,
            started=lambda: (run_dir / "metrics.csv").is_file(),
        )
    shutil.copy2(run_dir / "config.yaml", seed_dir / "config.yaml")
    return {
        "seed": seed,
        "returncode": proc.returncode,
        "process_wall_s": wall,
        "command": cmd,
        "cpu": monitor.summary(),
        "machine_pace": pace,
        **({"start": start} if start is not None else {}),
    }


# --------------------------------------------------------------------------- L4's shared start point


def start_for(start_dir: Path | None, seed: int) -> Path:
    return (start_dir or ROOT / "runs" / "l4_start") / f"seed{seed}"


def read_phase(run_dir: Path) -> int:
    """The last ``curriculum/phase`` the run logged (-1: none yet)."""
    try:
        lines = (run_dir / "metrics.csv").read_text().splitlines()
    except OSError:
        return -1
    for line in reversed(lines):
        parts = line.split(",")
        if len(parts) == 4 and parts[2] == "curriculum/phase":
            return int(float(parts[3]))
    return -1


def training_past_phase(run_dir: Path, phase: int) -> tuple[float | None, float]:
    """(the training wall seconds at which the run first logged curriculum ``phase`` or later, or
    None; the last training wall seconds it logged). Both are the loop's clock
    (``time/wall_seconds``), which goes on over resumed segments, so a stop rule built on them
    holds across a resume."""
    try:
        lines = (run_dir / "metrics.csv").read_text().splitlines()
    except OSError:
        return None, 0.0
    wall, reached = 0.0, None
    for line in lines[1:]:
        parts = line.split(",")
        if len(parts) != 4:
            continue  # a line cut by a kill mid-write
        if parts[2] == "time/wall_seconds":
            wall = float(parts[3])
        elif parts[2] == "curriculum/phase" and reached is None and float(parts[3]) >= phase:
            reached = wall
    return reached, wall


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
    proc, monitor, wall = supervise(cmd, run_dir, None, log_path, budget_s, started=started, enough=enough)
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


def from_start(points: list[dict], start: dict | None) -> list[dict]:
    """Wall seconds, transitions and updates counted from the start point (L4), not the run's step 0."""
    if start is None:
        return points
    origin = start["counters"]
    return [
        {
            **p,
            "wall_s": round(p["wall_s"] - origin["wall_seconds"], 1) + 0.0,  # never -0.0
            "robot_transitions": p["robot_transitions"] - origin["robot_transitions"],
            "updates": p["updates"] - origin["updates"],
        }
        for p in points
    ]


def evaluate_seed(ladder: Ladder, seed_dir: Path, workers: int) -> list[dict]:
    return evaluate_checkpoints(ladder, sorted((seed_dir / "checkpoints").glob("ckpt-*")), workers)


def find_checkpoints(paths: list[Path]) -> list[Path]:
    """Checkpoint folders named by ``paths`` (a checkpoint, or a run folder's checkpoints), by updates."""
    found: dict[str, Path] = {}
    for path in paths:
        candidates = [path] if (path / "counters.json").is_file() else path.glob("checkpoints/ckpt-*")
        for ckpt in candidates:
            if (ckpt / "counters.json").is_file():
                found.setdefault(ckpt.name, ckpt)  # ckpt-UPDATES-ENVSTEPS, zero-padded: sorts in order
    if not found:
        raise SystemExit(f"--checkpoints: no checkpoint (a folder with counters.json) in {paths}")
    return [found[name] for name in sorted(found)]


def evaluate_checkpoints(
    ladder: Ladder, checkpoints: list[Path], workers: int, done_path: Path | None = None
) -> list[dict]:
    """One point per checkpoint. With ``done_path`` each point is appended there as it is made,
    and a checkpoint already there (same name, same scenes, episodes and seed) is not evaluated
    again, so a pass cut off by a stop goes on where it was (an L3 pass over a long run's
    checkpoints takes about an hour on 2 cores)."""
    from rvop_dist.eval.episodes import evaluate
    from rvop_dist.eval.policies import PolicySpec, eval_config

    protocol = {"scenes": list(ladder.scenes), "episodes": ladder.episodes, "seed": EVAL_SEED}
    done = _done_points(done_path, protocol) if done_path is not None else {}
    points = []
    for ckpt in checkpoints:
        if ckpt.name in done:
            points.append(done[ckpt.name])
            print(f"  {ckpt}: evaluated before ({done_path})", flush=True)
            continue
        spec = PolicySpec("checkpoint", path=str(ckpt))
        cfg = eval_config(spec, [], [])
        rows, _ = evaluate(
            cfg.env,
            spec,
            list(ladder.scenes),
            episodes=ladder.episodes,
            seed=EVAL_SEED,
            workers=workers,
            progress=False,
        )
        robots = sum(r["num_robots"] for r in rows)
        success = sum(r["robot_success_rate"] * r["num_robots"] for r in rows) / robots
        collisions = sum(r["robot_collision_rate"] * r["num_robots"] for r in rows) / robots
        counters = json.loads((ckpt / "counters.json").read_text())["counters"]
        points.append(
            {
                "checkpoint": ckpt.name,
                "wall_s": round(counters["wall_seconds"], 1),
                "robot_transitions": counters["robot_transitions"],
                "updates": counters["updates"],
                "env_steps": counters["env_steps"],
                "robot_success": round(success, 4),
                "collision_rate": round(collisions, 4),
                "time_to_goal": round(sum(r["time_to_goal"] for r in rows) / len(rows), 3),
                "per_scene": {r["scene"]: round(r["robot_success_rate"], 4) for r in rows},
                "per_scene_collision": {r["scene"]: round(r["robot_collision_rate"], 4) for r in rows},
            }
        )
        if done_path is not None:
            with done_path.open("a") as f:  # one whole line per point: a cut-off line is skipped
                f.write(json.dumps({"protocol": protocol, "point": points[-1]}) + "\n")
        print(
            f"  {ckpt}: robot success {success:.3f}, collisions {collisions:.3f} "
            f"at {counters['wall_seconds']:.0f} s",
            flush=True,
        )
    return points


def _done_points(path: Path, protocol: dict) -> dict[str, dict]:
    """The points of ``path`` made with ``protocol``, by checkpoint name; lines that do not parse
    (the last one of a pass killed mid-write) are skipped."""
    done: dict[str, dict] = {}
    if not path.is_file():
        return done
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            continue
        if entry.get("protocol") == protocol:
            done[entry["point"]["checkpoint"]] = entry["point"]
    return done


def checkpoints_result(ladder: Ladder, checkpoints: list[Path], workers: int, out: Path) -> dict:
    """The record of one seed for checkpoints of a run trained elsewhere (``--checkpoints``);
    ``out/points.jsonl`` keeps every checkpoint's point, so running it again resumes the pass."""
    from rvop_dist.eval.policies import PolicySpec, eval_config

    points = evaluate_checkpoints(ladder, checkpoints, workers, done_path=out / "points.jsonl")
    run_cfg = eval_config(PolicySpec("checkpoint", path=str(checkpoints[-1])), [], [])
    return {
        "seed": run_cfg.run.seed,
        "returncode": None,
        "process_wall_s": None,
        "command": ["checkpoints", *map(str, checkpoints)],
        "cpu": {"roles": {}},  # not measured here: the run trained elsewhere
        "points": points,
        "time_to_target": time_to_targets(points),
    }


def time_to_targets(points: list[dict]) -> dict:
    out = {}
    for target in TARGETS:
        hit = next((p for p in points if p["robot_success"] >= target), None)
        out[str(target)] = (
            None if hit is None else {k: hit[k] for k in ("wall_s", "robot_transitions", "updates")}
        )
    return out


def spread(values: list) -> dict | None:
    known = [v for v in values if v is not None]
    if not known:
        return None
    return {
        "median": statistics.median(known) if len(known) == len(values) else None,
        "min": min(known),
        "max": max(known),
        "reached": f"{len(known)}/{len(values)}",
    }


def summarise(seeds: list[dict]) -> dict:
    out = {
        "final_robot_success": spread(
            [s["points"][-1]["robot_success"] if s["points"] else None for s in seeds]
        ),
        "final_collision_rate": spread(
            [s["points"][-1].get("collision_rate") if s["points"] else None for s in seeds]
        ),
    }
    for target in map(str, TARGETS):
        for key in ("wall_s", "robot_transitions", "updates"):
            hits = [s["time_to_target"][target] for s in seeds]
            out[f"{key}_to_{target}"] = spread([h[key] if h else None for h in hits])
    for role in ("rollout", "learner", "replay"):
        util = [u for s in seeds for u in s["cpu"]["roles"].get(role, {}).get("utilisation", [])]
        out[f"cpu_utilisation_{role}"] = spread(util)
    return out


def print_table(name: str, seeds: list[dict], summary: dict) -> None:
    print(f"\n{name}: robot success of the deterministic policy on held-out seeds")
    head = (
        "seed  final  coll.  "
        + "  ".join(f"t>={t:<4}" for t in TARGETS)
        + "   transitions>=0.9  updates>=0.9  rollout/learner CPU"
    )
    print(head)
    for s in seeds:
        ttt = s["time_to_target"]
        cells = "  ".join(f"{ttt[str(t)]['wall_s']:7.0f}" if ttt[str(t)] else "      -" for t in TARGETS)
        hit = ttt["0.9"]
        roles = s["cpu"]["roles"]
        util = "/".join(
            f"{roles.get(r, {}).get('utilisation', [0])[0]:.2f}"
            if roles.get(r, {}).get("utilisation")
            else "-"
            for r in ("rollout", "learner")
        )
        final = s["points"][-1]["robot_success"] if s["points"] else float("nan")
        collided = s["points"][-1].get("collision_rate", float("nan")) if s["points"] else float("nan")
        print(
            f"{s['seed']:4d}  {final:5.2f}  {collided:5.3f}  {cells}   "
            f"{hit['robot_transitions'] if hit else '-':>16}  "
            f"{hit['updates'] if hit else '-':>12}  {util}"
        )
    f = summary["final_robot_success"]
    if f:
        print(f"final success median {f['median']}, range {f['min']}-{f['max']}")
    c = summary["final_collision_rate"]
    if c:
        print(f"final collision rate median {c['median']}, range {c['min']}-{c['max']}")
    for t in TARGETS:
        w = summary[f"wall_s_to_{t}"]
        print(
            f"  to {t}: "
            + (
                "never"
                if w is None
                else f"wall s median {w['median']} range {w['min']}-{w['max']} (reached {w['reached']})"
            )
        )


def plot(seeds: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for s in seeds:
        xs = [p["wall_s"] for p in s["points"]]
        ys = [p["robot_success"] for p in s["points"]]
        axes[0].plot(xs, ys, marker=".", label=f"seed {s['seed']}")
        axes[1].plot([p["robot_transitions"] for p in s["points"]], ys, marker=".")
    for ax, label in zip(axes, ("training wall time (s)", "robot transitions"), strict=True):
        ax.set_xlabel(label)
        ax.set_ylabel("robot success (held-out)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        for t in TARGETS:
            ax.axhline(t, color="grey", lw=0.5, ls=":")
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ladder", choices=sorted(LADDERS), required=True)
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the ladder's)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--budget-s", type=float, default=None, help="training wall seconds per seed")
    p.add_argument("--config", action="append", default=[], help="extra config on top of the ladder's")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--tag", default="default", help="names the output folder")
    p.add_argument("--out", type=Path, default=None, help="default: runs/bench_learning/LADDER-TAG")
    p.add_argument("--eval-workers", type=int, default=2)
    p.add_argument("--train-only", action="store_true", help="train the seeds, evaluate later (--eval-only)")
    p.add_argument("--eval-only", action="store_true", help="evaluate the checkpoints already in OUT")
    p.add_argument(
        "--checkpoints",
        type=Path,
        nargs="+",
        default=None,
        help="no training: evaluate these checkpoints (or run folders) of another run",
    )
    p.add_argument(
        "--episodes", type=int, default=None, help="evaluation episodes per scene (default: the ladder's)"
    )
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
    if (args.start_seed is not None or args.fresh_replay) and not LADDERS[args.ladder].forks_start:
        p.error(f"--start-seed/--fresh-replay: {args.ladder} has no start point (L4 has)")
    if args.checkpoints and (args.train_only or args.eval_only):
        p.error("--checkpoints evaluates another run's checkpoints: drop --train-only/--eval-only")

    ladder = LADDERS[args.ladder]
    if args.episodes is not None:
        ladder = dataclasses.replace(ladder, episodes=args.episodes)
    if args.make_start:
        if not ladder.forks_start:
            p.error(f"--make-start: {args.ladder} has no start point (L4 has)")
        for seed in range(args.first_seed, args.first_seed + (args.seeds or ladder.seeds)):
            made = make_start(
                seed, args.start_dir, args.config, args.sets, args.budget_s or 3 * 3600, args.start_extra_s
            )
            print(
                f"start seed {seed}: {made['checkpoint']} (phase {made['curriculum_phase']}, "
                f"replay snapshot {made['replay_snapshot']}, return code {made['returncode']})"
            )
        return 0
    out = args.out or ROOT / "runs" / "bench_learning" / f"{args.ladder}-{args.tag}"
    out.mkdir(parents=True, exist_ok=True)
    budget = args.budget_s or ladder.budget_s
    seeds = range(args.first_seed, args.first_seed + (args.seeds or ladder.seeds))
    results = []
    if args.checkpoints:
        results.append(checkpoints_result(ladder, find_checkpoints(args.checkpoints), args.eval_workers, out))
        budget = results[0]["points"][-1]["wall_s"]
        seeds = range(0)  # nothing to train
    for seed in seeds:
        if args.eval_only:
            trained = json.loads((out / f"seed{seed}" / "train.json").read_text())
        else:
            trained = train_seed(
                ladder,
                seed,
                out,
                args.config,
                args.sets,
                budget,
                args.start_dir,
                args.start_seed,
                args.fresh_replay,
            )
            (out / f"seed{seed}" / "train.json").write_text(json.dumps(trained, indent=1))
            print(
                f"seed {seed}: trained ({trained['process_wall_s']} s, return code {trained['returncode']})",
                flush=True,
            )
        if args.train_only:
            continue
        points = from_start(
            evaluate_seed(ladder, out / f"seed{seed}", args.eval_workers), trained.get("start")
        )
        (out / f"seed{seed}" / "points.json").write_text(json.dumps(points, indent=1))
        results.append({**trained, "points": points, "time_to_target": time_to_targets(points)})
    if args.train_only:
        print(f"trained; evaluate with --eval-only --out {out}")
        return 0
    summary = summarise(results)
    record = {
        "ladder": args.ladder,
        "tag": args.tag,
        "protocol": asdict(ladder) | {"budget_s": budget, "eval_seed": EVAL_SEED, "targets": TARGETS},
        "extra_configs": args.config,
        "extra_sets": args.sets,
        "cpu_count": os.cpu_count(),
        "summary": summary,
        "seeds": results,
    }
    from rvop_dist.io import atomic_write_text

    atomic_write_text(out / "result.json", json.dumps(record, indent=1))
    plot(
        results,
        out / "curves.png",
        f"{args.ladder} {args.tag}: {len(results)} seed(s), budget {budget:.0f} s",
    )
    print_table(f"{args.ladder} ({args.tag})", results, summary)
    print(f"\nresults: {out / 'result.json'}  curves: {out / 'curves.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
