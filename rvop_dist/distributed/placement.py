"""Where each Ray actor runs.

Layout (the one of Ape-X, Horgan et al. 2018: replay next to the learner, actors spread):

* **Learner group**: one ``STRICT_PACK`` placement group holding the learner bundle (one per
  learner with ``resources.learners``, so their all-reduce stays on one node too) and one
  bundle per replay shard, so sampling never crosses the network. The learner bundle asks for
  the custom ``learner`` resource when the cluster has one (the GPU node of ``cluster/aws.yaml``),
  otherwise a sliver of the head-node marker, so on a CPU-only cluster the learner, the shards'
  snapshots and the driver's checkpoints all live on the head.
* **Rollout actors**: spread over the non-head nodes, most free CPUs first, and on the head only
  when the workers are full. Each actor gets a *soft* node affinity: if its node dies, the
  restarted actor may run elsewhere (or waits for a node) instead of failing.

Capacity is checked before anything is reserved, against the cluster's total resources (the
cluster is assumed to run only this job). Too little capacity raises ``PlacementError`` naming
what is missing, or, with ``ResourcesConfig.placement_wait``, logs a notice, asks the autoscaler
for the bundles and polls until ``placement_timeout_s``. Nothing here waits without a timeout.

The planning functions are pure (plain data in, node ids out) and need no Ray; only
``Placement.create`` talks to a running cluster. Callers: ``RayBackend`` builds one
``Placement`` after ``ray.init`` and merges ``actor_options(role, index)`` into each actor's
options.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rvop_dist.config import ResourcesConfig

log = logging.getLogger(__name__)

HEAD_MARKER = "node:__internal_head__"  # resource Ray puts on the head node only (amount 1)
LEARNER_RESOURCE = "learner"  # custom resource of the learner node type (cluster/*.yaml)
_HEAD_SLIVER = 0.001  # fraction of the head marker that pins the learner group to the head
_EPS = 1e-9
_NOTICE_EVERY_S = 10.0


class PlacementError(RuntimeError):
    """The cluster cannot hold the requested actors; the message names what is missing."""


@dataclass(frozen=True, slots=True)
class NodeInfo:
    """One alive Ray node: its id (hex) and *total* resources (``ray.nodes()[i]["Resources"]``)."""

    node_id: str
    resources: Mapping[str, float]

    @property
    def is_head(self) -> bool:
        return self.resources.get(HEAD_MARKER, 0.0) > 0

    @property
    def cpus(self) -> float:
        return float(self.resources.get("CPU", 0.0))

    @property
    def label(self) -> str:
        tags = [t for t, on in (("head", self.is_head), (LEARNER_RESOURCE, self.has(LEARNER_RESOURCE))) if on]
        return self.node_id[:8] + (f" ({', '.join(tags)})" if tags else "")

    def has(self, resource: str) -> bool:
        return self.resources.get(resource, 0.0) > 0


@dataclass(frozen=True, slots=True)
class Demand:
    """What one run asks for. Bundles are Ray resource dicts (``CPU``, ``GPU``, custom names)."""

    learner_bundle: dict[str, float]  # per learner
    replay_bundle: dict[str, float]  # per shard; empty when replay_cpus == 0 (shards share bundle 0)
    num_shards: int
    rollout_cpus: float
    num_workers: int
    num_learners: int = 1

    @property
    def group_bundles(self) -> list[dict[str, float]]:
        """The learner group's bundles: the learners first (index = rank), then one per shard (if
        non-empty)."""
        shards = [dict(self.replay_bundle) for _ in range(self.num_shards)] if self.replay_bundle else []
        return [dict(self.learner_bundle) for _ in range(self.num_learners)] + shards

    @property
    def group_total(self) -> dict[str, float]:
        return _sum_bundles(self.group_bundles)

    @property
    def total(self) -> dict[str, float]:
        """Everything the run needs, head sliver excluded (it is a location, not capacity)."""
        total = self.group_total
        total.pop(HEAD_MARKER, None)
        total["CPU"] = total.get("CPU", 0.0) + self.num_workers * self.rollout_cpus
        return total

    def describe(self) -> str:
        learners = "learner" if self.num_learners == 1 else f"{self.num_learners} learners"
        return f"{self.num_workers} rollout actors + {learners} + {self.num_shards} replay shards"


@dataclass(frozen=True, slots=True)
class Plan:
    learner_node: str  # node id that holds the learner group
    rollout_nodes: tuple[str, ...]  # node id per rollout index


def make_demand(
    cfg: ResourcesConfig, *, num_workers: int, num_shards: int, nodes: Sequence[NodeInfo]
) -> Demand:
    """Bundles for ``cfg`` on a cluster of ``nodes``.

    Each learner reserves ``torch_threads`` CPUs, one GPU when ``learner_device`` is CUDA, plus
    ``learner_resources``; ``learner: 1`` (shared by the learners) is added when any node offers
    it. Without a learner node the group is pinned to the head (when the head can hold it).
    """
    if num_workers < 0 or num_shards < 1:
        raise ValueError(f"need num_workers >= 0 and num_shards >= 1, got {num_workers}, {num_shards}")
    learner: dict[str, float] = {"CPU": float(max(1, cfg.torch_threads))}
    if cfg.learner_device.startswith("cuda"):
        learner["GPU"] = 1.0
    # a group's members share the learner's custom resources (the one `learner` of its node)
    learner.update({k: float(v) / cfg.learners for k, v in cfg.learner_resources.items()})
    if any(n.has(LEARNER_RESOURCE) for n in nodes):
        learner.setdefault(LEARNER_RESOURCE, 1.0 / cfg.learners)
    replay = {"CPU": float(cfg.replay_cpus)} if cfg.replay_cpus > 0 else {}
    demand = Demand(learner, replay, num_shards, float(cfg.rollout_cpus), num_workers, cfg.learners)
    if LEARNER_RESOURCE not in learner:
        head = next((n for n in nodes if n.is_head), None)
        if head is not None and _fits(demand.group_total, head.resources):
            learner[HEAD_MARKER] = _HEAD_SLIVER
    return demand


def plan_placement(nodes: Sequence[NodeInfo], demand: Demand) -> Plan:
    """Predict a placement or raise ``PlacementError`` naming the shortfall.

    Checks, in order: cluster totals (CPUs needed vs available, GPUs, custom resources), a node
    that can hold the whole learner group, then room for every rollout actor.
    """
    if not nodes:
        raise PlacementError("no alive Ray nodes")
    have = _sum_bundles([n.resources for n in nodes])
    missing = [
        f"{_fmt(need)} {name} needed, cluster has {_fmt(have.get(name, 0.0))}"
        for name, need in sorted(demand.total.items())
        if need > have.get(name, 0.0) + _EPS
    ]
    if missing:
        raise PlacementError(
            f"cannot place {demand.describe()}: "
            + "; ".join(missing)
            + f". Nodes: {_nodes_text(nodes)}. Use fewer --workers or add nodes."
        )
    group = demand.group_total
    hosts = [n for n in nodes if _fits(group, n.resources)]
    if not hosts:
        raise PlacementError(
            f"no single node can hold the learner group {_bundle_text(group)} "
            f"(learner and replay shards are packed together). Nodes: {_nodes_text(nodes)}"
        )
    # Ray picks the host itself; predict the one that leaves the most room for rollouts.
    host = max(hosts, key=lambda n: (n.has(LEARNER_RESOURCE), n.is_head, -n.cpus))
    rollouts = assign_rollouts(nodes, demand, learner_node=host.node_id)
    return Plan(host.node_id, rollouts)


def assign_rollouts(nodes: Sequence[NodeInfo], demand: Demand, *, learner_node: str) -> tuple[str, ...]:
    """Node id for each rollout actor: the non-head node with the most free CPUs, else the head.

    ``learner_node`` has the learner group's CPUs subtracted. Raises ``PlacementError`` when the
    actors do not all fit.
    """
    group_cpus = demand.group_total.get("CPU", 0.0)
    free = {n.node_id: n.cpus - (group_cpus if n.node_id == learner_node else 0.0) for n in nodes}
    workers = [n.node_id for n in nodes if not n.is_head]
    heads = [n.node_id for n in nodes if n.is_head]
    need = demand.rollout_cpus
    out: list[str] = []
    for _ in range(demand.num_workers):
        chosen = None
        for tier in (workers, heads):
            fitting = [nid for nid in tier if free[nid] >= need - _EPS]
            if fitting:
                chosen = max(fitting, key=lambda nid: free[nid])  # max() keeps the first on ties
                break
        if chosen is None:
            room = sum(int((max(f, 0.0) + _EPS) // need) for f in free.values()) if need > 0 else 0
            raise PlacementError(
                f"cannot place {demand.describe()}: {_fmt(demand.num_workers * need)} CPUs needed for "
                f"rollouts ({_fmt(need)} each), room for {room + len(out)} after the learner group "
                f"{_bundle_text(demand.group_total)} on {learner_node[:8]}. Nodes: {_nodes_text(nodes)}"
            )
        free[chosen] -= need
        out.append(chosen)
    return tuple(out)


class Placement:
    """A reserved layout on a running Ray cluster; build with ``Placement.create``."""

    def __init__(self, cfg: ResourcesConfig, demand: Demand, plan: Plan, group: Any) -> None:
        self.cfg, self.demand, self.plan, self.group = cfg, demand, plan, group

    @classmethod
    def create(cls, cfg: ResourcesConfig, *, num_workers: int, num_shards: int) -> Placement:
        """Check capacity, reserve the learner group and plan the rollouts. Needs ``ray.init``."""
        import ray
        from ray.util.placement_group import placement_group, placement_group_table, remove_placement_group

        deadline = time.monotonic() + cfg.placement_timeout_s
        demand, plan = _wait_for_capacity(cfg, num_workers, num_shards, deadline)
        group = placement_group(demand.group_bundles, strategy="STRICT_PACK", name="rvop-learner-group")
        if not group.wait(min(2.0, cfg.placement_timeout_s)):
            log.warning(
                "placement: waiting up to %.0f s for the learner group %s (busy with other work?)",
                max(0.0, deadline - time.monotonic()),
                _bundle_text(demand.group_total),
            )
            if not group.wait(max(0.0, deadline - time.monotonic())):
                remove_placement_group(group)
                raise PlacementError(
                    f"learner group {_bundle_text(demand.group_total)} not placed within "
                    f"{cfg.placement_timeout_s:.0f} s (resources.placement_timeout_s); available now: "
                    f"{_bundle_text(ray.available_resources())}"
                )
        learner_node = placement_group_table(group)["bundles_to_node_id"][0]
        try:
            rollouts = assign_rollouts(_alive_nodes(), demand, learner_node=learner_node)
        except PlacementError:
            remove_placement_group(group)
            raise
        placement = cls(cfg, demand, Plan(learner_node, rollouts), group)
        log.info("placement: %s", placement.summary())
        return placement

    def actor_options(self, role: str, index: int = 0) -> dict[str, Any]:
        """Ray actor options (``num_cpus``, ``num_gpus``, ``resources``, ``scheduling_strategy``).

        role: "learner", "replay" (index = shard) or "rollout" (index = worker). Rollout indices
        beyond the planned ones (replacements) fall back to Ray's ``SPREAD`` strategy.
        """
        from ray.util.scheduling_strategies import (
            NodeAffinitySchedulingStrategy,
            PlacementGroupSchedulingStrategy,
        )

        if role == "rollout":
            if 0 <= index < len(self.plan.rollout_nodes):
                strategy: Any = NodeAffinitySchedulingStrategy(self.plan.rollout_nodes[index], soft=True)
            else:
                strategy = "SPREAD"
            return {"num_cpus": self.demand.rollout_cpus, "scheduling_strategy": strategy}
        if role == "learner":  # index = rank in the learner group
            if not 0 <= index < self.demand.num_learners:
                raise ValueError(f"learner index {index} outside 0..{self.demand.num_learners - 1}")
            bundle, bundle_index = self.demand.learner_bundle, index
        elif role == "replay":
            if not 0 <= index < self.demand.num_shards:
                raise ValueError(f"replay shard index {index} outside 0..{self.demand.num_shards - 1}")
            bundle = self.demand.replay_bundle or {"CPU": 0.0}
            bundle_index = self.demand.num_learners + index if self.demand.replay_bundle else 0
        else:
            raise ValueError(f"unknown role {role!r}; expected 'rollout', 'replay' or 'learner'")
        custom = {k: v for k, v in bundle.items() if k not in ("CPU", "GPU")}
        return {
            "num_cpus": bundle.get("CPU", 0.0),
            "num_gpus": bundle.get("GPU", 0.0),
            "resources": custom,
            "scheduling_strategy": PlacementGroupSchedulingStrategy(
                self.group, placement_group_bundle_index=bundle_index
            ),
        }

    def summary(self) -> str:
        counts: dict[str, int] = {}
        for nid in self.plan.rollout_nodes:
            counts[nid[:8]] = counts.get(nid[:8], 0) + 1
        spread = ", ".join(f"{k} x{v}" for k, v in counts.items()) or "none"
        return (
            f"{self.demand.describe().split(' + ', 1)[1]} on {self.plan.learner_node[:8]} "
            f"{_bundle_text(self.demand.group_total)}; rollouts: {spread}"
        )

    def remove(self) -> None:
        """Release the learner group (its actors die with it) and any autoscaler request."""
        import ray
        from ray.util.placement_group import remove_placement_group

        if self.group is not None and ray.is_initialized():
            remove_placement_group(self.group)
            if self.cfg.placement_wait:
                _request_bundles([])
        self.group = None


# --------------------------------------------------------------------------- helpers


def _wait_for_capacity(
    cfg: ResourcesConfig, num_workers: int, num_shards: int, deadline: float
) -> tuple[Demand, Plan]:
    """Plan against the alive nodes; with ``placement_wait`` retry until ``deadline`` with notices."""
    last_notice = None
    while True:
        nodes = _alive_nodes()
        demand = make_demand(cfg, num_workers=num_workers, num_shards=num_shards, nodes=nodes)
        try:
            return demand, plan_placement(nodes, demand)
        except PlacementError as err:
            now = time.monotonic()
            if not cfg.placement_wait:
                hint = "(or set resources.placement_wait=true to wait for nodes)"
                raise PlacementError(f"{err} {hint}") from None
            if now >= deadline:
                if last_notice is not None:
                    _request_bundles([])  # withdraw the scale-up request of this failed launch
                raise PlacementError(
                    f"{err} (gave up after resources.placement_timeout_s={cfg.placement_timeout_s:.0f} s)"
                ) from None
            if last_notice is None:
                _request_bundles([*demand.group_bundles, *[{"CPU": demand.rollout_cpus}] * num_workers])
            if last_notice is None or now - last_notice >= _NOTICE_EVERY_S:
                log.warning("placement: waiting %.0f s more for nodes: %s", deadline - now, err)
                last_notice = now
            time.sleep(min(1.0, max(0.0, deadline - now)))


def _alive_nodes() -> list[NodeInfo]:
    import ray

    return [NodeInfo(n["NodeID"], dict(n["Resources"])) for n in ray.nodes() if n.get("Alive")]


def _request_bundles(bundles: list[dict[str, float]]) -> None:
    """Ask the autoscaler (if any) for nodes; a no-op hint on fixed clusters."""
    from ray.autoscaler.sdk import request_resources

    request_resources(bundles=[{k: v for k, v in b.items() if k != HEAD_MARKER} for b in bundles])


def _sum_bundles(bundles: Sequence[Mapping[str, float]]) -> dict[str, float]:
    total: dict[str, float] = {}
    for bundle in bundles:
        for name, amount in bundle.items():
            total[name] = total.get(name, 0.0) + float(amount)
    return total


def _fits(need: Mapping[str, float], have: Mapping[str, float]) -> bool:
    return all(amount <= have.get(name, 0.0) + _EPS for name, amount in need.items())


def _fmt(x: float) -> str:
    return f"{x:g}"


def _bundle_text(bundle: Mapping[str, float]) -> str:
    shown = {
        k: v
        for k, v in bundle.items()
        if k in ("CPU", "GPU") or not (k.startswith("node:") or k.endswith("memory") or "_group_" in k)
    }
    return "{" + ", ".join(f"{k}: {_fmt(v)}" for k, v in sorted(shown.items())) + "}"


def _nodes_text(nodes: Sequence[NodeInfo]) -> str:
    return "; ".join(f"{n.label} {_bundle_text(n.resources)}" for n in nodes)
