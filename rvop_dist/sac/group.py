"""LearnerGroup: N learner processes that take every SAC gradient step together (data parallel).

Each learner computes the losses on its share of the batch; one all-reduce per update averages
the gradients (and the loss statistics) over the group, so every learner applies the same step
and the weights stay identical without ever being sent. The communication is torch.distributed's
(gloo on CPU, nccl on CUDA), as torch DDP and RLlib's LearnerGroup do; nothing here is a
hand-written reduction. Plain torch, no Ray: the Ray backend only tells each learner its rank
and rank 0's address.

Why the group's step is the one-learner step on the whole batch (tests/test_learner_group.py):
every loss is a mean over equal shares, so the mean of the shares' gradients is the gradient of
the whole batch's mean; the policy noise is drawn for the whole batch from one stream that every
learner shares, each keeping its own rows (``SACLearner._noise``); the running observation
statistics merge every share's (count, mean, M2) in rank order (``gather``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from datetime import timedelta

import torch
import torch.distributed as dist


class LearnerGroup:
    """This process's place in a group of ``size`` learners; rank 0 publishes and checkpoints.

    ``address``: "HOST:PORT" where rank 0 listens (every rank gives the same). ``timeout_s``: a
    collective that waits this long for a lost learner raises instead of hanging the run.
    """

    def __init__(self, rank: int, size: int, *, address: str, device: str = "cpu", timeout_s: float = 120.0):
        if not 0 <= rank < size:
            raise ValueError(f"learner rank {rank} outside a group of {size}")
        self.rank, self.size = int(rank), int(size)
        self.device = torch.device(device)
        backend = "nccl" if self.device.type == "cuda" else "gloo"
        dist.init_process_group(
            backend,
            init_method=f"tcp://{address}",
            rank=self.rank,
            world_size=self.size,
            timeout=timedelta(seconds=timeout_s),
        )
        self.reduce_seconds = 0.0  # time spent in collectives: the group's cost per update

    def average(self, grads: Sequence[torch.Tensor], values: torch.Tensor) -> torch.Tensor:
        """Replace every gradient by its mean over the group, in place, and return the mean of
        ``values`` (the loss statistics). One all-reduce for all of them: a flat buffer."""
        start = time.perf_counter()
        flat = torch.cat([g.reshape(-1) for g in grads] + [values.reshape(-1).to(grads[0].dtype)])
        dist.all_reduce(flat)
        flat /= self.size
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()
        self.reduce_seconds += time.perf_counter() - start
        return flat[offset:]

    def gather(self, tensor: torch.Tensor) -> list[torch.Tensor]:
        """Every rank's ``tensor`` (same shape on all), in rank order."""
        start = time.perf_counter()
        local = tensor.to(self.device)
        parts = [torch.empty_like(local) for _ in range(self.size)]
        dist.all_gather(parts, local)
        self.reduce_seconds += time.perf_counter() - start
        return [p.to(tensor.device) for p in parts]

    def agree(self, ready: bool, give_up: bool) -> tuple[bool, bool]:
        """(every learner has its batch, some learner gives up waiting): one small all-reduce, so
        the learners run the same number of updates in every train call and none is left waiting
        in a collective the others never enter."""
        start = time.perf_counter()
        flags = torch.tensor([float(ready), float(give_up)], device=self.device)
        dist.all_reduce(flags)
        self.reduce_seconds += time.perf_counter() - start
        return bool(flags[0].item() == self.size), bool(flags[1].item() > 0)

    def close(self) -> None:
        if dist.is_initialized():
            dist.destroy_process_group()
