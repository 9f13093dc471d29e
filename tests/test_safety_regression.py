"""Regression reference of the safety filter: the commands the filter gave before its speed-up
(commit c3519f3, the code the 100-episode table was computed with), recorded in
``tests/data/safety_reference.npz``, against what the current code gives on the same inputs:
seeded random scenes (dense crowds, overlaps, infeasible cases, obstacles of every kind, parked
robots, truncation by O_max and range), one-robot calls, and the states of a recorded MuJoCo
episode of scene 6-2. Every output must be bit-identical.

Re-record (only on purpose, when what the filter computes is meant to change):

    .venv/bin/python tests/test_safety_regression.py
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import static_contours
from rvop_dist.safety import Neighbours, SafetyConfig, filter_actions, safe_velocity

REFERENCE = Path(__file__).with_name("data") / "safety_reference.npz"
R, VMAX = 0.2, 1.0


def random_obstacles(rng: np.random.Generator, box: float) -> Obstacles:
    circles = np.column_stack([rng.uniform(-box, box, (3, 2)), rng.uniform(0.1, 0.5, 3)])
    polygons = []
    for _ in range(2):
        k = int(rng.integers(3, 7))
        angles = np.sort(rng.uniform(0, 2 * np.pi, k))
        polygons.append(
            rng.uniform(-box, box, 2)
            + rng.uniform(0.2, 0.6) * np.column_stack([np.cos(angles), np.sin(angles)])
        )
    walls = np.column_stack([rng.uniform(-box, box, (2, 2)), rng.uniform(-box, box, (2, 2))])
    return Obstacles(
        circles=circles[: rng.integers(0, 4)],
        polygons=tuple(polygons[: rng.integers(0, 3)]),
        walls=walls[: rng.integers(0, 3)],
    )


def scene_problems(count: int, seed: int) -> Iterator[tuple[tuple[Any, ...], dict[str, Any]]]:
    """Arguments of ``filter_actions`` for random scenes."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = int(rng.integers(1, 40))
        box = rng.uniform(0.5, 4.0)
        pos = rng.uniform(-box, box, (n, 2))
        vel = rng.uniform(-1, 1, (n, 2)) * VMAX
        actions = rng.uniform(-1.2, 1.2, (n, 2))
        if rng.random() < 0.3:  # some commands tiny or exactly zero
            actions[rng.random(n) < 0.3] = 0.0
        heads = rng.uniform(-np.pi, np.pi, n)
        config = SafetyConfig(
            margin=float(rng.choice([0.0, 0.03, 0.1])),
            horizon=float(rng.choice([0.5, 1.0, 2.0])),
            obstacle_horizon=None if rng.random() < 0.5 else float(rng.uniform(0.5, 2.0)),
        )
        kwargs: dict[str, Any] = dict(
            radius=R,
            max_speed=VMAX,
            active=rng.random(n) < 0.85,
            contours=static_contours(random_obstacles(rng, box), R) if rng.random() < 0.7 else None,
            config=config,
            max_neighbours=int(rng.choice([0, 1, 4, 16])),
            sensing_range=float(rng.choice([np.inf, 1.0, 3.0])),
        )
        yield (actions, heads, pos, vel), kwargs


def single_problems(count: int, seed: int) -> Iterator[tuple[tuple[Any, ...], dict[str, Any]]]:
    """Arguments of ``safe_velocity`` for one robot with random neighbours."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        k = int(rng.integers(0, 24))
        box = rng.uniform(0.5, 3.0)
        nb = Neighbours(
            rng.uniform(-box, box, (k, 2)),
            rng.uniform(-1, 1, (k, 2)),
            rng.uniform(0.05, 0.4, k),
            reciprocal=rng.random(k) < 0.7,
        )
        contours = static_contours(random_obstacles(rng, box), R) if rng.random() < 0.5 else None
        args = (rng.uniform(-0.5, 0.5, 2), rng.uniform(-1, 1, 2), rng.uniform(-1.2, 1.2, 2))
        kwargs = dict(
            radius=R,
            max_speed=VMAX,
            neighbours=nb,
            contours=contours,
            config=SafetyConfig(margin=0.03, horizon=float(rng.choice([1.0, 2.0]))),
            max_neighbours=16,
        )
        yield args, kwargs


def episode_problems() -> Iterator[tuple[tuple[Any, ...], dict[str, Any]]]:
    """``filter_actions`` on the states of a filtered noisy goal-seeking MuJoCo episode of 6-2
    (``tools/bench_safety.record``, 150 control steps)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import bench_safety

    config = SafetyConfig()
    env, states = bench_safety.record("6-2", 150, 0.5, 0, config)
    for pos, vel, head, _, actions, active in states:
        yield (actions, head, pos, vel), bench_safety.filter_kwargs(env, config, active)


def outputs() -> dict[str, np.ndarray]:
    """Every output of the filter on every reference problem, stacked per field."""
    rows: dict[str, list[np.ndarray]] = {}

    def add(name: str, *values: Any) -> None:
        for field, value in zip(
            ("actions", "velocities", "changed", "feasible", "violation"), values, strict=True
        ):
            rows.setdefault(f"{name}_{field}", []).append(np.asarray(value))

    for group, problems in (("scene", scene_problems(300, 1)), ("episode", episode_problems())):
        for args, kwargs in problems:
            acts, out = filter_actions(*args, **kwargs)
            add(group, acts, *out)
    for args, kwargs in single_problems(400, 2):
        out1 = safe_velocity(*args, **kwargs)
        add("single", np.zeros(2), out1.velocity, out1.changed, out1.feasible, out1.violation)
    return {k: np.concatenate([np.atleast_1d(v) for v in vs]) for k, vs in rows.items()}


def test_the_filter_gives_the_recorded_commands_bit_for_bit() -> None:
    reference = np.load(REFERENCE)
    now = outputs()
    assert sorted(now) == sorted(reference.files)
    for key in reference.files:
        np.testing.assert_array_equal(now[key], reference[key], err_msg=key, strict=True)
    # the reference is not trivial: the filter acted, and some problems were infeasible
    assert reference["scene_changed"].mean() > 0.2 and (~reference["scene_feasible"]).any()
    assert reference["episode_changed"].any() and reference["single_changed"].any()


if __name__ == "__main__":
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **outputs())
    print(f"recorded {REFERENCE}")
