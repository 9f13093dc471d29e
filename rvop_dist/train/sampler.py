"""ShardSampler: the learner's one way of drawing a batch from S replay shards, wherever they live.

A batch is ``rows // S`` rows from every shard. Each shard is a ``SampleSource`` whose ``sample``
returns a future: answered at once for a shard in this process (local mode, shards hosted in the
learner), or an object reference for a shard actor. The sampler keeps one request per shard,
holds the answers that came back until every shard has answered, and only then returns the
batch, so a shard that refuses (rate-limited, empty, restarting) never wastes the rows the others
gave: a shard's limiter is charged only for rows that end up in a batch. With ``prefetch`` the
next requests go out as soon as a batch is handed over, so remote shards draw while the learner
runs its gradient step; shards in this process answer at once, so there it would only make the
rows one update older.

Plain Python: the backend passes the sources and how to wait on their futures.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from rvop_dist.train.shard import ReplayShard
from rvop_dist.types import Batch


class Answer(Protocol):
    """A shard's answer to one request: ``result()`` is the rows, or None (refused for now)."""

    def result(self) -> Batch | None: ...


class SampleSource(Protocol):
    def sample(self, rows: int) -> Answer: ...


class _Answered:
    __slots__ = ("rows",)

    def __init__(self, rows: Batch | None) -> None:
        self.rows = rows

    def result(self) -> Batch | None:
        return self.rows


class LocalSource:
    """A shard in this process; ``lock`` (optional) guards it against another thread's inserts."""

    def __init__(self, shard: ReplayShard, lock: Any = None) -> None:
        self.shard, self.lock = shard, lock if lock is not None else contextlib.nullcontext()

    def sample(self, rows: int) -> Answer:
        with self.lock:
            return _Answered(self.shard.sample(rows))


def _all_done(answers: list[Any], timeout: float) -> list[Any]:
    return answers


class ShardSampler:
    """``sampler(rows)`` -> a Batch of ``S * (rows // S)`` rows, or None until every shard answered.

    ``wait(futures, timeout)`` returns those of ``futures`` that have finished (the default: all,
    for sources that answer at once). ``failures``: errors that mean a shard was lost; its request
    is asked again on the next call.
    """

    def __init__(
        self,
        sources: Sequence[SampleSource],
        *,
        prefetch: bool = False,
        wait: Callable[[list[Any], float], list[Any]] = _all_done,
        wait_s: float = 0.05,
        failures: tuple[type[BaseException], ...] = (),
    ) -> None:
        if not sources:
            raise ValueError("ShardSampler needs at least one shard")
        self.sources = list(sources)
        self.prefetch, self.wait, self.wait_s, self.failures = prefetch, wait, wait_s, failures
        self.pending: list[Answer | None] = [None] * len(self.sources)
        self.held: list[Batch | None] = [None] * len(self.sources)  # answered, not yet used

    def __call__(self, rows: int) -> Batch | None:
        share = max(1, rows // len(self.sources))
        for j, source in enumerate(self.sources):
            if self.held[j] is None and self.pending[j] is None:
                self.pending[j] = source.sample(share)
        asked = [f for f in self.pending if f is not None]
        finished = {id(f) for f in self.wait(asked, self.wait_s)} if asked else set()
        for j, future in enumerate(self.pending):
            if future is None or id(future) not in finished:
                continue
            self.pending[j] = None
            try:
                self.held[j] = future.result()  # None: refused for now, asked again next call
            except self.failures:  # the shard was lost; it comes back (restarted) or not at all
                continue
        if any(part is None for part in self.held):
            return None
        parts = [part for part in self.held if part is not None]
        self.held = [None] * len(self.sources)
        if self.prefetch:
            for j, source in enumerate(self.sources):
                self.pending[j] = source.sample(share)
        return parts[0] if len(parts) == 1 else Batch.concat(parts)

    def state_dict(self) -> dict[str, Any]:
        """The answers held back (a shard refused): the next batch uses them. Requests still in
        flight (remote shards) are not kept: their rows are drawn, and lost with a stop."""
        return {"held": [None if b is None else {f: getattr(b, f) for f in Batch.FIELDS} for b in self.held]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        held = state["held"]
        if len(held) != len(self.sources):
            raise ValueError(f"sampler state for {len(held)} shards, this run has {len(self.sources)}")
        self.held = [None if b is None else Batch(**b) for b in held]
