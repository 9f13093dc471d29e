"""ReplayBuffer: a preallocated numpy ring buffer of robot-transitions
(docs/reference.md#data-flow-and-curriculum).

FIFO: once full, each new row overwrites the oldest. Uniform sampling with the buffer's own
seeded ``np.random.Generator``. One buffer is one replay shard; sharding lives in the runner.
Snapshots are Arrow IPC files (one row per transition, fixed-size-list columns for vectors),
written atomically, with the ring position, counters and RNG state in the schema metadata.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rvop_dist.io import atomic_write
from rvop_dist.types import Batch

SNAPSHOT_FORMAT = "rvop-replay-v1"
_META_KEY = b"rvop_replay"
_SNAPSHOT_CHUNK_ROWS = 65_536  # record-batch size in snapshots: bounded memory when writing


class SnapshotError(ValueError):
    """A replay snapshot is missing, truncated, corrupt or does not fit this buffer."""


class ReplayBuffer:
    """Ring buffer with the ``Batch`` fields.

    Args:
        capacity: rows kept (older rows are overwritten).
        obs_dim, act_dim: row widths of obs/next_obs and action.
        seed: seeds the sampling generator.

    Storage: obs, next_obs (capacity, obs_dim) float32; action (capacity, act_dim) float32;
    reward, done (capacity,) float32; policy_version (capacity,) int64.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int = 0) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be > 0, got {capacity}")
        self.capacity, self.obs_dim, self.act_dim = int(capacity), int(obs_dim), int(act_dim)
        self._shapes = {
            "obs": (self.obs_dim,),
            "action": (self.act_dim,),
            "reward": (),
            "next_obs": (self.obs_dim,),
            "done": (),
            "policy_version": (),
        }
        self._dtypes: dict[str, type[np.generic]] = {name: np.float32 for name in Batch.FIELDS}
        self._dtypes["policy_version"] = np.int64
        self._data = {
            name: np.zeros((self.capacity, *shape), dtype=self._dtypes[name])
            for name, shape in self._shapes.items()
        }
        self._pos = 0  # next row to write
        self._size = 0
        self.inserted_total = 0
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self._size

    # ------------------------------------------------------------------ add / sample

    def _checked_columns(self, batch: Batch) -> dict[str, np.ndarray]:
        n = len(batch)
        columns = {}
        for name, shape in self._shapes.items():
            column = np.asarray(getattr(batch, name))
            if column.shape != (n, *shape):
                raise ValueError(f"batch.{name} has shape {column.shape}, expected {(n, *shape)}")
            columns[name] = column
        return columns

    def add(self, batch: Batch) -> None:
        """Append every row of ``batch``. Same result as adding the rows one at a time: a batch
        larger than the capacity keeps only its last ``capacity`` rows."""
        columns = self._checked_columns(batch)
        n = len(batch)
        if n == 0:
            return
        keep = min(n, self.capacity)
        start = (self._pos + n - keep) % self.capacity  # where the first kept row lands
        first = min(keep, self.capacity - start)  # rows before the wrap
        for name, column in columns.items():
            tail = column[n - keep :]
            store = self._data[name]
            store[start : start + first] = tail[:first]  # casts to the storage dtype
            store[: keep - first] = tail[first:]
        self._pos = (self._pos + n) % self.capacity
        self._size = min(self._size + n, self.capacity)
        self.inserted_total += n

    def sample(self, n: int) -> Batch:
        """``n`` rows drawn uniformly with replacement (copies, safe to keep)."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self._rng.integers(0, self._size, size=int(n))
        return Batch(**{name: self._data[name].take(idx, axis=0) for name in Batch.FIELDS})

    # ------------------------------------------------------------------ state

    def rng_state(self) -> dict[str, Any]:
        return dict(self._rng.bit_generator.state)

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = state

    def _meta(self) -> dict[str, Any]:
        return {
            "format": SNAPSHOT_FORMAT,
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "pos": self._pos,
            "size": self._size,
            "inserted_total": self.inserted_total,
            "rng_state": self._rng.bit_generator.state,
        }

    def _check_meta(self, meta: dict[str, Any], error: type[Exception]) -> None:
        """Raise ``error`` unless ``meta`` describes a valid state for this buffer's shape."""
        if meta.get("format") != SNAPSHOT_FORMAT:
            raise error(f"not a replay state (format {meta.get('format')!r}, want {SNAPSHOT_FORMAT!r})")
        mine = (self.capacity, self.obs_dim, self.act_dim)
        theirs = (meta.get("capacity"), meta.get("obs_dim"), meta.get("act_dim"))
        if mine != theirs:
            raise error(f"replay state is for (capacity, obs_dim, act_dim) {theirs}, this buffer is {mine}")
        size, pos = meta.get("size"), meta.get("pos")
        integers = isinstance(size, (int, np.integer)) and isinstance(pos, (int, np.integer))
        # a ring that is not yet full has been written from row 0 up to pos
        in_range = integers and 0 <= int(size) <= self.capacity and 0 <= int(pos) < self.capacity  # type: ignore[arg-type]
        if not (in_range and size in (pos, self.capacity)):
            raise error(f"inconsistent replay state: size {size}, pos {pos}, capacity {self.capacity}")

    def _apply_meta(self, meta: dict[str, Any]) -> None:
        self._size, self._pos = int(meta["size"]), int(meta["pos"])
        self.inserted_total = int(meta["inserted_total"])
        self._rng.bit_generator.state = meta["rng_state"]

    def keep_newest(self, n: int) -> None:
        """Drop all but the ``n`` most recent rows, kept oldest first from row 0 (a ring not yet
        full), so the buffer goes on filling after them. ``inserted_total`` and the sampling RNG
        stay: a trimmed copy of a run's replay (``experiments/keep_run.py``) continues the same counts."""
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        n = min(int(n), self._size)
        # storage order of the newest n rows, oldest first: the ring's write position is the oldest
        # row once full, row 0 before that
        oldest = self._pos if self._size == self.capacity else 0
        order = (oldest + np.arange(self._size - n, self._size)) % self.capacity
        for array in self._data.values():
            kept = array[order]  # fancy indexing copies, so the write below cannot alias
            array[:n] = kept
        self._size = n
        self._pos = n % self.capacity

    def state_dict(self) -> dict[str, Any]:
        """Counters, RNG state and copies of the filled rows (storage order)."""
        state = self._meta()
        state["data"] = {name: array[: self._size].copy() for name, array in self._data.items()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict()`` of a buffer with the same capacity and widths."""
        self._check_meta(state, ValueError)
        self._apply_meta(state)
        for name, array in self._data.items():
            array[: self._size] = state["data"][name]

    # ------------------------------------------------------------------ Arrow snapshots

    def _arrow_table(self, extra: dict[str, Any] | None) -> pa.Table:
        arrays, checksums = [], {}
        for name in Batch.FIELDS:
            column = self._data[name][: self._size]
            checksums[name] = zlib.crc32(np.ascontiguousarray(column).data)
            flat = pa.array(column.reshape(-1))
            width = self._shapes[name]
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, width[0]) if width else flat)
        meta = self._meta() | {"crc32": checksums} | ({"extra": extra} if extra else {})
        return pa.Table.from_arrays(arrays, names=list(Batch.FIELDS), metadata={_META_KEY: json.dumps(meta)})

    def save_snapshot(
        self, path: str | Path, *, extra: dict[str, Any] | None = None, compression: str | None = None
    ) -> None:
        """Write the buffer to an Arrow IPC file at ``path`` atomically (old file kept on failure).
        ``extra``: JSON-able state of the owner, kept in the metadata (``load_snapshot`` returns it).
        ``compression``: ``"zstd"`` or ``"lz4"`` compresses each record batch (smaller files to keep
        or ship, slower to write); ``load_snapshot`` reads either kind."""
        table = self._arrow_table(extra)
        options = pa.ipc.IpcWriteOptions(compression=compression)

        def write(tmp: Path) -> None:
            with (
                pa.OSFile(str(tmp), "wb") as sink,
                pa.ipc.new_file(sink, table.schema, options=options) as writer,
            ):
                writer.write_table(table, max_chunksize=_SNAPSHOT_CHUNK_ROWS)

        atomic_write(Path(path), write)

    def load_snapshot(self, path: str | Path) -> dict[str, Any]:
        """Replace this buffer's contents with the snapshot at ``path``; returns its ``extra``.

        Raises SnapshotError if the file is missing, truncated, corrupt (checksum mismatch) or
        was written by a buffer of another capacity/obs_dim/act_dim.
        """
        path = Path(path)
        if not path.is_file():
            raise SnapshotError(f"replay snapshot not found: {path}")
        # memory-mapped: the columns are checked and copied straight from the page cache
        with pa.memory_map(str(path), "r") as source:
            try:
                table = pa.ipc.open_file(source).read_all()
                table.validate()
                meta = json.loads(table.schema.metadata[_META_KEY])
            except (pa.ArrowException, KeyError, TypeError, ValueError) as err:
                raise SnapshotError(f"replay snapshot {path} is truncated or corrupt: {err}") from err
            self._check_meta(meta, SnapshotError)
            if table.num_rows != meta["size"]:
                raise SnapshotError(
                    f"replay snapshot {path}: {table.num_rows} rows, metadata says {meta.get('size')}"
                )
            columns = {}
            for name in Batch.FIELDS:
                try:
                    columns[name] = self._column_to_numpy(table.column(name), name)
                except (KeyError, pa.ArrowException, ValueError) as err:
                    raise SnapshotError(f"replay snapshot {path}: bad column {name!r}: {err}") from err
                if zlib.crc32(columns[name].data) != meta.get("crc32", {}).get(name):
                    raise SnapshotError(
                        f"replay snapshot {path} is corrupt: checksum mismatch in column {name!r}"
                    )
            self._apply_meta(meta)
            for name, column in columns.items():
                self._data[name][: self._size] = column
            del table, columns  # release the mapped buffers before the file is closed
        return dict(meta.get("extra") or {})

    def _column_to_numpy(self, column: pa.ChunkedArray, name: str) -> np.ndarray:
        array = column.combine_chunks()
        if self._shapes[name]:
            array = array.flatten()
        values = array.to_numpy(zero_copy_only=False)
        if values.dtype != self._dtypes[name]:
            raise ValueError(f"dtype {values.dtype}, expected {np.dtype(self._dtypes[name])}")
        return np.ascontiguousarray(values.reshape(len(column), *self._shapes[name]))

    @classmethod
    def from_snapshot(cls, path: str | Path, seed: int = 0) -> ReplayBuffer:
        """A new buffer sized from the snapshot's metadata, with its contents and RNG state."""
        meta = read_snapshot_meta(path)
        buffer = cls(meta["capacity"], meta["obs_dim"], meta["act_dim"], seed=seed)
        buffer.load_snapshot(path)
        return buffer


def read_snapshot_meta(path: str | Path) -> dict[str, Any]:
    """A snapshot's metadata (capacity, obs_dim, act_dim, size, ...) without reading its rows."""
    try:
        with pa.memory_map(str(path), "r") as source:
            return json.loads(pa.ipc.open_file(source).schema.metadata[_META_KEY])
    except (OSError, pa.ArrowException, KeyError, TypeError, ValueError) as err:
        raise SnapshotError(f"replay snapshot {path} is missing, truncated or corrupt: {err}") from err
