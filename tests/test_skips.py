"""The suite's rule that a skip fails the run unless allowed (``allowed_skips`` in pyproject.toml),
so that a missing test extra or a test that stopped running shows as red, not as an ``s``."""

from __future__ import annotations

from conftest import unexpected_skips


def test_a_skip_is_unexpected_unless_listed_by_id_or_prefix() -> None:
    skipped = ["tests/test_a.py::test_x", "tests/test_b.py::test_y[1]", "tests/test_c.py::test_z"]
    allowed = ["tests/test_a.py::test_x: needs a display", "tests/test_b.py::test_y*: one case only"]
    assert unexpected_skips(skipped, allowed) == ["tests/test_c.py::test_z"]
    assert unexpected_skips(skipped, []) == skipped
    assert unexpected_skips([], allowed) == []
    # an id is matched whole: a listed test does not allow its longer-named neighbour
    assert unexpected_skips(["tests/test_a.py::test_xy"], allowed) == ["tests/test_a.py::test_xy"]
