"""A pipeline model of distributed training (issue 29), built from measured per-component costs.

    python tools/pipeline_model.py measure --out docs/scaling/components.json   # ~2 min, run alone
    python tools/pipeline_model.py predict --components docs/scaling/components.json
    python tools/pipeline_model.py check --components docs/scaling/components.json \\
        --measured docs/scaling/scaling.json --plot docs/scaling/model_vs_measured.png
    python tools/pipeline_model.py learner --bench docs/scaling/learner_group*.json \\
        --components docs/scaling/components.json --batch 1024     # the learner-group terms

**measure** times each component in this process on one torch thread: a rollout worker's
robot-steps/s (env step, observation and policy forward) per scene size; a chunk's encode +
decode per row in the default wire format (msgpack); a shard's insert and sample per row; the
SAC update at batch B on CPU; the learner's ``get_weights``. A GPU update time comes from
``--gpu-update-ms`` (measured on the GPU machine by ``tools/bench_learner.py``) or stays an
estimate, marked as such in every output.

**The model** (steady state, one learner, the update schedule's u updates per robot transition,
which the rate limiter enforces, so updates/s U = u X for robot-steps/s X). X is the smallest of:

* *actors*: W x r(N), each actor on a core of its own (r: the measured per-actor rate);
* *learner*: one core (or the GPU) spends 1/U on an update plus, with the shards in its process,
  decode + insert per arriving row and the sampling per sampled row:
  X <= 1 / (u t_upd(B) + [t_dec + t_ins] + u B t_samp);
* *shards* (as actors): S cores share decode, insert and sampling: X <= S / (t_dec + t_ins + u B t_samp);
* *driver*: one core turns chunks around: X <= rows per chunk / t_chunk (t_chunk fitted as
  all of the driver's CPU at W = 1 over its chunks: an upper bound);
* *network* (more than one node): every row crosses to the learner's node once:
  X <= link bytes/s / bytes per row (``--link-gbit``, an assumption, default 10);
* *cores*: where the processes (W actors, the learner, shard actors, the driver and Ray's own
  services, ``overhead_cores``) want more cores than the node has, each runs at the share it gets
  (processor sharing): every rate above scales by cores / demand.

**Learner group and threads** (``learner``): a group of L learners with T torch threads each
takes one update in t_upd(B / L, T) + t_ar(L): each member's update on its share at T threads
(``tools/bench_learner.py`` rows with one learner) plus the all-reduce and the wait for the
slowest member (t_ar(2) from its two-learner rows; a ring over L members takes L - 1 steps of
that, t_ar(L) = (L - 1) t_ar(2), on one node). The group wants L x T cores while it is busy.
``learner`` checks these terms against every bench_learner row and predicts learner cores
1 ... 16 on one node and robot-steps/s on 1-8 nodes of 16 cores, the group on one of them.

The first bottleneck is the term that sets X. **check** compares the model with every
configuration ``tools/bench_scaling.py`` measured and prints the error of robot-steps/s and
updates/s; **predict** gives W = 1 ... 64 on 1-8 nodes and the shards and batch that keep the
learner fed.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFIGS = [ROOT / "configs" / name for name in ("curriculum.yaml", "train_cpu.yaml", "recipe_cpu.yaml")]
# 4 robots: the curriculum's phase-0 scenes (0-0...0-4: 4 robots, 4-5 small obstacles), which
# bench_scaling trains on; the other sizes: circles
SCENES = {2: "circle:N=2,r=2", 4: None, 8: "circle:N=8,r=4", 16: "circle:N=16,r=5"}
PHASE0_ROBOTS = 4
BATCHES = (128, 256, 512, 1024, 4096)
GPU_UPDATE_MS_ESTIMATE = 2.5  # a 2 x 128 SAC update is kernel-launch bound on a GPU: flat in B


# --------------------------------------------------------------------------- measure


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def measure(seconds: float) -> dict:
    import torch

    from rvop_dist.config import load_config
    from rvop_dist.distributed.wire import decode_batch, encode_batch
    from rvop_dist.sac.learner import SACLearner
    from rvop_dist.train.rollout import RolloutWorker
    from rvop_dist.train.shard import ReplayShard

    torch.set_num_threads(1)
    cfg = load_config(CONFIGS, ["train.warmup_env_steps=0"])
    sizes, obs_dim = cfg.sac.network_sizes, cfg.env.obs.obs_dim
    learner = SACLearner(cfg.sac, obs_dim=obs_dim, act_dim=2, seed=0)
    weights = learner.get_weights()
    out: dict = {"steps_per_chunk": cfg.rollout.steps_per_chunk, "utd": cfg.train.updates_per_transition}

    actor: dict[str, float] = {}
    chunk = None
    for n, scene in SCENES.items():
        scene_sets = [] if scene is None else [f"env.scene={scene}", "train.curriculum=[]"]
        env_cfg = load_config(CONFIGS, ["train.warmup_env_steps=0", *scene_sets])
        w = RolloutWorker(env_cfg.env, env_cfg.train, sizes, seed=0, gamma=0.99)
        w.set_weights(weights)
        w.collect(20)
        rows, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:  # phase 0 while env steps stay below 150,000
            batch, _ = w.collect(cfg.rollout.steps_per_chunk, env_steps_so_far=20 + rows)
            rows += len(batch)
            if scene is None:
                chunk = batch  # the phase-0 chunk: what the wire and the shards carry in training
        actor[str(n)] = rows / (time.perf_counter() - t0)
        print(f"actor, {n} robots: {actor[str(n)]:,.0f} robot-steps/s", file=sys.stderr, flush=True)
    out["actor_robot_steps_per_s"] = actor

    assert chunk is not None
    data = encode_batch(chunk)
    out["bytes_per_row"] = len(data) / len(chunk)
    out["codec_s_per_row"] = _median_time(lambda: decode_batch(encode_batch(chunk)), 50) / len(chunk)

    shard = ReplayShard(200_000, obs_dim, 2, seed=0)
    for _ in range(40):
        shard.add(chunk)
    out["insert_s_per_row"] = _median_time(lambda: shard.add(chunk), 50) / len(chunk)
    out["sample_s_per_row"] = _median_time(lambda: shard.sample(1024), 50) / 1024

    update: dict[str, float] = {}
    for b in BATCHES:
        batch = shard.sample(b)
        assert batch is not None
        step = lambda batch=batch: learner.update(batch)  # noqa: E731
        for _ in range(3):
            step()
        reps = max(5, int(seconds / max(_median_time(step, 3), 1e-4)))
        update[str(b)] = _median_time(step, min(reps, 200))
        print(f"CPU update, batch {b}: {update[str(b)] * 1e3:.2f} ms", file=sys.stderr, flush=True)
    out["cpu_update_s"] = update
    out["get_weights_s"] = _median_time(learner.get_weights, 50)
    w.set_weights(weights)
    out["set_weights_s"] = _median_time(lambda: w.set_weights(weights), 50)
    return out


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class Setup:
    workers: int
    nodes: int = 1
    cores_per_node: int = 16
    shards: int = 1
    shards_in_learner: bool = True
    batch: int = 256
    learner: str = "cpu"  # or "gpu"
    robots: int = PHASE0_ROBOTS
    utd: float = 0.25
    learners: int = 1  # a data-parallel learner group (its shards are actors)
    threads: int = 1  # torch threads of each learner


def interp_rate(table: dict[str, float], n: int) -> float:
    """Per-actor robot-steps/s at n robots, log-linear between the measured scene sizes."""
    sizes = sorted(int(k) for k in table)
    if n <= sizes[0]:
        return table[str(sizes[0])]
    if n >= sizes[-1]:
        return table[str(sizes[-1])]
    hi = next(s for s in sizes if s >= n)
    lo = max(s for s in sizes if s <= n)
    if hi == lo:
        return table[str(lo)]
    f = (math.log(n) - math.log(lo)) / (math.log(hi) - math.log(lo))
    return math.exp((1 - f) * math.log(table[str(lo)]) + f * math.log(table[str(hi)]))


def group_update_seconds(terms: dict, batch: int, learners: int, threads: int) -> tuple[float, bool]:
    """(seconds per group update, is an extrapolation): t_upd(B / L, T) + (L - 1) t_ar(2).
    ``terms``: ``update_s`` {threads: {batch: s}} and ``allreduce_s`` (t_ar(2)) from bench_learner."""
    table = {int(b): v for b, v in terms["update_s"][str(threads)].items()}
    share = batch // learners
    lo = max((b for b in table if b <= share), default=min(table))
    hi = min((b for b in table if b >= share), default=max(table))
    if lo == hi:  # on a measured batch, or outside the table (linear in B from its edge)
        t, outside = table[lo] * share / lo, share != lo
    else:  # log-log between the measured batches: an update's time is neither flat nor linear in B
        f = (math.log(share) - math.log(lo)) / (math.log(hi) - math.log(lo))
        t, outside = math.exp((1 - f) * math.log(table[lo]) + f * math.log(table[hi])), False
    if learners > 1:
        t += (learners - 1) * terms["allreduce_s"]
    return t, outside or learners > 2


def update_seconds(c: dict, setup: Setup) -> tuple[float, bool]:
    """(seconds per update, is an estimate) at the setup's batch and device; a CPU update in the
    loop takes 1 / ``learner_loop_efficiency`` of its time alone (``calibrate``)."""
    if setup.learner == "cpu" and "learner_terms" in c:  # bench_learner's table (``learner``)
        t, estimate = group_update_seconds(c["learner_terms"], setup.batch, setup.learners, setup.threads)
        return t / c.get("learner_loop_efficiency", 1.0), estimate
    if setup.learner == "gpu":
        measured = c.get("gpu_update_s", {})
        if str(setup.batch) in measured:
            return measured[str(setup.batch)], False
        return GPU_UPDATE_MS_ESTIMATE / 1e3, True
    table = {int(k): v / c.get("learner_loop_efficiency", 1.0) for k, v in c["cpu_update_s"].items()}
    if setup.batch in table:
        return table[setup.batch], False
    lo = max((b for b in table if b <= setup.batch), default=min(table))
    return table[lo] * setup.batch / lo, True  # linear in B past the table


def predict(c: dict, s: Setup, link_gbit: float = 10.0) -> dict:
    t_upd, estimate = update_seconds(c, s)
    t_io = c["codec_s_per_row"] + c["insert_s_per_row"]
    t_samp = c["sample_s_per_row"] * s.batch * s.utd  # sampling per robot-step, at U = u X
    actor = s.workers * interp_rate(c["actor_robot_steps_per_s"], s.robots)
    in_learner = s.shards_in_learner and s.learners == 1  # a group samples shard actors
    per_row_learner = s.utd * t_upd + (t_io + t_samp if in_learner else 0.0)
    limits = {"actors": actor, "learner": 1.0 / per_row_learner}
    if not in_learner:
        limits["shards"] = s.shards / (t_io + t_samp)
    rows_per_chunk = c["steps_per_chunk"] * s.robots
    spare = max(1.0 - c.get("driver_fixed_cores", 0.0), 1e-6)  # of the driver's one core
    limits["driver"] = spare * rows_per_chunk / max(c.get("driver_s_per_chunk", 1e-3), 1e-9)
    if s.nodes > 1:
        limits["network"] = link_gbit * 1e9 / 8 / c["bytes_per_row"]
    # processor sharing: what the processes want against the cores there are
    x = min(limits.values())
    demand = (
        min(1.0, x / actor) * s.workers  # actors are held back once something else is the brake
        + (x * per_row_learner * s.learners * s.threads if s.learner == "cpu" else 0.1)
        + (0.0 if in_learner else x * (t_io + t_samp))
        + c.get("driver_fixed_cores", 0.0)
        + x * c.get("driver_s_per_chunk", 1e-3) / rows_per_chunk
        + c.get("overhead_cores", 0.4) * s.nodes
    )
    cores = s.nodes * s.cores_per_node
    share = min(1.0, cores / demand)
    bottleneck = min(limits, key=limits.get)  # type: ignore[arg-type]
    if share < 1.0:
        bottleneck = f"cores ({demand:.1f} wanted, {cores} there)"
    x *= share
    return {
        "robot_steps_per_s": x,
        "updates_per_s": x * s.utd,
        "sampled_rows_per_s": x * s.utd * s.batch,
        "bottleneck": bottleneck,
        "limits": limits,
        "cores_wanted": demand,
        "update_time_estimated": estimate,
    }


def learner_fed(c: dict, batch: int, learner: str, robots: int, utd: float) -> dict:
    """What keeps a learner at batch B busy: its top update rate, the actors and the shards that
    rate needs (each shard actor one core of decode, insert and sampling)."""
    t_upd, estimate = update_seconds(c, Setup(1, batch=batch, learner=learner))
    updates = 1.0 / t_upd
    rows = updates / utd
    per_actor = interp_rate(c["actor_robot_steps_per_s"], robots)
    shard_load = (
        rows * (c["codec_s_per_row"] + c["insert_s_per_row"]) + updates * batch * c["sample_s_per_row"]
    )
    return {
        "batch": batch,
        "learner": learner,
        "updates_per_s": updates,
        "sampled_rows_per_s": updates * batch,
        "actors_needed": math.ceil(rows / per_actor),
        "shards_needed": max(1, math.ceil(shard_load / 0.8)),  # each shard at most 80 % busy
        "estimate": estimate,
    }


# --------------------------------------------------------------------------- commands


def calibrate(c: dict, measured: list[dict]) -> dict:
    """Three figures no component timing gives, fitted on the measured single-node W = 1 run
    (bench_scaling): the driver's CPU per chunk (all of its CPU counted per chunk: an upper
    bound, since part of it is a fixed cost), the cores Ray's own services keep busy, and the
    learner's efficiency in the loop (its updates per CPU-second there against an update alone:
    the sampler thread, chunk handling and weight copies share its core). Every other
    configuration is then a prediction; the fitted one is marked in ``check``."""
    singles = [r for r in measured if r["workers"] == 1 and r["rates"] and not r["cluster_utils"]]
    default = [r for r in singles if r.get("chunk_env_steps", c["steps_per_chunk"]) == c["steps_per_chunk"]]
    if not default:
        return c
    base = default[0]
    roles, wall = base["cpu"]["roles"], base["process_wall_s"]
    services = sum(e["cpu_s"] for k, e in roles.items() if k.startswith("ray-"))
    learner_cores = base["cores_busy_by_role"].get("learner", 1.0)
    in_loop = learner_cores / max(base["rates"]["updates_per_s"], 1e-9)  # CPU-seconds per update
    fixed, per_chunk, fitted = _driver_cost(c, base, singles)
    return {
        **c,
        "learner_loop_efficiency": round(c["cpu_update_s"][str(base["batch"])] / in_loop, 3),
        "overhead_cores": round(services / wall, 3),
        "driver_fixed_cores": round(fixed, 4),
        "driver_s_per_chunk": per_chunk,
        "calibrated_from": fitted,
    }


def _driver_cost(c: dict, base: dict, singles: list[dict]) -> tuple[float, float, list[str]]:
    """(fixed cores, seconds per chunk) of the driver: a line through two W = 1 runs with
    different chunk sizes (``bench_scaling --set rollout.steps_per_chunk=...``), else all of the
    one run's driver CPU counted per chunk (an upper bound)."""

    def point(r: dict) -> tuple[float, float]:
        chunk = r.get("chunk_env_steps") or c["steps_per_chunk"]
        robots = r["rates"].get("robots_per_env_step", PHASE0_ROBOTS)
        chunks_per_s = r["rates"]["robot_steps_per_s"] / (chunk * robots)
        return chunks_per_s, r["cores_busy_by_role"].get("driver", 0.0)

    x0, y0 = point(base)
    other = next((r for r in singles if point(r)[0] > 2 * x0), None)
    if other is None:
        return 0.0, y0 / max(x0, 1e-9), [base["name"]]
    x1, y1 = point(other)
    per_chunk = max((y1 - y0) / (x1 - x0), 0.0)
    return max(y0 - per_chunk * x0, 0.0), per_chunk, [base["name"], other["name"]]


def setup_of(r: dict, cores: int) -> Setup:
    return Setup(
        workers=r["workers"],
        nodes=1,
        cores_per_node=cores,
        shards=r["shards"],
        batch=r["batch"],
        learner="gpu" if str(r["learner_device"]).startswith("cuda") else "cpu",
    )


def check(c: dict, measured_path: Path, plot_path: Path | None) -> list[dict]:
    record = json.loads(measured_path.read_text())
    measured = [r for r in record["records"] if r["rates"]]
    c = calibrate(c, measured)
    rows = []
    for r in measured:
        p = predict(c, setup_of(r, record["cores"]))
        m = r["rates"]
        rows.append(
            {
                "name": r["name"] + (" (fitted)" if r["name"] in c.get("calibrated_from", []) else ""),
                "measured_robot_steps_per_s": m["robot_steps_per_s"],
                "predicted_robot_steps_per_s": round(p["robot_steps_per_s"], 1),
                "error_robot_steps": round(p["robot_steps_per_s"] / m["robot_steps_per_s"] - 1, 3),
                "measured_updates_per_s": m["updates_per_s"],
                "predicted_updates_per_s": round(p["updates_per_s"], 2),
                "error_updates": round(p["updates_per_s"] / max(m["updates_per_s"], 1e-9) - 1, 3),
                "bottleneck": p["bottleneck"],
            }
        )
    print(
        "| config | robot-steps/s measured | predicted | error | updates/s measured | predicted | error "
        "| first bottleneck |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['name']} | {row['measured_robot_steps_per_s']:,.0f} | "
            f"{row['predicted_robot_steps_per_s']:,.0f} | {row['error_robot_steps']:+.0%} | "
            f"{row['measured_updates_per_s']:.1f} | {row['predicted_updates_per_s']:.1f} | "
            f"{row['error_updates']:+.0%} | {row['bottleneck']} |"
        )
    if plot_path is not None and rows:
        _plot_check(rows, plot_path)
    return rows


def _plot_check(rows: list[dict], path: Path) -> None:
    """One row per measured configuration: measured and predicted side by side, the ±20 % band
    around the measurement shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 1.2 + 0.45 * len(rows)), sharey=True)
    y = list(range(len(rows)))
    for ax, key, title in zip(
        axes, ("robot_steps_per_s", "updates_per_s"), ("robot-steps/s", "updates/s"), strict=True
    ):
        m = [r[f"measured_{key}"] for r in rows]
        p = [r[f"predicted_{key}"] for r in rows]
        ax.barh(y, [0.4 * v for v in m], left=[0.8 * v for v in m], height=0.6, color="grey", alpha=0.2)
        ax.scatter(m, y, marker="o", color="k", label="measured (band: ±20 %)", zorder=3)
        ax.scatter(p, y, marker="x", color="C1", s=60, label="predicted", zorder=3)
        ax.set(xlim=(0, max(m + p) * 1.25), xlabel=title)
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_yticks(y, [r["name"] for r in rows], fontsize=8)
    axes[0].invert_yaxis()
    fig.suptitle("pipeline model against bench_scaling, this machine", fontsize=10)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def predict_table(
    c: dict, cores_per_node: int, learner: str, batch: int, robots: int, utd: float
) -> list[dict]:
    out = []
    for nodes in (1, 2, 4, 8):
        for w in (1, 2, 4, 8, 14, 16, 32, 64):
            if w + 2 > nodes * cores_per_node:  # an actor a core, the learner and the driver
                continue
            s = Setup(w, nodes, cores_per_node, batch=batch, learner=learner, robots=robots, utd=utd)
            p = predict(c, s)
            out.append({"nodes": nodes, "workers": w, **{k: v for k, v in p.items() if k != "limits"}})
    return out


def learner_terms(rows: list[dict], preset: str = "2x128") -> dict:
    """The group model's terms from bench_learner rows (``--learners 1 2 --threads 1 2``): one
    learner's seconds per update by threads and batch, and t_ar(2), the two-learner rows'
    collective time per update (median over batches and threads)."""
    mine = [r for r in rows if r["preset"] == preset and r["variant"] == "today"]
    update: dict[str, dict[str, float]] = {}
    for r in mine:
        if r["learners"] == 1:
            update.setdefault(str(r["threads"]), {})[str(r["batch"])] = 1.0 / r["updates_per_s"]
    pairs = [r["group_share"] / r["updates_per_s"] for r in mine if r["learners"] == 2]
    if not update or not pairs:
        raise SystemExit(f"--bench needs {preset} rows with learners 1 and 2 (bench_learner --learners 1 2)")
    return {"update_s": update, "allreduce_s": statistics.median(pairs), "preset": preset}


def learner_check(terms: dict, rows: list[dict]) -> list[dict]:
    """The model against every measured (learners, threads, batch) row."""
    out = []
    for r in rows:
        if r["variant"] != "today" or r["preset"] != terms["preset"]:
            continue
        t, _ = group_update_seconds(terms, r["batch"], r["learners"], r["threads"])
        out.append(
            {
                "learners": r["learners"],
                "threads": r["threads"],
                "batch": r["batch"],
                "measured_updates_per_s": round(r["updates_per_s"], 2),
                "predicted_updates_per_s": round(1.0 / t, 2),
                "error": round(r["updates_per_s"] * t - 1.0, 3),
                "fitted": r["learners"] == 1,  # one learner's rows are the table itself
            }
        )
    return out


def learner_predictions(c: dict, batch: int, robots: int, spi: float) -> tuple[list[dict], list[dict]]:
    """(learner cores 1-16 on one node: updates/s and sampled rows/s; robot-steps/s on 1-8 nodes of
    16 cores with the learner group on one node, L learners x 1 thread, at ``spi`` sampled rows
    per inserted row)."""
    terms = c["learner_terms"]
    cores = []
    for learners in (1, 2, 4, 8, 16):
        t, estimate = group_update_seconds(terms, batch, learners, 1)
        cores.append(
            {
                "learners": learners,
                "batch": batch,
                "updates_per_s": 1.0 / t,
                "sampled_rows_per_s": batch / t,
                "extrapolated": estimate,
            }
        )
    nodes = []
    for n, learners in ((1, 1), (1, 2), (2, 4), (4, 8), (8, 8)):
        workers = n * 16 - learners - 4  # the other cores run actors (shards, driver, Ray keep 4)
        setup = Setup(
            workers,
            n,
            16,
            shards=max(2, learners),
            shards_in_learner=False,
            batch=batch,
            robots=robots,
            utd=spi / batch,
            learners=learners,
        )
        p = predict(c, setup)
        nodes.append(
            {
                "nodes": n,
                "learners": learners,
                "workers": workers,
                **{k: v for k, v in p.items() if k != "limits"},
            }
        )
    return cores, nodes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("measure", help="time the components here")
    m.add_argument("--seconds", type=float, default=4.0, help="per timed component")
    m.add_argument("--out", type=Path, required=True)
    for name in ("predict", "check"):
        q = sub.add_parser(name)
        q.add_argument("--components", type=Path, required=True)
        q.add_argument(
            "--gpu-update-ms",
            type=float,
            nargs="*",
            default=None,
            metavar="B=MS",
            help="measured GPU update times, e.g. 256=1.9 1024=2.1 4096=3.0",
        )
    sub.choices["check"].add_argument(
        "--measured", type=Path, required=True, help="bench_scaling's scaling.json"
    )
    sub.choices["check"].add_argument("--plot", type=Path, default=None)
    lg = sub.add_parser("learner", help="the learner-group and thread terms: check and predict")
    lg.add_argument("--bench", type=Path, nargs="+", required=True, help="bench_learner --json files")
    lg.add_argument("--components", type=Path, required=True)
    lg.add_argument("--batch", type=int, default=1024)
    lg.add_argument("--samples-per-insert", type=float, default=64.0)
    lg.add_argument("--robots", type=int, default=PHASE0_ROBOTS)
    lg.add_argument("--json", type=Path, default=None)
    pr = sub.choices["predict"]
    pr.add_argument("--measured", type=Path, default=None, help="calibrate driver and Ray overhead from it")
    pr.add_argument("--cores-per-node", type=int, default=16)
    pr.add_argument("--learner", choices=["cpu", "gpu"], default="gpu")
    pr.add_argument("--batch", type=int, default=1024)
    pr.add_argument(
        "--samples-per-insert",
        type=float,
        default=None,
        help="keep batch x updates-per-transition at this (the recipe's: 256 x 0.25 = 64): a larger "
        "batch then means fewer updates per transition; default: the measured schedule's ratio",
    )
    pr.add_argument("--robots", type=int, default=PHASE0_ROBOTS, help="robots a scene (4: phase 0)")
    pr.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    if args.command == "measure":
        out = measure(args.seconds)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(out, indent=1))
        tmp.replace(args.out)
        print(json.dumps(out, indent=1))
        return 0
    c = json.loads(args.components.read_text())
    if args.command == "learner":
        return _learner_command(c, args)
    for item in args.gpu_update_ms or []:
        b, ms = item.split("=")
        c.setdefault("gpu_update_s", {})[str(int(b))] = float(ms) / 1e3
    if args.command == "check":
        check(c, args.measured, args.plot)
        return 0
    if args.measured is not None:
        c = calibrate(c, [r for r in json.loads(args.measured.read_text())["records"] if r["rates"]])
    utd = c["utd"] if args.samples_per_insert is None else args.samples_per_insert / args.batch
    rows = predict_table(c, args.cores_per_node, args.learner, args.batch, args.robots, utd)
    est = " (GPU update time: an ESTIMATE)" if rows and rows[0]["update_time_estimated"] else ""
    print(
        f"predicted, {args.learner} learner, batch {args.batch}, {utd:.4g} updates per transition, "
        f"{args.robots}-robot scenes, "
        f"{args.cores_per_node} cores a node{est}"
    )
    print("| nodes | W | robot-steps/s | updates/s | sampled rows/s | first bottleneck |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['nodes']} | {r['workers']} | {r['robot_steps_per_s']:,.0f} | {r['updates_per_s']:,.0f} | "
            f"{r['sampled_rows_per_s']:,.0f} | {r['bottleneck']} |"
        )
    spi = args.samples_per_insert
    fed = [
        learner_fed(c, b, lr, args.robots, c["utd"] if spi is None else spi / b)
        for lr in ("cpu", "gpu")
        for b in BATCHES
    ]
    print("\nwhat keeps the learner fed (at the schedule's updates per transition)")
    print("| learner | batch | updates/s | sampled rows/s | actors needed | shard actors needed |")
    print("|---|---|---|---|---|---|")
    for f in fed:
        mark = " (estimate)" if f["estimate"] else ""
        print(
            f"| {f['learner']}{mark} | {f['batch']} | {f['updates_per_s']:,.0f} | "
            f"{f['sampled_rows_per_s']:,.0f} | {f['actors_needed']} | {f['shards_needed']} |"
        )
    if args.json:
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"predicted": rows, "learner_fed": fed, "components": c}, indent=1))
        tmp.replace(args.json)
    return 0


def _learner_command(c: dict, args: argparse.Namespace) -> int:
    rows = [row for path in args.bench for row in json.loads(path.read_text())]
    c = {**c, "learner_terms": learner_terms(rows)}
    checked = learner_check(c["learner_terms"], rows)
    print("| learners | threads | batch | updates/s measured | predicted | error |")
    print("|---|---|---|---|---|---|")
    for r in checked:
        mark = " (the table)" if r["fitted"] else ""
        print(
            f"| {r['learners']} | {r['threads']} | {r['batch']} | {r['measured_updates_per_s']:.1f} | "
            f"{r['predicted_updates_per_s']:.1f}{mark} | {r['error']:+.0%} |"
        )
    cores, nodes = learner_predictions(c, args.batch, args.robots, args.samples_per_insert)
    print(f"\npredicted learner group, batch {args.batch}, one thread a learner, one node")
    print("| learners | updates/s | sampled rows/s | x one learner |")
    print("|---|---|---|---|")
    for r in cores:
        mark = " (extrapolated)" if r["extrapolated"] else ""
        print(
            f"| {r['learners']} | {r['updates_per_s']:,.1f}{mark} | {r['sampled_rows_per_s']:,.0f} | "
            f"{r['updates_per_s'] / cores[0]['updates_per_s']:.2f} |"
        )
    print(
        f"\npredicted CPU cluster, 16-core nodes, {args.samples_per_insert:g} sampled rows per inserted row"
    )
    print("| nodes | learners | actors | robot-steps/s | updates/s | first bottleneck |")
    print("|---|---|---|---|---|---|")
    for r in nodes:
        print(
            f"| {r['nodes']} | {r['learners']} | {r['workers']} | {r['robot_steps_per_s']:,.0f} | "
            f"{r['updates_per_s']:,.1f} | {r['bottleneck']} |"
        )
    if args.json:
        tmp = args.json.with_suffix(".tmp")
        result = {
            "check": checked,
            "learner_cores": cores,
            "cluster": nodes,
            "learner_terms": c["learner_terms"],
        }
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
