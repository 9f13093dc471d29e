"""Fault soak: a real Ray training run, killed again and again, must reach its budget every time.

It launches ``rvop-dist launch`` (the debug config, 2 rollout workers, 2 replay shards, a
checkpoint every ``--every`` seconds) with a training-time budget of ``--seconds``
(``train.max_training_hours``, summed over resumed segments), and meanwhile kills, at moments
drawn from a seeded schedule, with SIGKILL as a crash would:

* a rollout actor (Ray restarts it; its lost chunk is resubmitted),
* a replay shard actor (Ray restarts it from its last snapshot),
* the learner actor (the run ends with its last consistent checkpoint and one line;
  the soak then resumes it with ``--resume``; with ``--learner-restarts N`` the run resumes
  itself, in the same command),
* the driver itself (then ``--resume``).

Every checkpoint the run writes is audited as it appears: the learner's version must equal the
counted updates, and the replay snapshots' rows the counted rows less the rows a restarted shard
lost. The output is one line per fault with its outcome, then a summary; ``--json PATH`` (or ``-``
for stdout) ends with a JSON object of ``faults``, ``survived``, ``tracebacks``, ``checkpoints``,
``consistent_checkpoints`` and the rest.

    .venv/bin/python tools/soak_faults.py --seconds 120 --kills 6 --seed 0 --json -

Exit status 0: every fault survived, every checkpoint consistent, no traceback, budget reached.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvop_dist.train.checkpoint import CheckpointError, audit_checkpoint  # noqa: E402

KINDS = ("rollout", "shard", "learner", "driver")
# The Ray process title of each kind's actor (an idle actor, or one running a method: "ray::X.m").
TITLES = {"rollout": "ray::RolloutActor", "shard": "ray::ReplayShardActor", "learner": "ray::LearnerActor"}
SETTLE_S = 8.0  # after a (re)start or a kill, wait up to this long with actors up before the next
EXIT_WAIT_S = 90.0  # a learner kill must end the run within this
ORPHAN_WAIT_S = 120.0  # at the end: how long a killed driver's processes may outlive it
FINAL_COUNTERS = ("updates", "robot_transitions", "env_steps", "wall_seconds", "replay_rows_lost")
TRACEBACK = "Traceback (most recent call last)"
UNHANDLED = "Unhandled error"


@dataclass
class Fault:
    kind: str
    at_s: float  # soak clock when it was done
    segment: int
    pid: int
    outcome: str = "pending"
    detail: str = ""


@dataclass
class Segment:
    index: int
    proc: subprocess.Popen[bytes]
    log: Path
    started: float
    expected_exit: bool = False  # a learner or driver kill ended it on purpose


@dataclass
class Audit:
    rows: list[dict[str, Any]] = field(default_factory=list)
    seen: set[str] = field(default_factory=set)


def schedule(seed: int, kills: int, seconds: float, kinds: list[str]) -> list[tuple[float, str]]:
    """``kills`` (time, kind) pairs: every kind about equally often, in a shuffled order, at
    uniform moments over the middle 80 % of the budget."""
    rng = random.Random(seed)
    order = [kinds[i % len(kinds)] for i in range(kills)]
    rng.shuffle(order)
    times = sorted(rng.uniform(0.1 * seconds, 0.9 * seconds) for _ in range(kills))
    return list(zip(times, order, strict=True))


def actors_of(proc: psutil.Process) -> dict[str, list[psutil.Process]]:
    """This run's actor processes by kind (descendants of its driver, by their Ray title)."""
    found: dict[str, list[psutil.Process]] = {kind: [] for kind in TITLES}
    try:
        children = proc.children(recursive=True)
    except psutil.NoSuchProcess:
        return found
    for child in children:
        try:
            title = " ".join(child.cmdline()).strip()  # Ray pads its titles with spaces
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
        for kind, prefix in TITLES.items():
            if title == prefix or title.startswith(prefix + "."):
                found[kind].append(child)
    return found


class Soak:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.run_dir = Path(args.run_dir)
        self.logs = Path(tempfile.mkdtemp(prefix="soak-logs-"))
        self.plan = schedule(args.seed, args.kills, args.seconds, args.kinds)
        self.faults: list[Fault] = []
        self.audit = Audit()
        self.segments: list[Segment] = []
        self.start = time.monotonic()
        self.unplanned_exits: list[str] = []
        self.stray_processes: list[str] = []
        self.orphans: list[psutil.Process] = []  # processes of killed drivers, checked at the end
        self.rng = random.Random(args.seed + 1)  # which actor of a kind: its own stream
        # every kill waits for this much time with all actors up: at most SETTLE_S, and short
        # enough that all the kills fit in the budget (each takes that much of the run's time)
        self.settle_s = min(SETTLE_S, args.seconds / (2 * max(args.kills, 1)))

    def clock(self) -> float:
        return time.monotonic() - self.start

    def say(self, text: str) -> None:
        out = sys.stderr if self.args.json == "-" else sys.stdout  # stdout is the JSON's then
        print(f"[{self.clock():7.1f} s] {text}", file=out, flush=True)

    # ------------------------------------------------------------------ the run's segments

    def launch(self, *, resume: bool) -> Segment:
        exe = [sys.executable, "-m", "rvop_dist.cli", "launch"]  # the CLI, as a user runs it
        if resume:
            cmd = [*exe, "--resume", str(self.run_dir), "--learner-restarts", str(self.args.learner_restarts)]
        else:
            cmd = [
                *exe,
                "--workers",
                str(self.args.workers),
                "--config",
                str(ROOT / "configs" / "debug.yaml"),
                "--set",
                f"run.run_dir={self.run_dir}",
                "--set",
                f"replay.num_shards={self.args.shards}",
                "--set",
                "train.total_env_steps=1000000000",
                "--set",
                f"train.max_training_hours={self.args.seconds / 3600}",
                "--set",
                f"run.checkpoint_minutes={self.args.every / 60}",
                "--set",
                "run.log_every_seconds=5",
                *("--learner-restarts", str(self.args.learner_restarts)),
            ]
        index = len(self.segments)
        log = self.logs / f"segment-{index}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
        segment = Segment(index, proc, log, self.clock())
        self.segments.append(segment)
        self.say(f"segment {index}: {'--resume' if resume else 'launch'} (pid {proc.pid})")
        return segment

    def wait_for_exit(self, segment: Segment, timeout: float) -> int | None:
        try:
            return segment.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def reap(self, *, timeout: float) -> None:
        """A killed driver's Ray processes follow it (its raylet at once; Ray's per-node agents
        within about a minute): any of them still alive after ``timeout`` is counted and killed."""
        _, alive = psutil.wait_procs(self.orphans, timeout=timeout)
        for proc in alive:
            self.stray_processes.append(" ".join(proc.cmdline()).strip()[:80])
            try:
                proc.kill()
            except psutil.NoSuchProcess:
                pass
        self.orphans = []

    # ------------------------------------------------------------------ faults

    def kill(self, kind: str, segment: Segment) -> bool:
        """Do one fault of ``kind`` on the live run; False if its target is not up yet."""
        driver = psutil.Process(segment.proc.pid)
        actors = actors_of(driver)
        if any(not actors[k] for k in ("rollout", "shard", "learner")):
            return False  # the run is still starting (or restarting one of them)
        if kind == "driver":
            self.orphans += driver.children(recursive=True)
            self.faults.append(Fault(kind, self.clock(), segment.index, driver.pid))
            segment.expected_exit = True
            driver.kill()
            segment.proc.wait()
            self.say(f"killed the driver (pid {driver.pid})")
            return True
        victim = self.rng.choice(actors[kind])
        self.faults.append(Fault(kind, self.clock(), segment.index, victim.pid))
        if kind == "learner" and not self.args.learner_restarts:
            segment.expected_exit = True
        try:
            victim.kill()
        except psutil.NoSuchProcess:
            self.faults.pop()
            return False
        self.say(f"killed a {kind} actor (pid {victim.pid})")
        return True

    def resolve(self, fault: Fault, outcome: str, detail: str) -> None:
        fault.outcome, fault.detail = outcome, detail
        self.say(f"{fault.kind} kill at {fault.at_s:.1f} s: {outcome} ({detail})")

    # ------------------------------------------------------------------ checkpoints

    def audit_new_checkpoints(self) -> None:
        root = self.run_dir / "checkpoints"
        if not root.is_dir():
            return
        for folder in sorted(root.glob("ckpt-*")):
            if folder.name in self.audit.seen or not (folder / "manifest.json").is_file():
                continue
            self.audit.seen.add(folder.name)
            try:
                row = audit_checkpoint(folder)
            except (CheckpointError, OSError) as err:  # pruned or replaced while being read
                self.say(f"checkpoint {folder.name}: not audited ({err})")
                continue
            row["at_s"] = round(self.clock(), 1)
            self.audit.rows.append(row)
            for fault in self.faults:
                # A rollout or shard fault is survived once a later checkpoint of the same segment
                # is consistent: the run went on, and its books still add up.
                # with --learner-restarts the run resumes a lost learner by itself: the same test
                actor = fault.kind in ("rollout", "shard") or (
                    fault.kind == "learner" and self.args.learner_restarts
                )
                if fault.outcome == "pending" and actor and fault.at_s < row["at_s"]:
                    if row["consistent"]:
                        self.resolve(fault, "survived", f"next checkpoint {folder.name} consistent")
                    else:
                        self.resolve(fault, "inconsistent", f"{folder.name}: {row['problem']}")
            if not row["consistent"]:
                self.say(f"checkpoint {folder.name} INCONSISTENT: {row['problem']}")

    # ------------------------------------------------------------------ the soak

    def run(self) -> dict[str, Any]:
        args = self.args
        segment = self.launch(resume=False)
        plan = list(self.plan)
        up_since: float | None = None
        finished = False
        while True:
            time.sleep(0.2)
            self.audit_new_checkpoints()
            rc = segment.proc.poll()
            if rc is not None:
                self.audit_new_checkpoints()
                self.after_exit(segment, rc)
                if rc == 0 and not segment.expected_exit:
                    finished = True
                    break
                if len(self.unplanned_exits) > args.kills + 2:
                    self.say("giving up: the run keeps failing")
                    break
                segment, up_since = self.launch(resume=True), None
                continue
            if not plan:
                if self.clock() > args.seconds * 4 + 600:
                    self.say("giving up: the run has not finished in 4x its budget")
                    segment.proc.kill()
                    break
                continue
            at, kind = plan[0]
            if self.clock() < at:
                continue
            actors_up = all(actors_of(psutil.Process(segment.proc.pid)).values())
            if not actors_up:
                up_since = None
                continue
            up_since = up_since or self.clock()
            if self.clock() - up_since < self.settle_s:
                continue
            if self.kill(kind, segment):
                plan.pop(0)
                up_since = None
                if kind == "driver" or (kind == "learner" and not self.args.learner_restarts):
                    self.await_planned_exit(segment)
        return self.summary(finished, plan)

    def await_planned_exit(self, segment: Segment) -> None:
        """A learner kill must end the run by itself, with one line on how to resume."""
        fault = self.faults[-1]
        rc = self.wait_for_exit(segment, EXIT_WAIT_S)
        if rc is None:
            self.resolve(fault, "hung", f"the run did not end within {EXIT_WAIT_S:.0f} s")
            self.orphans += psutil.Process(segment.proc.pid).children(recursive=True)
            segment.proc.kill()
            segment.proc.wait()

    def after_exit(self, segment: Segment, rc: int) -> None:
        text = segment.log.read_text(errors="replace")
        tracebacks = text.count(TRACEBACK)
        last_line = next((line for line in reversed(text.splitlines()) if line.strip()), "")
        planned = [f for f in self.faults if f.segment == segment.index and f.kind in ("learner", "driver")]
        for fault in [f for f in self.faults if f.segment == segment.index and f.outcome == "pending"]:
            if fault.kind == "driver":
                self.resolve(fault, "survived", "driver gone; --resume continues from its last checkpoint")
            elif fault.kind == "learner" and not self.args.learner_restarts:
                ok = rc != 0 and "--resume" in last_line and tracebacks == 0
                self.resolve(
                    fault,
                    "survived" if ok else "bad exit",
                    f"exit {rc}: {last_line.strip()[:160]}",
                )
            elif rc == 0 or planned:  # the segment ended by itself or by a later planned kill
                self.resolve(fault, "survived", f"segment {segment.index} ended with exit {rc}")
            else:
                self.resolve(fault, "run failed", f"exit {rc}: {last_line.strip()[:160]}")
        if rc != 0 and not segment.expected_exit:
            self.unplanned_exits.append(f"segment {segment.index}: exit {rc}: {last_line.strip()[:200]}")
            self.say(f"segment {segment.index} FAILED with exit {rc}: {last_line.strip()[:200]}")
        if tracebacks:
            self.say(f"segment {segment.index}: {tracebacks} traceback(s) in its output ({segment.log})")

    def summary(self, finished: bool, unused: list[tuple[float, str]]) -> dict[str, Any]:
        self.reap(timeout=ORPHAN_WAIT_S)
        texts = [s.log.read_text(errors="replace") for s in self.segments]
        counters: dict[str, Any] = {}
        if self.audit.rows:
            counters = self.audit.rows[-1]
        budget_s = self.args.seconds
        reached = finished and float(counters.get("wall_seconds", 0.0)) >= budget_s * 0.999
        result = {
            "args": {k: v for k, v in vars(self.args).items()},
            "faults": [asdict(f) for f in self.faults],
            "faults_not_done": [{"at_s": at, "kind": kind} for at, kind in unused],
            "survived": sum(f.outcome == "survived" for f in self.faults),
            "tracebacks": sum(t.count(TRACEBACK) for t in texts),
            "unhandled_error_blocks": sum(t.count(UNHANDLED) for t in texts),
            "checkpoints": len(self.audit.rows),
            "consistent_checkpoints": sum(r["consistent"] for r in self.audit.rows),
            "segments": len(self.segments),
            "unplanned_exits": self.unplanned_exits,
            "stray_processes": self.stray_processes,
            "reached_budget": reached,
            "final": {k: counters.get(k) for k in FINAL_COUNTERS},
            "checkpoint_audit": self.audit.rows,
            "logs": str(self.logs),
        }
        ok = (
            result["survived"] == len(self.faults)
            and not unused
            and result["tracebacks"] == 0
            and result["consistent_checkpoints"] == result["checkpoints"] > 0
            and reached
        )
        result["passed"] = ok
        return result


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=120.0, help="the run's training-time budget")
    parser.add_argument("--kills", type=int, default=6, help="faults, spread over the budget")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fault schedule")
    parser.add_argument("--kinds", default=",".join(KINDS), help=f"comma-separated, of {', '.join(KINDS)}")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--shards", type=int, default=2)
    parser.add_argument("--every", type=float, default=10.0, help="seconds between checkpoints")
    parser.add_argument("--run-dir", default=None, help="default: a fresh temporary folder, removed after")
    parser.add_argument(
        "--learner-restarts",
        type=int,
        default=0,
        help="launch with --learner-restarts N: a learner kill is then survived inside the run",
    )
    parser.add_argument("--json", default=None, metavar="PATH", help="write the result as JSON ('-': stdout)")
    args = parser.parse_args()
    args.kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    bad = [k for k in args.kinds if k not in KINDS]
    if bad or not args.kinds:
        parser.error(f"--kinds {','.join(bad) or '(none)'}: expected some of {', '.join(KINDS)}")
    if args.seconds <= 0 or args.kills < 0 or args.every <= 0:
        parser.error("--seconds and --every must be > 0, --kills >= 0")
    temporary = args.run_dir is None
    if temporary:
        args.run_dir = str(Path(tempfile.mkdtemp(prefix="soak-run-")) / "run")
    elif Path(args.run_dir).exists():
        parser.error(f"--run-dir {args.run_dir}: already exists; the soak needs a fresh folder")
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    soak = Soak(args)
    previous = signal.getsignal(signal.SIGINT)
    try:
        result = soak.run()
    finally:
        signal.signal(signal.SIGINT, previous)
        for segment in soak.segments:  # never leave a run going
            if segment.proc.poll() is None:
                segment.proc.send_signal(signal.SIGINT)
                try:
                    segment.proc.wait(60)
                except subprocess.TimeoutExpired:
                    segment.proc.kill()
        if temporary:
            shutil.rmtree(Path(args.run_dir).parent, ignore_errors=True)
    kinds = {kind: sum(f.kind == kind for f in soak.faults) for kind in KINDS}
    out = sys.stderr if args.json == "-" else sys.stdout
    print(
        f"soak seed {args.seed}: {result['survived']} of {len(soak.faults)} faults survived "
        f"({', '.join(f'{n} {k}' for k, n in kinds.items())}), "
        f"{result['consistent_checkpoints']} of {result['checkpoints']} checkpoints consistent, "
        f"{result['tracebacks']} tracebacks, {result['unhandled_error_blocks']} Ray unhandled-error blocks, "
        f"budget {'reached' if result['reached_budget'] else 'NOT reached'} "
        f"in {result['segments']} segment(s) -> {'PASS' if result['passed'] else 'FAIL'}",
        file=out,
        flush=True,
    )
    if args.json == "-":
        print(json.dumps(result, indent=2))
    elif args.json:
        from rvop_dist.io import atomic_write_text

        atomic_write_text(Path(args.json), json.dumps(result, indent=2))
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
