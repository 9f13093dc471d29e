"""Scale out, measured (issue 29): the real training loop (``rvop-dist launch`` on Ray) for W
rollout actors, S replay shards and learner batch B, T seconds each.

    python tools/bench_scaling.py                              # W = 1 (and 2 where cores allow)
    python tools/bench_scaling.py --workers 1 2 4 8 14 --batches 256 1024 4096 --learner-device cuda
    python tools/bench_scaling.py --cluster-utils              # head + rollout node + learner node

Each configuration is one ``launch --workers W`` run (the curriculum's phase 0 with
``configs/train_cpu.yaml`` and ``configs/recipe_cpu.yaml``, then ``--config``/``--set``), stopped
with SIGTERM after ``--seconds`` of loop time. The rates are taken from the run's own
metrics.csv between its first logged point with updates (past start-up and the warm-up) and its
last, so Ray's start-up is not in them:

* robot-steps/s (all actors), per actor, and the weak-scaling efficiency: per-actor throughput
  at W against W = 1 (same B, S and device);
* updates/s, sampled rows/s (updates x B) and updates per robot transition;
* the age of the sampled rows in updates (learner version minus the version of the policy that
  acted, ``lag/policy_mean``: the actors' policy lag plus the time the row spent in replay);
* CPU per role (rollout, learner, replay, driver, Ray services), sampled with psutil.

The cores: a configuration needs W + 1 cores (an actor each and the learner); one that does not
fit is skipped with a message unless ``--oversubscribe`` (then its figures measure time-sharing,
not scaling). ``--cluster-utils`` runs W = 1 on a ``ray.cluster_utils`` cluster of three nodes
on this machine (a head with no CPUs for the driver, a rollout node, a learner node with the
``learner`` resource), the layout ``cluster/aws.yaml`` places on real nodes.

Writes OUT/scaling.json (every configuration, its command and log) and OUT/scaling.png.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from bench_learning import supervise  # noqa: E402  (the learning ladder's run, watch and stop)

from rvop_dist.train.sinks import read_metric_rows  # noqa: E402

CONFIGS = ("configs/curriculum.yaml", "configs/train_cpu.yaml", "configs/recipe_cpu.yaml")
RATE_KEYS = ("time/robot_transitions", "time/updates", "time/wall_seconds", "time/env_steps")
SETTLE_S = 10.0  # the window opens this long after the first update: the learner's catch-up on the
# rows stored before train.update_after_env_steps is over by then


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def read_metrics(path: Path) -> list[dict[str, float]]:
    """metrics.csv (step, wall_time, name, value) as one dict per logged point, in order."""
    points: dict[int, dict[str, float]] = {}
    for row in read_metric_rows(path):
        points.setdefault(row.step, {})[row.name] = row.value
    return [points[s] for s in sorted(points) if all(k in points[s] for k in RATE_KEYS)]


def window_rates(points: list[dict[str, float]], batch: int) -> dict | None:
    """Rates between the first logged point ``SETTLE_S`` past the first update and the last; None
    if that leaves fewer than two points."""
    updating = [p for p in points if p["time/updates"] > 0]
    if not updating:
        return None
    opens = updating[0]["time/wall_seconds"] + SETTLE_S
    started = [p for p in updating if p["time/wall_seconds"] >= opens]
    if len(started) < 2:
        return None
    a, b = started[0], started[-1]
    wall = b["time/wall_seconds"] - a["time/wall_seconds"]
    if wall <= 0:
        return None
    rows = b["time/robot_transitions"] - a["time/robot_transitions"]
    updates = b["time/updates"] - a["time/updates"]
    lags = [p["lag/policy_mean"] for p in started if "lag/policy_mean" in p]
    return {
        "window_s": round(wall, 1),
        "robot_steps_per_s": round(rows / wall, 1),
        "updates_per_s": round(updates / wall, 2),
        "sampled_rows_per_s": round(updates * batch / wall, 1),
        "updates_per_transition": round(updates / max(rows, 1), 4),
        "robots_per_env_step": round(rows / max(b["time/env_steps"] - a["time/env_steps"], 1), 2),
        # learner version minus the acting policy's version of the sampled rows: replay age
        # plus the actors' lag, in updates
        "sample_age_updates": round(statistics.median(lags), 1) if lags else None,
    }


def start_cluster(workers: int):
    """Three raylets on this machine: head (the driver, 0 CPUs), a rollout node with W CPUs, a
    learner node with 1 CPU and the ``learner`` resource."""
    from ray.cluster_utils import Cluster

    from rvop_dist.distributed.placement import LEARNER_RESOURCE

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    cluster.add_node(num_cpus=workers)
    cluster.add_node(num_cpus=1, resources={LEARNER_RESOURCE: 1})
    cluster.wait_for_nodes()
    return cluster


def chunk_steps(run_dir: Path) -> int | None:
    """rollout.steps_per_chunk x envs_per_worker of the run (its saved config.yaml)."""
    import yaml

    try:
        rollout = yaml.safe_load((run_dir / "config.yaml").read_text())["rollout"]
    except (OSError, KeyError, TypeError):
        return None
    return int(rollout["steps_per_chunk"]) * int(rollout.get("envs_per_worker", 1))


def run_one(args, out: Path, workers: int, shards: int, batch: int, address: str | None) -> dict:
    name = f"W{workers}-S{shards}-B{batch}" + ("-cluster" if address else "") + args.tag
    run_dir = out / name
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    sets = [
        f"run.run_dir={run_dir / 'run'}",
        "run.progress=false",
        "run.log_every_seconds=5",
        "run.checkpoint_minutes=100000",
        "replay.snapshot=false",
        f"replay.num_shards={shards}",
        f"sac.batch_size={batch}",
        f"resources.learner_device={args.learner_device}",
        'train.idle_eval_scenes=""',
        *(["resources.learner_resources={learner: 1}"] if address else []),
        *args.sets,
    ]
    cmd = [sys.executable, "-m", "rvop_dist.cli", "launch", "--workers", str(workers)]
    cmd += ["--address", address] if address else []
    for path in [*CONFIGS, *args.config]:
        cmd += ["--config", str(ROOT / path) if not Path(path).is_absolute() else path]
    for item in sets:
        cmd += ["--set", item]
    metrics = run_dir / "run" / "metrics.csv"
    print(f"{name}: {args.seconds:.0f} s of training ...", flush=True)
    give_up = time.monotonic() + args.start_timeout
    # on a cluster_utils cluster the actors are children of its raylets, which this process
    # started: watch this process's tree (the launch driver then counts with Ray's services)
    proc, monitor, wall = supervise(
        cmd,
        run_dir / "run",
        None,
        run_dir / "launch.log",
        args.seconds,
        started=lambda: metrics.is_file() or time.monotonic() > give_up,
        watch_pid=os.getpid() if address else None,
    )
    cpu = monitor.summary()
    rates = window_rates(read_metrics(metrics), batch) if metrics.is_file() else None
    # actors: CPU over their own lifetime; the driver and Ray's services: over the whole process's
    roles = {
        role: round(sum(entry["utilisation"]) if entry["utilisation"] else entry["cpu_s"] / wall, 2)
        for role, entry in cpu["roles"].items()
    }
    record = {
        "name": name,
        "workers": workers,
        "shards": shards,
        "batch": batch,
        "learner_device": args.learner_device,
        "cluster_utils": bool(address),
        "chunk_env_steps": chunk_steps(run_dir / "run"),
        "returncode": proc.returncode,
        "process_wall_s": round(wall, 1),
        "rates": rates,
        "cores_busy_by_role": roles,
        "cpu": cpu,
        "command": cmd,
        "log": str(run_dir / "launch.log"),
    }
    if rates is None:
        print(f"  {name}: no training window measured (see {run_dir / 'launch.log'})", flush=True)
    return record


def add_efficiency(records: list[dict]) -> None:
    """Per-actor robot-steps/s against W = 1 of the same shards, batch, device and layout."""
    for r in records:
        r["per_actor_robot_steps_per_s"] = None
        r["weak_scaling"] = None
        if r["rates"] is None:
            continue
        r["per_actor_robot_steps_per_s"] = round(r["rates"]["robot_steps_per_s"] / r["workers"], 1)
    for r in records:
        base = next(
            (
                b
                for b in records
                if b["workers"] == 1
                and b["per_actor_robot_steps_per_s"]
                and all(b[k] == r[k] for k in ("shards", "batch", "learner_device", "cluster_utils"))
            ),
            None,
        )
        if base is not None and r["per_actor_robot_steps_per_s"]:
            r["weak_scaling"] = round(
                r["per_actor_robot_steps_per_s"] / base["per_actor_robot_steps_per_s"], 3
            )


def print_table(records: list[dict], cores: int) -> None:
    print(f"\n{cores} cores here")
    print(
        "| config | robot-steps/s | per actor | weak scaling | updates/s | sampled rows/s | "
        "updates/transition | sample age (updates) | cores busy (rollout / learner / replay / driver / Ray) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in records:
        q, roles = r["rates"], r["cores_busy_by_role"]
        if q is None:
            print(f"| {r['name']} | not measured | | | | | | | |")
            continue
        busy = " / ".join(f"{roles.get(k, 0):.2f}" for k in ("rollout", "learner", "replay", "driver"))
        services = sum(v for k, v in roles.items() if k.startswith("ray-"))
        print(
            f"| {r['name']} | {q['robot_steps_per_s']:,.0f} | {r['per_actor_robot_steps_per_s']:,.0f} | "
            f"{r['weak_scaling'] if r['weak_scaling'] is not None else '-'} | {q['updates_per_s']:.1f} | "
            f"{q['sampled_rows_per_s']:,.0f} | {q['updates_per_transition']:.3f} | "
            f"{q['sample_age_updates'] if q['sample_age_updates'] is not None else '-'} | {busy} / "
            f"{services:.2f} |"
        )


def plot(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        if r["rates"] is not None:
            groups.setdefault((r["shards"], r["batch"], r["learner_device"], r["cluster_utils"]), []).append(
                r
            )
    for (shards, batch, device, cluster), rs in groups.items():
        rs.sort(key=lambda r: r["workers"])
        label = f"S{shards} B{batch} {device}" + (" cluster" if cluster else "")
        w = [r["workers"] for r in rs]
        ax1.plot(w, [r["rates"]["robot_steps_per_s"] for r in rs], "o-", label=label)
        ax2.plot(w, [r["weak_scaling"] or 0 for r in rs], "o-", label=label)
    ax1.set(xlabel="rollout actors W", ylabel="robot-steps/s", title="throughput")
    ax2.set(xlabel="rollout actors W", ylabel="per-actor / W=1", title="weak scaling", ylim=(0, 1.2))
    ax2.axhline(0.85, color="grey", ls=":", lw=1)
    ax1.legend(fontsize=7)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4, 8, 14])
    p.add_argument("--shards", type=int, nargs="+", default=[1])
    p.add_argument("--batches", type=int, nargs="+", default=[256])
    p.add_argument("--seconds", type=float, default=60.0, help="training seconds per configuration")
    p.add_argument("--learner-device", default="cpu", help="cpu or cuda")
    p.add_argument("--cluster-utils", action="store_true", help="also W=1 on a 3-node local Ray cluster")
    p.add_argument("--oversubscribe", action="store_true", help="run configurations needing more cores")
    p.add_argument("--config", action="append", default=[], help="extra config after the defaults")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--start-timeout", type=float, default=180.0, help="longest wait for Ray to start")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_scaling")
    p.add_argument("--tag", default="", help="appended to every configuration's name")
    p.add_argument("--append", action="store_true", help="add to OUT/scaling.json instead of replacing it")
    args = p.parse_args(argv)
    if min(args.workers + args.shards + args.batches) < 1 or args.seconds <= 0:
        p.error("--workers, --shards, --batches and --seconds must be positive")

    cores = available_cores()
    args.out.mkdir(parents=True, exist_ok=True)
    plan, skipped = [], []
    for w in sorted(set(args.workers)):
        if w + 1 > cores and not args.oversubscribe:
            skipped.append(w)
            continue
        plan += [(w, s, b) for s in args.shards for b in args.batches]
    for w in skipped:
        print(f"W={w} needs {w + 1} cores (an actor each and the learner); this machine has {cores}: skipped")
    if args.cluster_utils:
        plan += [(1, s, b, "cluster") for s in args.shards for b in args.batches]  # type: ignore[misc]

    records = []
    if args.append and (args.out / "scaling.json").is_file():
        records = json.loads((args.out / "scaling.json").read_text())["records"]
    for item in plan:
        w, s, b = item[:3]
        if len(item) == 4:
            cluster = start_cluster(w)
            try:
                records.append(run_one(args, args.out, w, s, b, cluster.address))
            finally:
                cluster.shutdown()
        else:
            records.append(run_one(args, args.out, w, s, b, None))
        add_efficiency(records)
        record = {"cores": cores, "seconds": args.seconds, "skipped_workers": skipped, "records": records}
        tmp = args.out / "scaling.json.tmp"
        tmp.write_text(json.dumps(record, indent=1))
        tmp.replace(args.out / "scaling.json")  # after every configuration: a stop keeps the rest
    print_table(records, cores)
    if records:
        plot(records, args.out / "scaling.png")
        print(f"\nwrote {args.out / 'scaling.json'} and {args.out / 'scaling.png'}")
    return 0 if all(r["rates"] is not None for r in records) else 1


if __name__ == "__main__":
    raise SystemExit(main())
