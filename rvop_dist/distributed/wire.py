"""Chunk format on the wire: a ``Batch`` of robot-transitions as self-describing bytes.

A 4-byte magic, then a msgpack map ``{"format": ..., "rows": n, "fields": {name: [dtype, shape,
raw bytes]}}`` of plain arrays only (decoding never unpickles anything); decoding wraps the raw
bytes with ``np.frombuffer`` (no copy). It checks the magic, field names, dtypes and shapes
against ``Batch`` and raises ``WireError``. (Arrow IPC record batches were measured against it on
a 200-row chunk: 1,473 us against 225 us encode+decode, the same bytes per transition; docs/distributed.md.)
"""

from __future__ import annotations

import msgpack
import numpy as np

from rvop_dist.types import Batch

MSGPACK_MAGIC = b"RVM1"

# Allowed dtypes per field: a chunk from the network can name nothing else.
_DTYPES: dict[str, np.dtype] = {name: np.dtype(np.float32) for name in Batch.FIELDS}
_DTYPES["policy_version"] = np.dtype(np.int64)
_NDIM = {"obs": 2, "action": 2, "next_obs": 2, "reward": 1, "done": 1, "policy_version": 1}


class WireError(ValueError):
    """A chunk is truncated, of an unknown format, or does not describe a valid Batch."""


def encode_batch(batch: Batch) -> bytes:
    """Batch -> bytes."""
    return MSGPACK_MAGIC + _encode_msgpack(batch)


def decode_batch(data: bytes, *, copy: bool = False) -> Batch:
    """bytes -> Batch; without ``copy`` the arrays are read-only views into ``data``."""
    view = memoryview(data)
    magic = bytes(view[:4])
    try:
        if magic != MSGPACK_MAGIC:
            raise WireError(f"unknown chunk magic {magic!r}")
        columns = _decode_msgpack(view[4:])
    except WireError:
        raise
    except (ValueError, TypeError, KeyError, msgpack.UnpackException) as err:
        raise WireError(f"malformed chunk: {err}") from err
    batch = _checked_batch(columns)
    if copy:  # writable arrays (torch warns on read-only ones)
        batch = Batch(*(np.array(getattr(batch, name)) for name in Batch.FIELDS))
    return batch


def _checked_batch(columns: dict[str, np.ndarray]) -> Batch:
    if set(columns) != set(Batch.FIELDS):
        raise WireError(f"chunk fields {sorted(columns)} != {sorted(Batch.FIELDS)}")
    rows = {len(c) for c in columns.values()}
    if len(rows) != 1:
        raise WireError(f"chunk columns disagree on the row count: {sorted(rows)}")
    for name, column in columns.items():
        if column.dtype != _DTYPES[name] or column.ndim != _NDIM[name]:
            raise WireError(
                f"chunk field {name}: {column.dtype}{column.shape}, expected {_DTYPES[name]} {_NDIM[name]}-D"
            )
    if columns["obs"].shape != columns["next_obs"].shape:
        raise WireError("chunk obs and next_obs shapes differ")
    return Batch(*(columns[name] for name in Batch.FIELDS))


def _encode_msgpack(batch: Batch) -> bytes:
    fields = {}
    for name in Batch.FIELDS:
        column = np.ascontiguousarray(getattr(batch, name), dtype=_DTYPES[name])
        raw = column.reshape(-1).view(np.uint8).data if column.size else b""  # zero-copy bytes view
        fields[name] = [column.dtype.str, list(column.shape), raw]
    return msgpack.packb({"format": "rvop-chunk-1", "rows": len(batch), "fields": fields}, use_bin_type=True)


def _decode_msgpack(view: memoryview) -> dict[str, np.ndarray]:
    message = msgpack.unpackb(view, raw=False, use_list=True, strict_map_key=True)
    if not isinstance(message, dict) or message.get("format") != "rvop-chunk-1":
        raise WireError("not an rvop-chunk-1 message")
    columns = {}
    for name, entry in message["fields"].items():
        dtype_str, shape, raw = entry
        dtype = np.dtype(dtype_str)
        if name not in _DTYPES or dtype != _DTYPES[name]:  # refuse object and other dtypes early
            raise WireError(f"chunk field {name!r} has dtype {dtype_str!r}")
        shape = tuple(int(s) for s in shape)
        if int(np.prod(shape)) * dtype.itemsize != len(raw):
            raise WireError(f"chunk field {name}: {len(raw)} bytes do not fill shape {shape}")
        columns[name] = np.frombuffer(raw, dtype=dtype).reshape(shape)
    return columns
