"""LearnerLoop: SACLearner plus the shards it samples from; ``train(n)`` runs n updates.

The sampler is injected by the backend (``Backend.learner``): a ``ShardSampler``
(``train/sampler.py``) over the shards wherever they live, the same class in every placement.
In a learner group (``sac/group.py``) each loop samples its share of the batch from its own
shards, and the loops agree before every update that all of them have their rows, so they run
the same updates in lockstep.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from rvop_dist.config import SACConfig
from rvop_dist.sac.group import LearnerGroup
from rvop_dist.sac.learner import NonFiniteLossError, SACLearner
from rvop_dist.train.sampler import ShardSampler
from rvop_dist.train.tensor_tree import to_numpy, to_tensors
from rvop_dist.types import Batch, PolicyWeights

_LEARNER_STREAM = 1  # a fork's new streams: the learner's apart from the workers' and shards'


class LearnerLoop:
    def __init__(
        self,
        cfg: SACConfig,
        *,
        obs_dim: int,
        act_dim: int,
        device: str = "cpu",
        seed: int = 0,
        total_updates: int | None = None,
        torch_threads: int = 1,
    ) -> None:
        torch.set_num_threads(torch_threads)
        self.learner = SACLearner(
            cfg, obs_dim=obs_dim, act_dim=act_dim, device=device, seed=seed, total_updates=total_updates
        )
        self.group: LearnerGroup | None = None  # join_group: one member of a data-parallel group
        self.batch_size = cfg.batch_size
        self.sampler: ShardSampler | None = None
        self._held: Batch | None = None  # a group member's rows, kept while another still waits
        self.stopped = ""  # why training stopped (a non-finite streak); "" while it goes on

    def set_sampler(self, sampler: ShardSampler) -> None:
        self.sampler = sampler

    def join_group(self, group: LearnerGroup) -> None:
        """Become one member of ``group`` (before the first update): from now on each update takes
        this learner's share of the batch and the group's averaged gradients."""
        if self.learner.version:
            raise RuntimeError("a learner joins its group before its first update")
        self.group = self.learner.group = group
        # this learner's share: the group's rows add up to sac.batch_size (config/checks.py)
        self.batch_size = self.learner.cfg.batch_size // group.size

    def train(
        self, num_updates: int, *, progress: float | None = None, wait_s: float = 30.0
    ) -> dict[str, float]:
        """Run up to ``num_updates`` SAC updates; returns averaged metrics and ``updates`` applied.

        ``progress``: the run's share of env steps done, where the LR schedule stands. An update
        skipped for a non-finite loss is not an update: it is counted in ``updates_skipped`` and
        another batch takes its place. After ``sac.max_nonfinite_in_a_row`` of them in a row the
        call returns with ``stopped_nonfinite`` (and so does every later one).
        """
        assert self.sampler is not None, "set_sampler() first"
        if self.stopped:  # a non-finite streak ended training: no more updates
            return {"updates": 0.0, "updates_skipped": 0.0, "stopped_nonfinite": 1.0}
        if progress is not None:
            self.learner.progress = progress
        start = time.perf_counter()
        sums: dict[str, float] = {}
        lags: list[np.ndarray] = []
        done = skipped = 0
        waited = 0.0  # in sampler calls that gave nothing, and the sleeps after them
        deadline = start + wait_s
        reduced_before = self.group.reduce_seconds if self.group else 0.0
        while done < num_updates:
            asked = time.perf_counter()
            batch = self._held if self._held is not None else self.sampler(self.batch_size)
            self._held = None
            ready, give_up = batch is not None, time.perf_counter() > deadline
            if self.group is not None:  # the group updates only when every member has its rows
                ready, give_up = self.group.agree(ready, give_up)
            if not ready:  # rate-limited or empty: give the actors time
                self._held = batch
                if give_up:
                    waited += time.perf_counter() - asked
                    break
                time.sleep(0.005)
                waited += time.perf_counter() - asked
                continue
            assert batch is not None
            # Lag as sampled: versions behind the weights this update starts from (0: current).
            stamped = batch.policy_version[batch.policy_version >= 0]
            version = self.learner.version
            try:
                metrics = self.learner.update(batch)
            except NonFiniteLossError as err:
                # Stop, but return what was done: the driver counts it, then ends the run with
                # a final checkpoint of the last finite state (the skipped updates changed nothing).
                self.stopped = str(err)
                skipped += 1
                break
            if self.learner.version == version:  # skipped: non-finite loss, nothing changed
                skipped += 1
                continue
            if len(stamped):
                lags.append(version - stamped)
            for key, value in metrics.items():
                sums[key] = sums.get(key, 0.0) + float(value)
            done += 1
        seconds = time.perf_counter() - start
        out = {key: value / max(done, 1) for key, value in sums.items()}
        out["updates"] = float(done)
        out["updates_skipped"] = float(skipped)
        out["time/updates_per_s"] = done / seconds if seconds > 0 else 0.0
        out["time/sample_wait_s"] = waited
        if self.group is not None:  # the all-reduces' share of the call: what the group costs
            reduced = self.group.reduce_seconds - reduced_before
            out["time/group_share"] = reduced / seconds if seconds > 0 else 0.0
        out["version"] = float(self.learner.version)
        if self.stopped:
            out["stopped_nonfinite"] = 1.0
        if lags:
            lag = np.concatenate(lags)
            out.update(
                {
                    "lag/policy_min": float(lag.min()),
                    "lag/policy_mean": float(lag.mean()),
                    "lag/policy_max": float(lag.max()),
                }
            )
        return out

    def get_weights(self) -> PolicyWeights:
        return self.learner.get_weights()

    def state_dict(self) -> dict[str, Any]:
        """The learner's state plus the loop's own (``loop``): where the LR schedule stands and the
        answers the sampler holds."""
        loop: dict[str, Any] = {"progress": self.learner.progress}
        # A group member's sampler holds its own shards' answers only, so a group keeps none:
        # held rows were drawn, not lost from the replay (Ray runs do not resume exactly anyway).
        if self.sampler is not None and self.group is None:
            loop["sampler"] = to_tensors(self.sampler.state_dict())
        return {**self.learner.state_dict(), "loop": loop}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state)
        loop = state["loop"]
        self.learner.progress = loop["progress"]
        if self.sampler is not None and "sampler" in loop and self.group is None:
            self.sampler.load_state_dict(to_numpy(loop["sampler"]))
        if loop.get("new_streams") is not None:  # a fork's own streams (run_dir.fork_run), set by the driver
            entropy = np.random.SeedSequence([int(loop["new_streams"]), _LEARNER_STREAM])
            self.learner.generator.manual_seed(int(entropy.generate_state(1)[0]))
