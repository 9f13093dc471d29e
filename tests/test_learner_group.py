"""A learner group's step is the one-learner step on the whole batch (rvop_dist/sac/group.py).

Two learner processes (gloo over localhost), each updating on its half of every batch, must end
with the weights, targets, optimiser moments, temperature and observation statistics of one
learner that updated on the whole batches, to rounding, on every update path.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
from typing import Any

import numpy as np
import pytest

from rvop_dist.config import SACConfig
from rvop_dist.types import Batch

OBS_DIM, ACT_DIM, BATCH, UPDATES = 12, 2, 64, 6

PATHS = {  # every update path: actor each step, delayed actor (critic-only steps), clipping, obs norm
    "plain": {},
    "delay2+clip": {"policy_delay": 2, "grad_clip": 1.0},
    "running-norm+layer-norm": {"obs_norm": "running", "critic_layer_norm": True, "reward_scale": 0.5},
}


def _batches(seed: int = 0) -> list[Batch]:
    rng = np.random.default_rng(seed)

    def one() -> Batch:
        return Batch(
            obs=rng.normal(size=(BATCH, OBS_DIM)).astype(np.float32) * 3 + 1,
            action=rng.uniform(-1, 1, (BATCH, ACT_DIM)).astype(np.float32),
            reward=rng.normal(size=BATCH).astype(np.float32),
            next_obs=rng.normal(size=(BATCH, OBS_DIM)).astype(np.float32) * 3 + 1,
            done=(rng.uniform(size=BATCH) < 0.1).astype(np.float32),
            policy_version=np.zeros(BATCH, np.int64),
        )

    return [one() for _ in range(UPDATES)]


def _state(learner: Any) -> dict[str, np.ndarray]:
    """Every tensor of the learner's state that an update changes, as numpy."""
    out: dict[str, np.ndarray] = {}

    def walk(prefix: str, value: Any) -> None:
        if hasattr(value, "detach"):
            out[prefix] = value.detach().cpu().double().numpy().copy()
        elif isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}/{k}", v)
        elif isinstance(value, list | tuple):
            for i, v in enumerate(value):
                walk(f"{prefix}/{i}", v)

    state = learner.state_dict()
    for key in ("actor", "critic", "critic_target", "log_alpha", "obs_stats"):
        walk(key, state[key])
    for key in ("actor_opt", "critic_opt", "alpha_opt"):  # Adam's moments
        walk(key, state[key]["state"])
    return out


def _share(batch: Batch, rank: int, size: int) -> Batch:
    rows = len(batch.obs) // size
    return Batch(**{f: getattr(batch, f)[rank * rows : (rank + 1) * rows] for f in Batch.FIELDS})


def _member(rank: int, size: int, address: str, settings: dict, results: Any) -> None:
    import torch

    from rvop_dist.sac.group import LearnerGroup
    from rvop_dist.sac.learner import SACLearner

    torch.set_num_threads(1)
    group = LearnerGroup(rank, size, address=address, timeout_s=60)
    try:
        cfg = SACConfig(preset="custom", hidden_sizes=(32, 32), batch_size=BATCH, **settings)
        learner = SACLearner(cfg, obs_dim=OBS_DIM, act_dim=ACT_DIM, seed=3, group=group)
        metrics = [learner.update(_share(b, rank, size)) for b in _batches()]
        results.put((rank, _state(learner), metrics))
    finally:
        group.close()


def _free_address() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.parametrize("path", list(PATHS))
def test_two_learners_on_halves_equal_one_learner_on_the_whole_batch(path: str) -> None:
    import torch

    from rvop_dist.sac.learner import SACLearner

    settings = PATHS[path]
    cfg = SACConfig(preset="custom", hidden_sizes=(32, 32), batch_size=BATCH, **settings)
    alone = SACLearner(cfg, obs_dim=OBS_DIM, act_dim=ACT_DIM, seed=3)
    with torch.random.fork_rng(devices=[]):
        torch.set_num_threads(1)
        reference_metrics = [alone.update(b) for b in _batches()]
    reference = _state(alone)

    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    address = _free_address()
    members = [ctx.Process(target=_member, args=(r, 2, address, settings, results)) for r in range(2)]
    for p in members:
        p.start()
    answers = [results.get(timeout=120) for _ in members]
    got = {rank: (state, metrics) for rank, state, metrics in answers}
    for p in members:
        p.join(timeout=30)
        assert p.exitcode == 0

    for rank in range(2):
        state, metrics = got[rank]
        assert state.keys() == reference.keys()
        for key, want in reference.items():
            np.testing.assert_allclose(state[key], want, rtol=1e-4, atol=2e-6, err_msg=f"rank {rank}: {key}")
        for mine, theirs in zip(metrics, reference_metrics, strict=True):  # losses of the whole batch
            assert mine.keys() == theirs.keys()
            for key in mine:
                assert mine[key] == pytest.approx(theirs[key], rel=1e-4, abs=1e-6), key
    # the learners agree with each other exactly: they applied the same averaged gradients
    for key in reference:
        np.testing.assert_array_equal(got[0][0][key], got[1][0][key], err_msg=key)


# ----------------------------------------------------------------------------- settings and placement


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["resources.learners=2"], r"resources.learners: 2 learners need Ray.*--workers N"),
        (
            ["resources.learners=2", "rollout.num_workers=1", "resources.replay_in_learner=true"],
            r"replay_in_learner hosts the shards in one learner",
        ),
        (
            ["resources.learners=3", "rollout.num_workers=1", "sac.batch_size=256"],
            r"sac.batch_size: 256 rows do not split evenly between 3 learners .* a multiple of 3",
        ),
        (["resources.learners=65", "rollout.num_workers=1"], r"resources.learners"),
    ],
)
def test_a_learner_group_that_cannot_split_the_work_is_refused_with_the_key(overrides, message):
    from rvop_dist.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=message):
        load_config([], overrides)


def test_each_learner_gets_its_own_shards_and_bundle():
    from rvop_dist.config import ResourcesConfig, load_config
    from rvop_dist.distributed.placement import LEARNER_RESOURCE, NodeInfo, make_demand, plan_placement

    cfg = load_config([], ["resources.learners=2", "rollout.num_workers=1", "replay.num_shards=2"])
    assert cfg.total_shards == 4  # replay.num_shards per learner
    gpu = NodeInfo("g" * 56, {"CPU": 8.0, LEARNER_RESOURCE: 1.0})
    resources = ResourcesConfig(learners=2, torch_threads=2, replay_cpus=0.5)
    demand = make_demand(resources, num_workers=2, num_shards=4, nodes=[gpu])
    # the learners share the node's one learner resource
    assert demand.group_bundles[:2] == [{"CPU": 2.0, LEARNER_RESOURCE: 0.5}] * 2
    assert demand.group_bundles[2:] == [{"CPU": 0.5}] * 4
    assert plan_placement([gpu], demand).learner_node == gpu.node_id
    # a user's learner_resources are the group's, shared by its members
    shared = ResourcesConfig(learners=4, learner_resources={"learner": 1})
    named = make_demand(shared, num_workers=0, num_shards=4, nodes=[gpu])
    assert named.group_bundles == [{"CPU": 1.0, LEARNER_RESOURCE: 0.25}] * 4
    assert plan_placement([gpu], named).learner_node == gpu.node_id


# ----------------------------------------------------------------------------- on Ray


def _group_backend(resources):
    """A RayBackend that keeps the learner handle, so a test can look at (or kill) the members."""
    from rvop_dist.distributed.ray_backend import RayBackend

    class Keeping(RayBackend):
        learner_handle = None

        def learner(self, *args, **kwargs):
            Keeping.learner_handle = super().learner(*args, **kwargs)
            return Keeping.learner_handle

    return Keeping(resources)


@pytest.mark.ray
def test_two_learners_train_checkpoint_and_resume_with_identical_weights(tmp_path, ray_local, tiny_config):
    from rvop_dist.train.driver import run

    extra = ("rollout.num_workers=1", "resources.learners=2")
    members_agree: list[bool] = []

    def compare_members(_folder) -> None:  # queued behind the same train calls on every member
        handle = backend.learner_handle
        weights = ray_local.get([a.get_weights.remote() for a in handle.actors])
        first = weights[0].actor_state
        members_agree.append(
            weights[0].version == weights[1].version
            and all(np.array_equal(first[k], weights[1].actor_state[k]) for k in first)
        )

    cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=400", "run.checkpoint_minutes=0.002")
    backend = _group_backend(cfg.resources)
    summary = run(cfg, backend, on_checkpoint=compare_members)
    assert summary.counters.env_steps == 400
    assert summary.counters.updates == int(summary.counters.robot_transitions * 0.25) > 0
    assert members_agree and all(members_agree)
    snapshots = {p.name for p in (tmp_path / "checkpoints").glob("ckpt-*/replay-*.arrow")}
    assert snapshots == {"replay-0.arrow", "replay-1.arrow"}  # one shard per learner

    resumed_cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=500")
    resumed = run(resumed_cfg, _group_backend(cfg.resources), resume=True)
    assert resumed.counters.env_steps == 500
    assert resumed.counters.updates == int(resumed.counters.robot_transitions * 0.25)


@pytest.mark.ray
@pytest.mark.faults
def test_a_lost_learner_stops_the_run_and_keeps_the_last_checkpoint(tmp_path, ray_local, tiny_config):
    """The group cannot step without a member: the run stops with a one-line reason, the last
    checkpoint stays, and a resume goes on from it."""
    import threading
    import time

    from rvop_dist.distributed.ray_backend import LearnerGroupLost
    from rvop_dist.train.checkpoint import latest_checkpoint
    from rvop_dist.train.driver import run

    extra = ("rollout.num_workers=1", "resources.learners=2", "run.checkpoint_minutes=0.002")
    cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=1000000")
    backend = _group_backend(cfg.resources)
    outcome: dict = {}
    written: list = []

    def target() -> None:
        try:
            outcome["summary"] = run(cfg, backend, on_checkpoint=written.append)
        except BaseException as err:
            outcome["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    deadline = time.monotonic() + 180
    while len(written) < 2 and time.monotonic() < deadline and thread.is_alive():
        time.sleep(0.2)
    assert len(written) >= 2, outcome
    backend.kill(backend.learner_handle.actors[1], restart=False)
    thread.join(180)
    assert not thread.is_alive()
    err = outcome.get("error")
    assert isinstance(err, LearnerGroupLost), outcome
    assert "learner 1" in str(err) and "--resume" in str(err)
    kept = latest_checkpoint(tmp_path)
    assert kept in written

    resumed_cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=" + str(_env_steps(kept) + 200))
    resumed = run(resumed_cfg, _group_backend(cfg.resources), resume=True)
    assert resumed.counters.env_steps == _env_steps(kept) + 200


def _env_steps(checkpoint) -> int:
    """ckpt-<updates>-<env steps>: the env steps a checkpoint folder holds."""
    return int(checkpoint.name.split("-")[2])
