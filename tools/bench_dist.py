"""Benchmark the distributed mode against the local loop (one run, table or --json).

Measures, on this machine:
* env throughput (robot-steps/s): the local loop's ``RolloutWorker.collect`` in-process vs Ray
  with 1 and 2 rollout actors (chunks routed actor -> replay shard, <= k in flight per actor);
* learner updates/s alone (in-process) vs the learner actor while 2 rollout actors run;
* bytes per robot-transition on the wire, encode+decode time per chunk;
* weight-broadcast latency (learner get_weights -> all workers have set_weights);
* policy lag from a short full Ray training run;
* ``--loop``: the training loop with 1 rollout actor on 2 CPUs (curriculum phase 0, the CPU recipe):
  learner updates/s alone (its actor, a filled shard, no rollouts) against the same learner inside
  the real driver loop; CPU utilisation of the rollout, learner, shard and driver processes; and the
  fraction of the time the learner had no train call queued, a worker was held back because the
  learner was behind, and the learner waited for samples. ``--loop --replay-in-learner`` measures
  the loaded loop twice in one run, with the shard as its own actor and inside the learner's
  process (``resources.replay_in_learner``), and prints the ratio. ``--loop --idle-eval training``
  measures it again with the rollout actor evaluating in its held time (``train.idle_eval_scenes``):
  the learner's updates/s with and without, and the cores busy. ``--loop --variant 'KEY=VALUE ...'``
  (repeatable) measures solo and loaded again with other settings, e.g. ``sac.policy_delay=2``, and
  prints each against the base run's.

Usage: ``.venv/bin/python tools/bench_dist.py [--seconds 8] [--scene 2-2] [--json]``,
``.venv/bin/python tools/bench_dist.py --loop [--loop-seconds 30] [--replay-in-learner]
[--idle-eval SCENES] [--variant 'KEY=VALUE ...']``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from rvop_dist.config import load_config
from rvop_dist.distributed.wire import decode_batch, encode_batch
from rvop_dist.train.learner_loop import LearnerLoop
from rvop_dist.train.rollout import RolloutWorker
from rvop_dist.train.sampler import LocalSource, ShardSampler
from rvop_dist.train.shard import RateLimiter, ReplayShard

REPO = Path(__file__).resolve().parents[1]
LOOP_CONFIGS = [str(REPO / "configs" / "curriculum.yaml"), str(REPO / "configs" / "train_cpu.yaml")]
UNLIMITED = RateLimiter(samples_per_insert=1e12, tolerance=0.0, min_size=1)  # benchmarks sample freely


def config(scene: str, run_dir: str, *extra: str):
    return load_config(
        [],
        [
            f"env.scene={scene}",
            "sac.preset=custom",
            "sac.hidden_sizes=[64,64]",
            "sac.batch_size=128",
            "train.warmup_env_steps=0",
            "run.progress=false",
            f"run.run_dir={run_dir}",
            *extra,
        ],
    )


def local_env_rate(cfg, seconds: float) -> float:
    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0, gamma=cfg.sac.gamma)
    learner = LearnerLoop(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2)
    worker.set_weights(learner.get_weights())
    worker.collect(10)
    rows, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        rows += len(worker.collect(cfg.rollout.steps_per_chunk, env_steps_so_far=10**6)[0])
    return rows / (time.perf_counter() - start)


def local_learner_rate(cfg, seconds: float) -> float:
    shard = ReplayShard(100_000, cfg.env.obs.obs_dim, 2, seed=0)
    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0, gamma=cfg.sac.gamma)
    shard.add(worker.collect(200)[0])
    learner = LearnerLoop(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2)
    learner.set_sampler(ShardSampler([LocalSource(shard)]))
    learner.train(5)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        done += int(learner.train(20)["updates"])
    return done / (time.perf_counter() - start)


def wire_numbers(cfg) -> dict[str, float]:
    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0, gamma=cfg.sac.gamma)
    batch = worker.collect(cfg.rollout.steps_per_chunk)[0]
    out: dict[str, float] = {"chunk_rows": len(batch)}
    data = encode_batch(batch)
    start = time.perf_counter()
    for _ in range(50):
        decode_batch(encode_batch(batch))
    out["msgpack_bytes_per_transition"] = len(data) / len(batch)
    out["msgpack_codec_us_per_chunk"] = (time.perf_counter() - start) / 50 * 1e6
    return out


def ray_numbers(cfg, seconds: float) -> dict[str, float]:
    from rvop_dist.distributed.ray_backend import RayBackend

    backend = RayBackend(cfg.resources)
    out: dict[str, float] = {}
    try:
        obs_dim = cfg.env.obs.obs_dim
        workers = [
            backend.rollout_worker(
                cfg.env, cfg.train, cfg.sac.network_sizes, seed=0, gamma=cfg.sac.gamma, worker_id=i
            )
            for i in range(2)
        ]
        shard = backend.replay_shard(
            200_000, obs_dim, 2, seed=0, index=0, limiter=UNLIMITED, snapshot_dir=Path(cfg.run.run_dir)
        )
        learner = backend.learner(
            cfg.sac,
            obs_dim=obs_dim,
            act_dim=2,
            device="cpu",
            seed=0,
            torch_threads=1,
            shards=[shard],
        )
        weights = learner.get_weights()
        for w in workers:
            w.set_weights(weights).result()
        for w in workers:
            w.collect(10, env_steps_so_far=0)[1].result()  # warm

        def env_rate(active: list, train: bool) -> tuple[float, float]:
            inflight, rows, updates = {}, 0, 0
            train_call = learner.train(20, progress=0.0) if train else None
            start = time.perf_counter()
            for w in active:
                for _ in range(cfg.rollout.max_chunks_in_flight):
                    b, s = w.collect(cfg.rollout.steps_per_chunk, env_steps_so_far=10**6)
                    inflight[s] = (w, shard.add(b))
            while time.perf_counter() - start < seconds:
                for ref in backend.wait(list(inflight), timeout=1.0):
                    w, add = inflight.pop(ref)
                    rows += ref.result().robot_transitions
                    add.result()
                    b, s = w.collect(cfg.rollout.steps_per_chunk, env_steps_so_far=10**6)
                    inflight[s] = (w, shard.add(b))
                if train_call is not None and backend.wait([train_call], timeout=0):
                    updates += int(train_call.result()["updates"])
                    train_call = learner.train(20, progress=0.0)
            elapsed = time.perf_counter() - start
            for ref in inflight:
                ref.result()
            if train_call is not None:
                updates += int(train_call.result()["updates"])
            return rows / elapsed, updates / elapsed

        out["ray_1_actor_robot_steps_per_s"] = env_rate(workers[:1], False)[0]
        out["ray_2_actors_robot_steps_per_s"] = env_rate(workers, False)[0]
        rate, updates = env_rate(workers, True)
        out["ray_2_actors_while_training_robot_steps_per_s"] = rate
        out["learner_updates_per_s_while_2_actors_run"] = updates
        latencies = []
        for _ in range(10):
            start = time.perf_counter()
            weights = learner.get_weights()
            for f in [w.set_weights(weights) for w in workers]:
                f.result()
            latencies.append(time.perf_counter() - start)
        out["weight_broadcast_ms_median"] = float(np.median(latencies) * 1e3)
    finally:
        backend.shutdown()
    return out


def lag_numbers(scene: str) -> dict[str, float]:
    from rvop_dist.distributed.ray_backend import RayBackend
    from rvop_dist.train.driver import run

    with tempfile.TemporaryDirectory() as run_dir:
        cfg = config(
            scene,
            run_dir,
            "rollout.num_workers=2",
            "train.total_env_steps=1500",
            "train.warmup_env_steps=300",
            "train.update_after_env_steps=300",
        )
        summary = run(cfg, RayBackend(cfg.resources))
    m = summary.last_metrics
    return {
        k.replace("lag/", "lag_"): m[k]
        for k in ("lag/policy_min", "lag/policy_mean", "lag/policy_max")
        if k in m
    }


# --------------------------------------------------------------------------- the loop under load


class _PidRecordingBackend:
    """A RayBackend that remembers each actor's process id by role (for CPU utilisation)."""

    def __new__(cls, *args, **kwargs):
        import os

        import ray

        from rvop_dist.distributed.ray_backend import RayBackend

        class _Recording(RayBackend):
            def __init__(self, *a, **kw):
                super().__init__(*a, **kw)
                self.pids: dict[str, list[int]] = {}

            def start_actor(self, role, index, actor_cls, /, *a, **kw):
                actor = super().start_actor(role, index, actor_cls, *a, **kw)
                pid = ray.get(actor.__ray_call__.remote(lambda _self: os.getpid()))
                self.pids.setdefault(role, []).append(pid)
                return actor

        return _Recording(*args, **kwargs)


def _cpu_seconds(pids: list[int]) -> float:
    import psutil

    total = 0.0
    for pid in pids:
        times = psutil.Process(pid).cpu_times()
        total += times.user + times.system
    return total


def loop_config(paths: list[str], run_dir: str, *extra: str):
    return load_config(
        paths,
        [
            "rollout.num_workers=1",
            "train.warmup_env_steps=200",
            "train.update_after_env_steps=200",
            "run.progress=false",
            "run.log_every_seconds=5",
            "run.checkpoint_minutes=1000",
            f"run.run_dir={run_dir}",
            *extra,
        ],
    )


def solo_learner_numbers(cfg, seconds: float) -> dict[str, float]:
    """The learner actor alone: a filled shard, no rollout actor, train calls queued 2 deep."""
    from rvop_dist.train.backend import Done

    worker = RolloutWorker(cfg.env, cfg.train, cfg.sac.network_sizes, seed=0, gamma=cfg.sac.gamma)
    data = worker.collect(400)[0]  # warm-up steps: random actions
    backend = _PidRecordingBackend(cfg.resources, num_cpus=2)
    try:
        obs_dim = cfg.env.obs.obs_dim
        shard = backend.replay_shard(
            200_000, obs_dim, 2, seed=0, index=0, limiter=UNLIMITED, snapshot_dir=Path(cfg.run.run_dir)
        )
        learner = backend.learner(
            cfg.sac,
            obs_dim=obs_dim,
            act_dim=2,
            device="cpu",
            seed=0,
            torch_threads=1,
            shards=[shard],
        )
        shard.add(Done(data)).result()  # after the learner: a replay_in_learner shard lives in it
        learner.train(20, progress=0.0).result()
        calls = [learner.train(64, progress=0.0), learner.train(64, progress=0.0)]
        cpu_before = {role: _cpu_seconds(backend.pids.get(role, [])) for role in ("learner", "replay")}
        done, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            done += int(calls.pop(0).result()["updates"])
            calls.append(learner.train(64, progress=0.0))
        elapsed = time.perf_counter() - start
        cpu = {role: _cpu_seconds(backend.pids.get(role, [])) - cpu_before[role] for role in cpu_before}
    finally:
        backend.shutdown()
    return {
        "loop_learner_solo_updates_per_s": done / elapsed,
        "loop_cpu_learner_solo": cpu["learner"] / elapsed,
        "loop_learner_cpu_ms_per_update_solo": cpu["learner"] / done * 1e3,
        "loop_replay_cpu_ms_per_update_solo": cpu["replay"] / done * 1e3,
    }


def loaded_loop_numbers(cfg, seconds: float, settle: float) -> dict[str, float]:
    """The real driver loop (Components, TrainingLoop, Bookkeeping) with 1 rollout actor; counters and
    process CPU times sampled over ``seconds`` once the learner has been training for ``settle`` s."""
    import threading

    from rvop_dist.train.driver import Bookkeeping, Components, TrainingLoop

    backend = _PidRecordingBackend(cfg.resources, num_cpus=2, num_workers=1, num_shards=cfg.replay.num_shards)
    stop = threading.Event()
    try:
        run_dir = Path(cfg.run.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        parts = Components.start(cfg, backend, run_dir)
        book = Bookkeeping(cfg, run_dir, parts, failures=backend.failures)
        book.open_sinks()
        loop = TrainingLoop(cfg, backend, parts, book, stop=stop)

        def target() -> None:
            try:
                loop.run()
            except KeyboardInterrupt:
                pass

        thread = threading.Thread(target=target, daemon=True)
        thread.start()
        deadline = time.monotonic() + 120
        while book.counters.updates == 0 and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(settle)
        import os

        roles = {
            "rollout": backend.pids["rollout"],
            "learner": backend.pids["learner"],
            "replay": backend.pids.get("replay", []),  # none when the shards live in the learner
            "driver": [os.getpid()],
        }

        def snapshot() -> dict[str, float]:
            c = book.counters
            snap = {
                "t": time.monotonic(),
                "updates": c.updates,
                "rows": c.robot_transitions,
                **book.metrics.pace,
            }
            snap.update({f"cpu_{role}": _cpu_seconds(pids) for role, pids in roles.items()})
            return snap

        first = snapshot()
        time.sleep(seconds)
        last = snapshot()
        stop.set()
        thread.join(60)
        book.close(None)  # a benchmark: no final checkpoint
    finally:
        stop.set()
        backend.shutdown()
    wall = last["t"] - first["t"]
    updates, rows = last["updates"] - first["updates"], last["rows"] - first["rows"]
    out = {
        "loop_learner_loaded_updates_per_s": updates / wall,
        "loop_robot_steps_per_s": rows / wall,
        "loop_updates_per_transition": updates / max(1, rows),
    }
    for role in roles:
        out[f"loop_cpu_{role}"] = (last[f"cpu_{role}"] - first[f"cpu_{role}"]) / wall
    out["loop_cores_busy"] = sum(out[f"loop_cpu_{role}"] for role in roles)  # of the machine's 2
    for role in ("learner", "replay"):
        cpu = last[f"cpu_{role}"] - first[f"cpu_{role}"]
        out[f"loop_{role}_cpu_ms_per_update_loaded"] = cpu / max(1, updates) * 1e3
    pace = ("time/learner_idle_s", "time/rollout_held_s", "time/learner_sample_wait_s", "time/idle_eval_s")
    for key in pace:
        out["loop_" + key[len("time/") : -len("_s")] + "_fraction"] = (last[key] - first[key]) / wall
    return out


def loop_numbers(
    paths: list[str],
    seconds: float,
    *,
    compare_replay_in_learner: bool = False,
    idle_eval_scenes: str = "",
    variants: tuple[str, ...] = (),
) -> dict[str, float]:
    cfg = loop_config(paths, tempfile.mkdtemp())
    out = solo_learner_numbers(cfg, min(seconds, 20.0))
    out.update(loaded_loop_numbers(cfg, seconds, settle=5.0))
    out["loop_learner_loaded_vs_solo"] = (
        out["loop_learner_loaded_updates_per_s"] / out["loop_learner_solo_updates_per_s"]
    )
    if compare_replay_in_learner:
        hosted_cfg = loop_config(paths, tempfile.mkdtemp(), "resources.replay_in_learner=true")
        hosted = loaded_loop_numbers(hosted_cfg, seconds, settle=5.0)
        out.update({key.replace("loop_", "loop_hosted_", 1): value for key, value in hosted.items()})
        out["loop_hosted_learner_loaded_vs_solo"] = (
            hosted["loop_learner_loaded_updates_per_s"] / out["loop_learner_solo_updates_per_s"]
        )
        out["loop_hosted_vs_actor_updates_per_s"] = (
            hosted["loop_learner_loaded_updates_per_s"] / out["loop_learner_loaded_updates_per_s"]
        )
    if idle_eval_scenes:
        eval_cfg = loop_config(paths, tempfile.mkdtemp(), f"train.idle_eval_scenes={idle_eval_scenes}")
        evaluated = loaded_loop_numbers(eval_cfg, seconds, settle=5.0)
        out.update({key.replace("loop_", "loop_idle_eval_", 1): value for key, value in evaluated.items()})
        out["loop_idle_eval_vs_off_updates_per_s"] = (
            evaluated["loop_learner_loaded_updates_per_s"] / out["loop_learner_loaded_updates_per_s"]
        )
    for index, variant in enumerate(variants, start=1):
        # the same loop with other settings (space-separated KEY=VALUE), solo and loaded, in this run
        var_cfg = loop_config(paths, tempfile.mkdtemp(), *variant.split())
        var = solo_learner_numbers(var_cfg, min(seconds, 20.0))
        var.update(loaded_loop_numbers(var_cfg, seconds, settle=5.0))
        tag = f"loop_variant{index}_"
        out.update({key.replace("loop_", tag, 1): value for key, value in var.items()})
        solo, loaded = var["loop_learner_solo_updates_per_s"], var["loop_learner_loaded_updates_per_s"]
        out[f"{tag}learner_loaded_vs_solo"] = loaded / solo
        out[f"{tag}solo_vs_base_solo"] = solo / out["loop_learner_solo_updates_per_s"]
        out[f"{tag}loaded_vs_base_loaded"] = loaded / out["loop_learner_loaded_updates_per_s"]
        print(f"variant {index}: {variant}", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="per throughput measurement")
    parser.add_argument("--scene", default="2-2")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--loop",
        action="store_true",
        help="only the 1-worker training loop (solo vs loaded learner, CPU, waits)",
    )
    parser.add_argument(
        "--loop-config",
        action="append",
        default=None,
        help="config files of the --loop run (default: curriculum.yaml + train_cpu.yaml)",
    )
    parser.add_argument("--loop-seconds", type=float, default=30.0, help="measured window of --loop")
    parser.add_argument(
        "--replay-in-learner",
        action="store_true",
        help="with --loop: measure the loop again with the shard inside the learner's process",
    )
    parser.add_argument(
        "--idle-eval",
        default="",
        metavar="SCENES",
        help="with --loop: measure the loop again with train.idle_eval_scenes=SCENES (e.g. training)",
    )
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="'KEY=VALUE ...'",
        help="with --loop: measure the loop (solo and loaded) again with these settings; repeatable",
    )
    args = parser.parse_args()
    if args.variant and not args.loop:
        parser.error("--variant needs --loop")
    if args.loop:
        results = loop_numbers(
            args.loop_config or LOOP_CONFIGS,
            args.loop_seconds,
            compare_replay_in_learner=args.replay_in_learner,
            idle_eval_scenes=args.idle_eval,
            variants=tuple(args.variant),
        )
        _print(results, args.json)
        return
    cfg = config(args.scene, tempfile.mkdtemp())
    results: dict[str, float] = {"local_robot_steps_per_s": local_env_rate(cfg, args.seconds)}
    results["learner_updates_per_s_alone"] = local_learner_rate(cfg, args.seconds)
    results.update(wire_numbers(cfg))
    results.update(ray_numbers(cfg, args.seconds))
    results["ray_1_actor_vs_local"] = (
        results["ray_1_actor_robot_steps_per_s"] / results["local_robot_steps_per_s"]
    )
    import ray

    if ray.is_initialized():
        ray.shutdown()
    results.update(lag_numbers(args.scene))
    _print(results, args.json)


def _print(results: dict[str, float], as_json: bool) -> None:
    if as_json:
        print(json.dumps(results, indent=2))
        return
    print(f"{'measure':48s} value")
    for key, value in results.items():
        print(f"{key:48s} {value:12.3f}")


if __name__ == "__main__":
    main()
