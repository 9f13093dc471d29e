"""ReplayBuffer: ring semantics, dtypes, seeding, state_dict and Arrow snapshots."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.train.replay import ReplayBuffer, SnapshotError
from rvop_dist.types import Batch

OBS, ACT = 5, 2


def rows(start: int, n: int) -> Batch:
    """Rows numbered start..start+n-1; every field encodes the row number, so order is checkable."""
    k = np.arange(start, start + n)
    return Batch(
        obs=np.repeat(k[:, None], OBS, axis=1).astype(np.float32),
        action=np.repeat(k[:, None], ACT, axis=1).astype(np.float32) * 0.5,
        reward=k.astype(np.float32),
        next_obs=np.repeat(k[:, None], OBS, axis=1).astype(np.float32) + 0.25,
        done=(k % 2).astype(np.float32),
        policy_version=k.astype(np.int64) * 10,
    )


def stored_ids(buffer: ReplayBuffer) -> list[int]:
    """Row numbers in storage order."""
    return buffer._data["reward"][: len(buffer)].astype(int).tolist()


def test_fill_then_wrap_around():
    buffer = ReplayBuffer(5, OBS, ACT)
    buffer.add(rows(0, 3))
    assert len(buffer) == 3 and stored_ids(buffer) == [0, 1, 2]
    buffer.add(rows(3, 4))  # wraps: 5, 6 overwrite 0, 1
    assert len(buffer) == 5 and buffer.inserted_total == 7
    assert stored_ids(buffer) == [5, 6, 2, 3, 4]
    buffer.add(rows(7, 0))
    assert buffer.inserted_total == 7


def test_batch_larger_than_capacity_keeps_the_newest_rows():
    buffer = ReplayBuffer(4, OBS, ACT)
    buffer.add(rows(0, 1))
    buffer.add(rows(1, 10))  # rows 1..10 -> keep 7..10 at ring positions of a row-by-row add
    assert sorted(stored_ids(buffer)) == [7, 8, 9, 10]
    assert stored_ids(buffer) == [8, 9, 10, 7]
    assert buffer.inserted_total == 11


@settings(max_examples=50, deadline=None)
@given(capacity=st.integers(1, 9), sizes=st.lists(st.integers(0, 20), max_size=8))
def test_matches_a_row_by_row_fifo(capacity, sizes):
    buffer, reference = ReplayBuffer(capacity, OBS, ACT), ReplayBuffer(capacity, OBS, ACT)
    start = 0
    for n in sizes:
        buffer.add(rows(start, n))
        for i in range(start, start + n):
            reference.add(rows(i, 1))
        start += n
    assert stored_ids(buffer) == stored_ids(reference)
    assert len(buffer) == min(start, capacity) and buffer.inserted_total == start
    newest = list(range(max(0, start - capacity), start))
    assert sorted(stored_ids(buffer)) == newest


def test_sample_shapes_dtypes_and_row_consistency():
    buffer = ReplayBuffer(50, OBS, ACT, seed=1)
    buffer.add(rows(0, 30))
    batch = buffer.sample(64)
    assert batch.obs.shape == batch.next_obs.shape == (64, OBS)
    assert batch.action.shape == (64, ACT)
    assert batch.reward.shape == batch.done.shape == batch.policy_version.shape == (64,)
    for name in ("obs", "action", "reward", "next_obs", "done"):
        assert getattr(batch, name).dtype == np.float32
    assert batch.policy_version.dtype == np.int64
    k = batch.reward
    assert k.min() >= 0 and k.max() <= 29  # only filled rows
    np.testing.assert_array_equal(batch.obs[:, 0], k)  # fields of one row stay together
    np.testing.assert_array_equal(batch.next_obs[:, 3], k + 0.25)
    np.testing.assert_array_equal(batch.policy_version, k.astype(np.int64) * 10)
    batch.obs[:] = -1  # a copy, not a view
    assert buffer._data["obs"].min() >= 0


def test_seeded_sampling_is_deterministic_and_covers_the_buffer():
    a, b, c = (ReplayBuffer(100, OBS, ACT, seed=s) for s in (3, 3, 4))
    for buffer in (a, b, c):
        buffer.add(rows(0, 100))
    ra, rb, rc = (buf.sample(2000).reward for buf in (a, b, c))
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(ra, rc)
    counts = np.bincount(ra.astype(int), minlength=100)
    assert counts.min() > 0 and counts.max() < 60  # uniform: 20 expected per row


def test_add_validates_shapes_and_empty_sample_raises():
    buffer = ReplayBuffer(10, OBS, ACT)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1)
    bad = rows(0, 3)
    bad.obs = bad.obs[:, :4]
    with pytest.raises(ValueError, match="batch.obs has shape"):
        buffer.add(bad)
    assert len(buffer) == 0


def test_state_dict_round_trip_including_rng():
    buffer = ReplayBuffer(8, OBS, ACT, seed=5)
    buffer.add(rows(0, 11))
    buffer.sample(3)  # advance the RNG
    state = buffer.state_dict()
    restored = ReplayBuffer(8, OBS, ACT, seed=99)
    restored.load_state_dict(state)
    assert len(restored) == 8 and restored.inserted_total == 11 and stored_ids(restored) == stored_ids(buffer)
    np.testing.assert_array_equal(restored.sample(20).obs, buffer.sample(20).obs)
    restored.add(rows(11, 2))
    buffer.add(rows(11, 2))
    assert stored_ids(restored) == stored_ids(buffer)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(9, OBS, ACT).load_state_dict(state)


@pytest.mark.parametrize("n", [0, 3, 13])  # empty, partly filled, wrapped
def test_snapshot_round_trip(tmp_path, n):
    buffer = ReplayBuffer(10, OBS, ACT, seed=2)
    buffer.add(rows(0, n))
    if n:
        buffer.sample(4)
    path = tmp_path / "replay.arrow"
    buffer.save_snapshot(path)
    restored = ReplayBuffer.from_snapshot(path)
    assert (restored.capacity, len(restored), restored.inserted_total) == (10, len(buffer), n)
    for name in Batch.FIELDS:
        np.testing.assert_array_equal(restored._data[name][: len(buffer)], buffer._data[name][: len(buffer)])
    if n:
        np.testing.assert_array_equal(restored.sample(50).reward, buffer.sample(50).reward)
    restored.add(rows(n, 4))
    buffer.add(rows(n, 4))
    assert stored_ids(restored) == stored_ids(buffer)


@pytest.mark.parametrize("filled", [7, 23])  # a ring not yet full, a wrapped one
@pytest.mark.parametrize("n", [0, 4, 30])
def test_keep_newest_keeps_the_latest_rows_in_order_and_goes_on_filling(filled, n):
    buffer = ReplayBuffer(10, OBS, ACT, seed=3)
    buffer.add(rows(0, filled))
    rng_before = buffer.rng_state()
    newest = list(range(filled))[-10:][-n:] if n else []  # what the ring held, oldest first
    buffer.keep_newest(n)
    assert stored_ids(buffer) == newest and buffer.inserted_total == filled
    assert buffer.rng_state() == rng_before
    for name in Batch.FIELDS:  # every field moved with its row
        np.testing.assert_array_equal(
            buffer._data[name][: len(buffer)], getattr(rows(0, filled), name)[newest]
        )
    buffer.add(rows(100, 3))  # the next rows follow the kept ones (a full ring overwrites the oldest)
    expected = (newest + [100, 101, 102])[-10:]
    assert sorted(stored_ids(buffer)) == sorted(expected) and len(buffer) == len(expected)


def test_compressed_snapshot_is_smaller_and_reads_back_the_same(tmp_path):
    buffer = ReplayBuffer(4000, OBS, ACT, seed=1)
    buffer.add(rows(0, 3000))
    plain, packed = tmp_path / "plain.arrow", tmp_path / "zstd.arrow"
    buffer.save_snapshot(plain)
    buffer.save_snapshot(packed, compression="zstd")
    assert packed.stat().st_size < plain.stat().st_size / 2  # row numbers repeated across columns
    a, b = ReplayBuffer.from_snapshot(plain), ReplayBuffer.from_snapshot(packed)
    for name in Batch.FIELDS:
        np.testing.assert_array_equal(a._data[name][: len(a)], b._data[name][: len(b)])
    np.testing.assert_array_equal(a.sample(20).reward, b.sample(20).reward)


def test_snapshot_overwrite_is_atomic_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "replay.arrow"
    buffer = ReplayBuffer(10, OBS, ACT)
    buffer.add(rows(0, 4))
    buffer.save_snapshot(path)
    buffer.add(rows(4, 4))
    buffer.save_snapshot(path)
    assert [p.name for p in tmp_path.iterdir()] == ["replay.arrow"]
    assert len(ReplayBuffer.from_snapshot(path)) == 8


@pytest.fixture
def snapshot(tmp_path):
    buffer = ReplayBuffer(64, OBS, ACT)
    buffer.add(rows(0, 50))
    path = tmp_path / "replay.arrow"
    buffer.save_snapshot(path)
    return path


def test_truncated_snapshot_raises_clear_error(snapshot):
    data = snapshot.read_bytes()
    snapshot.write_bytes(data[: len(data) // 2])
    with pytest.raises(SnapshotError, match="truncated or corrupt"):
        ReplayBuffer(64, OBS, ACT).load_snapshot(snapshot)
    with pytest.raises(SnapshotError):
        ReplayBuffer.from_snapshot(snapshot)


def test_corrupt_snapshot_payload_raises_clear_error(snapshot):
    data = bytearray(snapshot.read_bytes())
    # flip a byte inside the float data of the reward column (value 17.0 -> garbage)
    marker = np.float32(17.0).tobytes()
    offset = bytes(data).index(np.arange(17, 20, dtype=np.float32).tobytes())
    data[offset : offset + 4] = bytes(b ^ 0xFF for b in marker)
    snapshot.write_bytes(bytes(data))
    target = ReplayBuffer(64, OBS, ACT)
    with pytest.raises(SnapshotError, match="corrupt"):
        target.load_snapshot(snapshot)
    assert len(target) == 0  # nothing half-loaded


def test_snapshot_of_another_shape_or_missing_file_raises(snapshot, tmp_path):
    with pytest.raises(SnapshotError, match="obs_dim"):
        ReplayBuffer(64, OBS + 1, ACT).load_snapshot(snapshot)
    with pytest.raises(SnapshotError, match="not found"):
        ReplayBuffer(64, OBS, ACT).load_snapshot(tmp_path / "nope.arrow")
    (tmp_path / "junk.arrow").write_bytes(b"not arrow at all")
    with pytest.raises(SnapshotError, match="truncated or corrupt"):
        ReplayBuffer(64, OBS, ACT).load_snapshot(tmp_path / "junk.arrow")
