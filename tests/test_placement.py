"""Placement: pure planning (no Ray), then a 3-node cluster on this machine (``ray`` marker)."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.config import ResourcesConfig
from rvop_dist.distributed.placement import (
    HEAD_MARKER,
    LEARNER_RESOURCE,
    NodeInfo,
    PlacementError,
    assign_rollouts,
    make_demand,
    plan_placement,
)

HEAD = NodeInfo("h" * 56, {"CPU": 2.0, HEAD_MARKER: 1.0})
W1 = NodeInfo("a" * 56, {"CPU": 4.0})
W2 = NodeInfo("b" * 56, {"CPU": 4.0})
GPU = NodeInfo("g" * 56, {"CPU": 4.0, "GPU": 1.0, LEARNER_RESOURCE: 1.0})


def _plan(nodes, workers, shards=2, **cfg):
    demand = make_demand(ResourcesConfig(**cfg), num_workers=workers, num_shards=shards, nodes=nodes)
    return demand, plan_placement(nodes, demand)


# --------------------------------------------------------------------------- pure planning


def test_learner_group_goes_to_learner_node_and_rollouts_avoid_head():
    demand, plan = _plan([HEAD, W1, W2, GPU], workers=8, learner_device="cuda")
    assert plan.learner_node == GPU.node_id
    assert demand.learner_bundle == {"CPU": 1.0, "GPU": 1.0, LEARNER_RESOURCE: 1.0}
    assert HEAD.node_id not in plan.rollout_nodes
    # free CPUs 4, 4 and 4 - 1 (learner group): each actor goes to the node with the most left
    assert plan.rollout_nodes.count(W1.node_id) == 3 and plan.rollout_nodes.count(W2.node_id) == 3
    assert plan.rollout_nodes.count(GPU.node_id) == 2


def test_without_learner_node_the_group_is_pinned_to_the_head():
    demand, plan = _plan([HEAD, W1], workers=4)
    assert plan.learner_node == HEAD.node_id
    assert HEAD_MARKER in demand.learner_bundle and LEARNER_RESOURCE not in demand.learner_bundle
    assert set(plan.rollout_nodes) == {W1.node_id}


def test_rollouts_spill_onto_head_only_when_workers_are_full():
    _, plan = _plan([HEAD, W1], workers=4)  # the head keeps 2 - 1 (learner group) = 1 CPU
    assert set(plan.rollout_nodes) == {W1.node_id}
    _, plan = _plan([NodeInfo(HEAD.node_id, {"CPU": 4.0, HEAD_MARKER: 1.0}), W1], workers=6)
    assert plan.rollout_nodes.count(W1.node_id) == 4 and plan.rollout_nodes.count(HEAD.node_id) == 2


def test_single_node_cluster_puts_everything_on_the_head():
    head = NodeInfo(HEAD.node_id, {"CPU": 8.0, HEAD_MARKER: 1.0})
    _, plan = _plan([head], workers=6, shards=1)
    assert plan.learner_node == head.node_id and set(plan.rollout_nodes) == {head.node_id}


def test_too_many_workers_fails_with_cpus_needed_vs_available():
    with pytest.raises(PlacementError) as err:
        _plan([HEAD, W1, W2], workers=20)
    text = str(err.value)
    assert "20 rollout actors" in text and "21 CPU needed, cluster has 10" in text


def test_missing_gpu_and_learner_resource_are_named():
    with pytest.raises(PlacementError) as err:
        _plan([HEAD, W1], workers=1, learner_device="cuda", learner_resources={"learner": 1})
    assert "1 GPU needed, cluster has 0" in str(err.value)
    assert "1 learner needed, cluster has 0" in str(err.value)


def test_fragmented_cpus_fail_with_room_count():
    # 2 + 2 + 2 = 6 CPUs in total is enough for the sum, but 1.5-CPU rollouts fit only once per node
    nodes = [HEAD, NodeInfo("c" * 56, {"CPU": 2.0}), NodeInfo("d" * 56, {"CPU": 2.0})]
    with pytest.raises(PlacementError, match=r"room for 2 after the learner group"):
        _plan(nodes, workers=3, shards=1, rollout_cpus=1.5)


def test_learner_group_must_fit_on_one_node():
    nodes = [NodeInfo(HEAD.node_id, {"CPU": 1.0, HEAD_MARKER: 1.0}), NodeInfo("c" * 56, {"CPU": 1.0})]
    with pytest.raises(PlacementError, match="no single node can hold the learner group"):
        _plan(nodes, workers=0, shards=4, replay_cpus=0.1)


def test_zero_replay_cpus_share_the_learner_bundle():
    demand, _ = _plan([HEAD, W1], workers=1, shards=3, replay_cpus=0.0)
    assert len(demand.group_bundles) == 1


node_strategy = st.lists(st.integers(0, 8), min_size=1, max_size=6)


@settings(max_examples=50, deadline=None)
@given(
    worker_cpus=node_strategy,
    head_cpus=st.integers(0, 8),
    workers=st.integers(0, 40),
    rollout_cpus=st.sampled_from([0.5, 1.0, 2.0]),
)
def test_assignment_never_oversubscribes_and_prefers_workers(worker_cpus, head_cpus, workers, rollout_cpus):
    head = NodeInfo("h" * 56, {"CPU": float(head_cpus), HEAD_MARKER: 1.0})
    nodes = [head] + [NodeInfo(f"{i:056x}", {"CPU": float(c)}) for i, c in enumerate(worker_cpus)]
    cfg = ResourcesConfig(rollout_cpus=rollout_cpus)
    demand = make_demand(cfg, num_workers=workers, num_shards=1, nodes=nodes)
    learner_node = head.node_id if head_cpus >= 2 else nodes[-1].node_id
    free = {n.node_id: n.cpus for n in nodes}
    free[learner_node] -= demand.group_total["CPU"]
    capacity = sum(int(max(f, 0) // rollout_cpus) for f in free.values())
    try:
        out = assign_rollouts(nodes, demand, learner_node=learner_node)
    except PlacementError:
        assert workers > capacity
        return
    assert len(out) == workers <= capacity
    for nid in set(out):
        assert out.count(nid) * rollout_cpus <= free[nid] + 1e-9
    worker_room = sum(int(max(free[n.node_id], 0) // rollout_cpus) for n in nodes[1:])
    assert out.count(head.node_id) == max(0, workers - worker_room)


# --------------------------------------------------------------------------- on a Ray cluster


@pytest.fixture(scope="module")
def three_nodes():
    """head (1 CPU) + plain worker (2 CPU) + learner worker (3 CPU, ``learner: 1``)."""
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        plain = cluster.add_node(num_cpus=2)
        learner = cluster.add_node(num_cpus=3, resources={LEARNER_RESOURCE: 1})
        ray.init(address=cluster.address)
        cluster.wait_for_nodes()
        yield {
            "address": cluster.address,
            "head": cluster.head_node.node_id,
            "plain": plain.node_id,
            "learner": learner.node_id,
        }
    finally:
        ray.shutdown()
        cluster.shutdown()


def _probe_class():
    import ray

    @ray.remote
    class Probe:
        def node_id(self) -> str:
            return ray.get_runtime_context().get_node_id()

    return Probe


@pytest.mark.ray
@pytest.mark.timeout(120)
def test_probes_land_where_planned(three_nodes):
    """Shards in their own bundles here (replay_cpus > 0); the CLI test covers the shared bundle."""
    import ray

    from rvop_dist.distributed.placement import Placement

    placement = Placement.create(ResourcesConfig(replay_cpus=0.1), num_workers=2, num_shards=2)
    try:
        probe = _probe_class()
        actors = {
            (role, i): probe.options(**placement.actor_options(role, i)).remote()
            for role, n in (("rollout", 2), ("replay", 2), ("learner", 1))
            for i in range(n)
        }
        where = dict(
            zip(actors, ray.get([a.node_id.remote() for a in actors.values()], timeout=60), strict=True)
        )
        assert where[("learner", 0)] == three_nodes["learner"] == placement.plan.learner_node
        assert where[("replay", 0)] == where[("replay", 1)] == three_nodes["learner"]
        # learner node: 3 - 1.2 free, plain node 2: one rollout on each worker node
        rollout_nodes = {where[("rollout", 0)], where[("rollout", 1)]}
        assert rollout_nodes == {three_nodes["plain"], three_nodes["learner"]}
        assert three_nodes["head"] not in where.values()
        for actor in actors.values():
            ray.kill(actor)
    finally:
        placement.remove()


@pytest.mark.ray
@pytest.mark.timeout(60)
def test_too_many_workers_fails_without_waiting(three_nodes, caplog):
    from rvop_dist.distributed.placement import Placement

    with caplog.at_level(logging.WARNING, logger="rvop_dist.distributed.placement"):
        with pytest.raises(PlacementError, match=r"7 CPU needed, cluster has 6"):
            Placement.create(ResourcesConfig(), num_workers=6, num_shards=2)
    assert not any("waiting" in r.getMessage() for r in caplog.records)


@pytest.mark.ray
@pytest.mark.timeout(60)
def test_wait_mode_logs_a_notice_then_times_out(three_nodes, caplog):
    from rvop_dist.distributed.placement import Placement

    cfg = ResourcesConfig(placement_wait=True, placement_timeout_s=2.0, learner_device="cuda")
    start = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="rvop_dist.distributed.placement"):
        with pytest.raises(PlacementError, match=r"1 GPU needed, cluster has 0.*gave up after"):
            Placement.create(cfg, num_workers=1, num_shards=1)
    assert time.monotonic() - start >= 1.5  # it did wait (a loaded machine only makes this longer)
    assert any("waiting" in r.getMessage() and "GPU" in r.getMessage() for r in caplog.records)


@pytest.mark.ray
@pytest.mark.timeout(240)
def test_cli_launch_places_actors_by_role(three_nodes, tmp_path, monkeypatch):
    """``rvop-dist launch --address ...`` on the 3-node cluster; node ids read inside each actor."""
    import ray

    from rvop_dist import cli
    from rvop_dist.distributed.ray_backend import RayBackend

    seen: dict[tuple[str, int], str] = {}
    original_start = RayBackend.start_actor

    def node_id_inside(actor) -> str:  # runs in the actor process; local, so pickled by value
        import ray

        return ray.get_runtime_context().get_node_id()

    def start_actor(self, role, index, cls, /, *args, **kwargs):
        actor = original_start(self, role, index, cls, *args, **kwargs)
        seen[(role, index)] = ray.get(actor.__ray_call__.remote(node_id_inside), timeout=120)
        return actor

    monkeypatch.setattr(RayBackend, "start_actor", start_actor)
    debug = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"
    rc = cli.main(
        [
            "launch",
            "--address",
            three_nodes["address"],
            "--workers",
            "2",
            "--config",
            str(debug),
            "--run-dir",
            str(tmp_path / "run"),
            "--set",
            "train.total_env_steps=60",
            "--set",
            "train.warmup_env_steps=20",
            "--set",
            "train.update_after_env_steps=20",
        ]
    )
    assert rc == 0
    assert seen[("learner", 0)] == seen[("replay", 0)] == three_nodes["learner"]
    assert {seen[("rollout", 0)], seen[("rollout", 1)]} == {three_nodes["plain"], three_nodes["learner"]}
    assert ray.is_initialized(), "joining a cluster must not shut it down"
