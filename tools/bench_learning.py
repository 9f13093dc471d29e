"""Time to target: train through ``rvop-dist launch`` (Ray, one rollout actor), then evaluate.

    python tools/bench_learning.py --ladder L1                      # 5 seeds of reach, ~30 min
    python tools/bench_learning.py --ladder L1 --train-only   # then, later:
    python tools/bench_learning.py --ladder L1 --eval-only
    python tools/bench_learning.py --ladder L1 --config configs/recipe_cpu.yaml --tag recipe
    python tools/bench_learning.py --ladder L3 --checkpoints runs/ship_cpu_kept/* --tag ship

A rung of the ladder is a task, a training budget and held-out scenes: L1 is reach (2 robots,
3 min a seed), L3 the curriculum's five 2-robot scenes 2-0...2-4 (2 h). The rungs of finished
screens (L2, the lever screen; L4, crossing traffic from a shared start point) are run by
``experiments/ladders.py`` with this protocol.

Protocol, per seed:
1. ``python -m rvop_dist.cli launch --workers 1`` with the ladder's configs, a wall-clock budget
   (SIGTERM when it is spent: the run writes its final checkpoint), a checkpoint every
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
   robot transitions and updates. Each point is scored on robot collisions too.

``--checkpoints PATH ...`` skips training and evaluates checkpoints of a longer run instead (each
PATH a checkpoint folder or a run folder; e.g. the copies kept of the shipped policy's training):
the same protocol, one curve, wall times from that run's counters. Each checkpoint's point goes
to OUT/points.jsonl as it is made; the same command again skips the checkpoints already there.

Writes OUT/result.json (per seed and median/min/max over seeds) and OUT/curves.png, and prints
the table. Wall times depend on the machine and on whatever else runs on it: the JSON records
the machine-wide per-core load next to the run's own utilisation, and each seed the machine's
pace (``machine_pace``).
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
    "L3": Ladder(
        ("configs/curriculum.yaml", "configs/train_cpu.yaml", "configs/ladder_L3.yaml"),
        ("2-0", "2-1", "2-2", "2-3", "2-4"),
        seeds=1,
        budget_s=7200,
        checkpoint_s=600,
        episodes=20,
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


# A seed that continues another run (experiments/ladders.py, L4): ``fork(run_dir, keep)`` makes the
# seed's run folder from the start's checkpoint and returns the start's record.
Fork = Callable[[Path, Path], dict]


def train_seed(
    ladder: Ladder,
    seed: int,
    out: Path,
    extra_configs: list[str],
    extra_sets: list[str],
    budget_s: float,
    fork: Fork | None = None,
) -> dict:
    """Train one seed for ``budget_s`` seconds of the loop's clock, its checkpoints copied aside.
    With ``fork`` the run folder is the fork of a start point, continued with ``launch --resume``:
    it keeps the start's seed and streams, and the curve counts from the start (``from_start``)."""
    seed_dir = out / f"seed{seed}"
    run_dir, keep = seed_dir / "run", seed_dir / "checkpoints"
    shutil.rmtree(seed_dir, ignore_errors=True)
    keep.mkdir(parents=True)
    pace = machine_pace()
    print(f"seed {seed}: machine pace {pace['updates_per_s']} updates/s (1 thread, 2x128)", flush=True)
    sets = [*ladder.overrides]
    if fork is None:  # a fork keeps its start's seed and streams, and --resume names the folder
        sets += [f"run.seed={seed}", f"run.run_dir={run_dir}"]
    sets += [
        "run.progress=false",
        f"run.checkpoint_minutes={ladder.checkpoint_s / 60}",
        "replay.snapshot=false",
        *extra_sets,
    ]
    configs = [*ladder.configs, *extra_configs]
    log_path = seed_dir / "launch.log"
    start: dict | None = None
    if fork is not None:
        start = fork(run_dir, keep)
        cmd = launch_command(configs, sets, resume=run_dir)
        # the driver logs "resumed from" as it restores the start, just before the loop's clock runs
        proc, monitor, wall = supervise(
            cmd, run_dir, keep, log_path, budget_s, started=lambda: "resumed from" in log_path.read_text()
        )
    else:
        cmd = launch_command(configs, sets)
        # metrics.csv opens once the actors are up, when the loop's clock (counters.wall_seconds)
        # starts: the budget counts training time, not Ray's start-up
        proc, monitor, wall = supervise(
            cmd, run_dir, keep, log_path, budget_s, started=lambda: (run_dir / "metrics.csv").is_file()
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


def build_parser(ladders: dict[str, Ladder], description: str | None = __doc__) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ladder", choices=sorted(ladders), required=True)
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
    return p


def run_ladder(
    args: argparse.Namespace, ladder: Ladder, fork_for: Callable[[int], Fork] | None = None
) -> int:
    """Train (unless ``--eval-only`` or ``--checkpoints``), evaluate and record the seeds of ``args``
    on ``ladder``; with ``fork_for``, seed S starts from the fork ``fork_for(S)``."""
    if args.checkpoints and (args.train_only or args.eval_only):
        raise SystemExit("--checkpoints evaluates another run's checkpoints: drop --train-only/--eval-only")
    if args.episodes is not None:
        ladder = dataclasses.replace(ladder, episodes=args.episodes)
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
            fork = fork_for(seed) if fork_for is not None else None
            trained = train_seed(ladder, seed, out, args.config, args.sets, budget, fork)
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser(LADDERS).parse_args(argv)
    return run_ladder(args, LADDERS[args.ladder])


if __name__ == "__main__":
    sys.exit(main())
