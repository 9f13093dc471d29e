"""Benchmark the distributed mode against the local loop (one run, table or --json).

Measures, on this machine:
* env throughput (robot-steps/s): the local loop's ``RolloutWorker.collect`` in-process vs Ray
  with 1 and 2 rollout actors (chunks routed actor -> replay shard, <= k in flight per actor);
* learner updates/s alone (in-process) vs the learner actor while 2 rollout actors run;
* bytes per robot-transition on the wire (msgpack and Arrow), encode+decode time per chunk;
* weight-broadcast latency (learner get_weights -> all workers have set_weights);
* policy lag from a short full Ray training run.

Usage: ``.venv/bin/python tools/bench_dist.py [--seconds 8] [--scene 2-2] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from rvop_dist.config import load_config
from rvop_dist.distributed.wire import decode_batch, encode_batch
from rvop_dist.train.learner_loop import LearnerLoop, shard_sampler
from rvop_dist.train.shard import ReplayShard
from rvop_dist.train.rollout import RolloutWorker


def config(scene: str, run_dir: str, *extra: str):
    return load_config([], [f"env.scene={scene}", "sac.preset=custom", "sac.hidden_sizes=[64,64]",
                            "sac.batch_size=128", "train.warmup_env_steps=0", "run.progress=false",
                            f"run.run_dir={run_dir}", *extra])


def local_env_rate(cfg, seconds: float) -> float:
    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0)
    learner = LearnerLoop(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2)
    worker.set_weights(learner.get_weights())
    worker.collect(10)
    rows, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        rows += len(worker.collect(cfg.rollout.steps_per_chunk, env_steps_so_far=10**6)[0])
    return rows / (time.perf_counter() - start)


def local_learner_rate(cfg, seconds: float) -> float:
    shard = ReplayShard(100_000, cfg.env.obs.obs_dim, 2, seed=0)
    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0)
    shard.add(worker.collect(200)[0])
    learner = LearnerLoop(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2)
    learner.set_sampler(shard_sampler([shard]))
    learner.train(5)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        done += int(learner.train(20)["updates"])
    return done / (time.perf_counter() - start)


def wire_numbers(cfg) -> dict[str, float]:
    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0)
    batch = worker.collect(cfg.rollout.steps_per_chunk)[0]
    out: dict[str, float] = {"chunk_rows": len(batch)}
    for fmt in ("msgpack", "arrow"):
        data = encode_batch(batch, fmt)
        start = time.perf_counter()
        for _ in range(50):
            decode_batch(encode_batch(batch, fmt))
        out[f"{fmt}_bytes_per_transition"] = len(data) / len(batch)
        out[f"{fmt}_codec_us_per_chunk"] = (time.perf_counter() - start) / 50 * 1e6
    return out


def ray_numbers(cfg, seconds: float) -> dict[str, float]:
    import ray

    from rvop_dist.distributed.ray_backend import RayBackend

    backend = RayBackend(cfg.resources)
    out: dict[str, float] = {}
    try:
        obs_dim = cfg.env.obs.obs_dim
        workers = [backend.spawn(RolloutWorker, cfg.env, cfg.train, cfg.sac.network_sizes, seed=0, worker_id=i,
                                 role="rollout", index=i) for i in range(2)]
        shard = backend.spawn(ReplayShard, 200_000, obs_dim, 2, seed=0, role="replay", index=0)
        learner = backend.spawn(LearnerLoop, cfg.sac, obs_dim=obs_dim, act_dim=2, role="learner")
        ray.get(learner.call("connect_shards", [shard]))
        weights = learner.call("get_weights")
        ray.get([w.call("set_weights", weights) for w in workers])
        ray.get([w.call("collect", 10, num_returns=2)[1] for w in workers])  # warm

        def env_rate(active: list, train: bool) -> tuple[float, float]:
            inflight, rows, updates = {}, 0, 0
            train_ref = learner.call("train", 20) if train else None
            start = time.perf_counter()
            for w in active:
                for _ in range(cfg.rollout.max_chunks_in_flight):
                    b, s = w.call("collect", cfg.rollout.steps_per_chunk, env_steps_so_far=10**6, num_returns=2)
                    inflight[s] = (w, shard.call("add", b))
            while time.perf_counter() - start < seconds:
                done, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
                for ref in done:
                    w, add = inflight.pop(ref)
                    rows += ray.get(ref).robot_transitions
                    ray.get(add)
                    b, s = w.call("collect", cfg.rollout.steps_per_chunk, env_steps_so_far=10**6, num_returns=2)
                    inflight[s] = (w, shard.call("add", b))
                if train_ref is not None and ray.wait([train_ref], timeout=0)[0]:
                    updates += int(ray.get(train_ref)["updates"])
                    train_ref = learner.call("train", 20)
            elapsed = time.perf_counter() - start
            ray.get(list(inflight))
            if train_ref is not None:
                updates += int(ray.get(train_ref)["updates"])
            return rows / elapsed, updates / elapsed

        out["ray_1_actor_robot_steps_per_s"] = env_rate(workers[:1], False)[0]
        out["ray_2_actors_robot_steps_per_s"] = env_rate(workers, False)[0]
        rate, updates = env_rate(workers, True)
        out["ray_2_actors_while_training_robot_steps_per_s"] = rate
        out["learner_updates_per_s_while_2_actors_run"] = updates
        latencies = []
        for _ in range(10):
            start = time.perf_counter()
            ref = learner.call("get_weights")
            ray.get([w.call("set_weights", ref) for w in workers])
            latencies.append(time.perf_counter() - start)
        out["weight_broadcast_ms_median"] = float(np.median(latencies) * 1e3)
    finally:
        backend.shutdown()
    return out


def lag_numbers(scene: str) -> dict[str, float]:
    from rvop_dist.distributed.ray_backend import RayBackend
    from rvop_dist.train.driver import run

    with tempfile.TemporaryDirectory() as run_dir:
        cfg = config(scene, run_dir, "rollout.num_workers=2", "train.total_env_steps=1500",
                     "train.warmup_env_steps=300", "train.update_after_env_steps=300", "replay.samples_per_insert=32")
        summary = run(cfg, RayBackend(cfg.resources))
    m = summary.last_metrics
    return {k.replace("lag/", "lag_"): m[k] for k in ("lag/policy_min", "lag/policy_mean", "lag/policy_max") if k in m}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="per throughput measurement")
    parser.add_argument("--scene", default="2-2")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cfg = config(args.scene, tempfile.mkdtemp())
    results: dict[str, float] = {"local_robot_steps_per_s": local_env_rate(cfg, args.seconds)}
    results["learner_updates_per_s_alone"] = local_learner_rate(cfg, args.seconds)
    results.update(wire_numbers(cfg))
    results.update(ray_numbers(cfg, args.seconds))
    results["ray_1_actor_vs_local"] = results["ray_1_actor_robot_steps_per_s"] / results["local_robot_steps_per_s"]
    import ray

    if ray.is_initialized():
        ray.shutdown()
    results.update(lag_numbers(args.scene))
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"{'measure':48s} value")
    for key, value in results.items():
        print(f"{key:48s} {value:12.3f}")


if __name__ == "__main__":
    main()
