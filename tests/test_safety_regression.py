"""Regression reference of the safety filter: the commands the filter gave before its speed-up
(commit c3519f3, the code the 100-episode table was computed with), recorded in
``tests/data/safety_reference.npz``, against what the current code gives on the same inputs:
seeded random scenes (dense crowds, overlaps, infeasible cases, obstacles of every kind, parked
robots, truncation by O_max and range), one-robot calls, and the states of a recorded MuJoCo
episode of scene 6-2 (stored in the file, so that no re-simulation enters the comparison).

The reference was recorded on another machine. numpy picks its SIMD kernels by CPU (AVX-512 sums,
trig and divisions round differently from AVX2), so the outputs are compared to a tolerance, not
bit for bit: floats to ``RTOL`` relative plus ``ATOL`` m/s, which is far below any change a code
edit makes (a changed line moves commands by 1e-3 m/s and more) and far above the 3e-13 m/s that
rounding gives across CPUs. A yes/no output (``changed``, ``feasible``) may only differ where its
decision lay within that tolerance: a command that was moved by at most ATOL, a problem violated by
at most ATOL. ``compare`` is tested on its own below, on a reference perturbed both ways.

Re-record (only on purpose, when what the filter computes is meant to change):

    .venv/bin/python tests/test_safety_regression.py
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rvop_dist.config import EnvConfig
from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import static_contours
from rvop_dist.safety import Neighbours, SafetyConfig, command_velocity, filter_actions, safe_velocity
from rvop_dist.scenes.generators import make_layout

REFERENCE = Path(__file__).with_name("data") / "safety_reference.npz"
# The reference is the filter's "holonomic" dynamics: the lines on the commanded velocity, as the
# filter computed them before the dynamics-aware "lag" lines (tested in tests/test_safety.py).
HOLONOMIC = SafetyConfig(dynamics="holonomic")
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
            dynamics="holonomic",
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
            config=SafetyConfig(margin=0.03, horizon=float(rng.choice([1.0, 2.0])), dynamics="holonomic"),
            max_neighbours=16,
        )
        yield args, kwargs


EPISODE_FIELDS = ("positions", "velocities", "headings", "actions", "active")


def record_episode() -> dict[str, np.ndarray]:
    """The states of a filtered noisy goal-seeking MuJoCo episode of 6-2 (``tools/bench_safety``'s
    ``record``, 150 control steps), stacked per field with the step of each row: the inputs of
    ``episode_problems``, stored in the reference file."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import bench_safety

    _, states = bench_safety.record("6-2", 150, 0.5, 0, HOLONOMIC)
    stored = {
        f"input_episode_{k}": np.concatenate([state[j] for state in states])
        for k, j in zip(EPISODE_FIELDS, (0, 1, 2, 4, 5), strict=True)  # state[3]: yaw rates, unused
    }
    stored["input_episode_step"] = np.concatenate([np.full(len(s[0]), t) for t, s in enumerate(states)])
    return stored


def episode_problems(inputs: Any) -> Iterator[tuple[tuple[Any, ...], dict[str, Any]]]:
    """``filter_actions`` on the recorded episode states of 6-2, as ``bench_safety.filter_kwargs``."""
    cfg = EnvConfig(scene="6-2")
    layout = make_layout("6-2", np.random.default_rng(0), gate_ratio=cfg.gate_ratio, robot_radius=R)
    contours = static_contours(layout.obstacles, R + cfg.obs.safety_margin)
    step = inputs["input_episode_step"]
    for t in range(int(step.max()) + 1):
        rows = step == t
        pos, vel, head, actions, active = (inputs[f"input_episode_{k}"][rows] for k in EPISODE_FIELDS)
        kwargs = dict(
            radius=cfg.robot.radius,
            max_speed=cfg.robot.max_speed,
            active=active,
            contours=contours,
            config=HOLONOMIC,
            max_neighbours=cfg.obs.max_entities,
            sensing_range=cfg.obs.sensing_range,
        )
        yield (actions, head, pos, vel), kwargs


def outputs(episode_inputs: Any) -> dict[str, np.ndarray]:
    """Every output of the filter on every reference problem, stacked per field."""
    rows: dict[str, list[np.ndarray]] = {}

    def add(name: str, *values: Any) -> None:
        for field, value in zip(
            ("commands", "actions", "velocities", "changed", "feasible", "violation"), values, strict=True
        ):
            rows.setdefault(f"{name}_{field}", []).append(np.asarray(value))

    for group, problems in (("scene", scene_problems(300, 1)), ("episode", episode_problems(episode_inputs))):
        for args, kwargs in problems:
            acts, out = filter_actions(*args, **kwargs)
            actions, heads = args[0], args[1]
            add(group, command_velocity(actions, heads, kwargs["max_speed"]), acts, *out)
    for args, kwargs in single_problems(400, 2):
        out1 = safe_velocity(*args, **kwargs)
        add("single", args[2], np.zeros(2), out1.velocity, out1.changed, out1.feasible, out1.violation)
    return {k: np.concatenate([np.atleast_1d(v) for v in vs]) for k, vs in rows.items()}


RTOL, ATOL = 1e-9, 1e-9  # relative; m/s (velocities, actions and violations alike)


def compare(now: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> list[str]:
    """What differs between two output sets beyond rounding (module docstring), one line each."""
    problems = [] if sorted(now) == sorted(reference) else [f"fields {sorted(now)} != {sorted(reference)}"]
    for key in sorted(set(now) & set(reference)):
        a, b = now[key], reference[key]
        if a.shape != b.shape or a.dtype != b.dtype:
            problems.append(f"{key}: {a.dtype}{a.shape} against recorded {b.dtype}{b.shape}")
        elif a.dtype != bool:
            off = ~np.isclose(a, b, rtol=RTOL, atol=ATOL)
            if off.any():
                worst = np.abs(a - b).max()
                problems.append(f"{key}: {int(off.sum())} values beyond tolerance, worst {worst:.3g}")
    for group in ("scene", "episode", "single"):
        if any(f"{group}_{f}" not in d for d in (now, reference) for f in ("changed", "feasible")):
            continue
        # "changed" may flip only where the filter moved the command by at most ATOL (it sat on
        # a line's edge), "feasible" only where both sides violate by at most ATOL
        rows = len(reference[f"{group}_changed"])  # the one-robot fields are stored flat
        moved = np.abs(reference[f"{group}_velocities"] - reference[f"{group}_commands"])
        moved = moved.reshape(rows, -1).max(axis=1)
        edge = {
            "changed": moved <= ATOL,
            "feasible": (reference[f"{group}_violation"] <= ATOL) & (now[f"{group}_violation"] <= ATOL),
        }
        for name, at_edge in edge.items():
            bad = (now[f"{group}_{name}"] != reference[f"{group}_{name}"]) & ~at_edge
            if bad.any():
                problems.append(f"{group}_{name}: {int(bad.sum())} decisions flipped away from their edge")
    return problems


def load_reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return {k: data[k] for k in data.files}


def test_the_filter_gives_the_recorded_commands_to_rounding() -> None:
    stored = load_reference()
    reference = {k: v for k, v in stored.items() if not k.startswith("input_")}
    assert compare(outputs(stored), reference) == []
    # the reference is not trivial: the filter acted, and some problems were infeasible
    assert reference["scene_changed"].mean() > 0.2 and (~reference["scene_feasible"]).any()
    assert reference["episode_changed"].any() and reference["single_changed"].any()


def test_compare_tolerates_rounding_and_catches_a_real_change() -> None:
    reference = {k: v for k, v in load_reference().items() if not k.startswith("input_")}
    rng = np.random.default_rng(0)
    rounded = {
        k: v if v.dtype == bool else v * (1 + rng.uniform(-1e-12, 1e-12, v.shape)) + 3e-13
        for k, v in reference.items()
    }
    assert compare(rounded, reference) == []
    moved = dict(reference, scene_velocities=reference["scene_velocities"] + 1e-6)
    assert compare(moved, reference) == ["scene_velocities: 11656 values beyond tolerance, worst 1e-06"]
    # a decision far from its edge that flips is a change, however close the floats stay
    flipped = reference["episode_changed"].copy()
    far = np.abs(reference["episode_velocities"] - reference["episode_commands"]).max(axis=1) > 1e-3
    first = np.flatnonzero(far)[0]
    flipped[first] = ~flipped[first]
    assert compare(dict(reference, episode_changed=flipped), reference) == [
        "episode_changed: 1 decisions flipped away from their edge"
    ]
    assert compare({**reference, "extra": np.zeros(1)}, reference)[0].startswith("fields")


if __name__ == "__main__":
    REFERENCE.parent.mkdir(exist_ok=True)
    inputs = record_episode()
    np.savez_compressed(REFERENCE, **inputs, **outputs(inputs))
    print(f"recorded {REFERENCE}")
