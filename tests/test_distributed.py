"""Distributed mode: wire format, actor options, the one sampler, and the same learner as local.

The Ray import boundary is tested in test_boundaries.py."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.config import ResourcesConfig
from rvop_dist.distributed.wire import WireError, decode_batch, encode_batch
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.driver import run
from rvop_dist.types import Batch

from conftest import logged_metrics, random_batch


@settings(max_examples=50, deadline=None)
@given(
    rows=st.integers(0, 300),
    obs_dim=st.integers(1, 200),
    seed=st.integers(0, 2**16),
)
def test_wire_round_trip_is_exact(rows, obs_dim, seed):
    batch = random_batch(rows, obs_dim, seed=seed)
    decoded = decode_batch(encode_batch(batch))
    for name in Batch.FIELDS:
        got, want = getattr(decoded, name), getattr(batch, name)
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)


def test_wire_rejects_bad_chunks():
    data = encode_batch(random_batch(10, 8))
    with pytest.raises(WireError):
        decode_batch(b"PICK" + data[4:])  # unknown magic
    with pytest.raises(WireError):
        decode_batch(data[: len(data) // 2])  # truncated
    bad = random_batch(10, 8)
    bad.policy_version = bad.policy_version.astype(np.float64)  # wrong dtype on the wire
    import msgpack

    from rvop_dist.distributed import wire

    fields = {
        n: [
            np.asarray(getattr(bad, n)).dtype.str,
            list(np.shape(getattr(bad, n))),
            np.ascontiguousarray(getattr(bad, n)).tobytes(),
        ]
        for n in Batch.FIELDS
    }
    forged = wire.MSGPACK_MAGIC + msgpack.packb({"format": "rvop-chunk-1", "rows": 10, "fields": fields})
    with pytest.raises(WireError):
        decode_batch(forged)
    fields["policy_version"] = ["|O", [10], b"\x00" * 80]  # object dtype never gets through
    with pytest.raises(WireError):
        decode_batch(
            wire.MSGPACK_MAGIC + msgpack.packb({"format": "rvop-chunk-1", "rows": 10, "fields": fields})
        )


def test_decoded_copy_is_writable():
    batch = decode_batch(encode_batch(random_batch(5, 4)), copy=True)
    assert all(getattr(batch, n).flags.writeable for n in Batch.FIELDS)


def test_actor_options_per_role():
    from rvop_dist.distributed.ray_backend import actor_options

    rollout = actor_options("rollout", 0, ResourcesConfig())
    assert rollout["num_cpus"] == 1 and rollout["max_restarts"] == -1 and rollout["max_task_retries"] == 0
    replay = actor_options("replay", 1, ResourcesConfig())
    assert replay["num_cpus"] <= 0.1 and replay["max_restarts"] == -1  # each restart reloads its snapshot
    assert "num_gpus" not in actor_options("learner", 0, ResourcesConfig())
    gpu = actor_options(
        "learner", 0, ResourcesConfig(learner_device="cuda:0", learner_resources={"learner": 1})
    )
    assert gpu["num_gpus"] == 1 and gpu["resources"] == {"learner": 1}
    with pytest.raises(ValueError):
        actor_options("critic", 0, ResourcesConfig())


@pytest.mark.ray
def test_shard_actor_sampler_prefetches_and_keeps_partial_answers(ray_local):
    """A shard that refuses does not waste the rows another shard gave: they are held, and that
    shard is charged once, for rows that end up in a batch."""
    from rvop_dist.distributed.actors import ReplayShardActor, shard_actor_sampler
    from rvop_dist.train.shard import RateLimiter

    limiter = RateLimiter(samples_per_insert=1.0, tolerance=0.0, min_size=8)
    shards = [ray_local.remote(ReplayShardActor).remote(100, 4, 2, seed=j, limiter=limiter) for j in range(2)]
    ray_local.get([s.size.remote() for s in shards])  # actors are up
    sampler = shard_actor_sampler(shards, wait_s=5.0)
    assert sampler(8) is None  # empty shards
    ray_local.get(shards[0].add_encoded.remote(encode_batch(random_batch(8, 4, seed=0))))
    for _ in range(3):  # shard 1 is still empty: shard 0's answer is held, not asked again
        assert sampler(8) is None
    assert ray_local.get(shards[0].stats.remote())["sampled"] == 4
    ray_local.get(shards[1].add_encoded.remote(encode_batch(random_batch(8, 4, seed=1))))
    batch = sampler(8)  # 4 rows from each shard; then a prefetch of 4 more is in flight
    assert batch is not None and len(batch) == 8
    # The prefetched request fits the ratio (8 inserted, 8 sampled); the one after it does not.
    assert sampler(8) is not None
    assert sampler(8) is None
    ray_local.get([s.add_encoded.remote(encode_batch(random_batch(8, 4))) for s in shards])
    assert sampler(8) is not None


@pytest.mark.ray
@pytest.mark.parametrize("replay_in_learner", [False, True], ids=["shard-actors", "in-learner"])
def test_local_and_ray_learners_given_the_same_rows_compute_the_same_losses(
    tmp_path, ray_local, tiny_config, replay_in_learner
):
    """The same shards (seeds, rows) behind the local learner and the Ray learner: the same
    batches, so every loss of every train call is equal (one sampler class in every placement)."""
    from rvop_dist.distributed.ray_backend import RayBackend
    from rvop_dist.train.backend import Done
    from rvop_dist.train.shard import RateLimiter

    cfg = tiny_config(tmp_path, f"resources.replay_in_learner={str(replay_in_learner).lower()}")
    obs_dim = cfg.env.obs.obs_dim
    rows = [random_batch(64, obs_dim, seed=k) for k in range(4)]
    limiter = RateLimiter(samples_per_insert=1000.0, tolerance=0.0, min_size=1)

    def losses(backend) -> list[dict[str, float]]:
        shards = [
            backend.replay_shard(
                1000, obs_dim, 2, seed=11 + j, index=j, limiter=limiter, snapshot_dir=tmp_path
            )
            for j in range(2)
        ]
        learner = backend.learner(
            cfg.sac, obs_dim=obs_dim, act_dim=2, device="cpu", seed=3, torch_threads=1, shards=shards
        )
        for k, batch in enumerate(rows):
            shards[k % 2].add(Done(batch)).result()
        out = [learner.train(16, progress=p).result() for p in (0.0, 0.5)]
        return [{k: v for k, v in m.items() if not k.startswith("time/")} for m in out]

    local = losses(LocalBackend())
    backend = RayBackend(cfg.resources)
    try:
        distributed = losses(backend)
    finally:
        backend.shutdown()
    assert ray_local.is_initialized()  # the backend did not stop a Ray it did not start
    assert local[0]["updates"] == local[1]["updates"] == 16
    assert distributed == local


@pytest.mark.ray
def test_two_workers_two_shards_train_with_lag_metrics(tmp_path, ray_local, tiny_config):
    from rvop_dist.distributed.ray_backend import RayBackend

    class HandleKeepingBackend(RayBackend):  # holds every actor handle past the run, as a cycle can
        kept: list = []

        def start_actor(self, role, index, cls, /, *args, **kwargs):
            actor = super().start_actor(role, index, cls, *args, **kwargs)
            self.kept.append(actor)
            return actor

    cfg = tiny_config(tmp_path, "rollout.num_workers=2", "replay.num_shards=2", "train.total_env_steps=600")
    summary = run(cfg, HandleKeepingBackend(cfg.resources))
    # The run ended its 5 actors although handles to them live on: their CPUs are free (ray.kill
    # is asynchronous, so within seconds, not at a garbage collection).
    assert len(HandleKeepingBackend.kept) == 5
    total = ray_local.cluster_resources()["CPU"]
    deadline = time.monotonic() + 20
    while ray_local.available_resources().get("CPU", 0) < total and time.monotonic() < deadline:
        time.sleep(0.2)
    assert ray_local.available_resources().get("CPU", 0) == total
    assert summary.counters.env_steps == 600
    assert all(n > 0 for n in summary.worker_chunks)
    metrics = logged_metrics(tmp_path)
    assert summary.counters.updates == int(summary.counters.robot_transitions * 0.25)
    assert {"lag/policy_min", "lag/policy_mean", "lag/policy_max"} <= set(metrics)
    assert min(value for _, value in metrics["lag/policy_min"]) >= 0
    assert (tmp_path / "checkpoints" / "LATEST").is_file()
    assert len(list((tmp_path / "checkpoints").glob("ckpt-*/replay-*.arrow"))) >= 2


@pytest.mark.ray
def test_replay_in_learner_trains_snapshots_and_resumes(tmp_path, ray_local, tiny_config):
    """Shards inside the learner's process: no shard actor, the same schedule, snapshots with every
    checkpoint, and a resumed run that loads them back (through the learner's replay thread)."""
    from rvop_dist.distributed.ray_backend import RayBackend

    class RecordingBackend(RayBackend):
        def start_actor(self, role, index, cls, /, *args, **kwargs):
            self.roles.append(role)
            return super().start_actor(role, index, cls, *args, **kwargs)

    RecordingBackend.roles = []
    extra = ("resources.replay_in_learner=true", "rollout.num_workers=1", "replay.num_shards=2")
    cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=600")
    summary = run(cfg, RecordingBackend(cfg.resources))
    assert sorted(RecordingBackend.roles) == ["learner", "rollout"]
    assert summary.counters.env_steps == 600
    assert summary.counters.updates == int(summary.counters.robot_transitions * 0.25) > 0
    snapshots = sorted((tmp_path / "checkpoints").glob("ckpt-*/replay-*.arrow"))
    assert {p.name for p in snapshots} == {"replay-0.arrow", "replay-1.arrow"}

    resumed_cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=800")
    resumed = run(resumed_cfg, RayBackend(resumed_cfg.resources), resume=True)
    assert resumed.counters.env_steps == 800
    assert resumed.counters.updates == int(resumed.counters.robot_transitions * 0.25)
