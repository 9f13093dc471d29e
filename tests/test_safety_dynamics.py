"""The safety filter's "lag" dynamics (``rvop_dist.safety.filter``): lines that constrain where
the robot will be, checked against hand-derived cases, property tests of the line mapping, and
in closed loop in MuJoCo against policies that try to collide (the short version of
``tools/safety_guarantee.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.geometry2d import det
from rvop_dist.safety import SafetyConfig, safe_velocities, safe_velocity
from rvop_dist.safety.filter import (
    MIN_CONTACT_TIME,
    brake_along_heading,
    contact_time,
    convergence,
    lag_lines,
    solve,
)

R, VMAX = 0.2, 1.0


def test_convergence_is_the_start_velocitys_share_of_the_mean() -> None:
    when = np.array([1.0, 0.1, 1e-6, 100.0])
    # (delta / t)(1 - exp(-t / delta)) at delta 0.5 by hand: 0.5 (1 - e^-2), 5 (1 - e^-0.2), -> 1, -> delta/t
    expected = [0.5 * (1 - math.exp(-2)), 5 * (1 - math.exp(-0.2)), 1.0, 0.005]
    np.testing.assert_allclose(convergence(0.5, when), expected, rtol=1e-6)
    assert not convergence(0.0, when).any()  # no lag: the command is the velocity


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.0, 0.95),
    st.floats(0.0, 0.95),
)
def test_a_lag_line_holds_the_command_exactly_where_the_mean_velocity_holds_the_line(
    seed: int, k_f: float, k_s: float
) -> None:
    rng = np.random.default_rng(seed)
    b, lines = 4, 5
    points = rng.normal(size=(b, lines, 2))
    dirs = rng.normal(size=(b, lines, 2))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    v0, heading = rng.normal(size=(b, 2)), rng.uniform(-np.pi, np.pi, b)
    mapped = lag_lines(points, dirs, v0, heading, np.broadcast_to([k_f, k_s], (b, lines, 2)).copy())
    h = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    across = np.stack([-h[:, 1], h[:, 0]], axis=1)
    K = k_f * h[:, :, None] * h[:, None, :] + k_s * across[:, :, None] * across[:, None, :]
    for v in rng.normal(scale=2.0, size=(30, b, 2)):
        w = v - np.einsum("bij,bj->bi", K, v - v0)  # (I - K) v + K v0
        before = det(dirs, points - w[:, None, :])
        after = det(mapped[1], mapped[0] - v[:, None, :])
        clear = np.abs(before) > 1e-9  # away from the line: the same side, exactly
        assert np.array_equal((before <= 0)[clear], (after <= 0)[clear])


def test_without_lag_the_lines_are_the_commanded_velocitys() -> None:
    rng = np.random.default_rng(1)
    points, dirs = rng.normal(size=(3, 4, 2)), rng.normal(size=(3, 4, 2))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    p, d = lag_lines(points, dirs, rng.normal(size=(3, 2)), rng.normal(size=3), np.zeros((3, 4, 2)))
    np.testing.assert_allclose(d, dirs, atol=1e-12)
    np.testing.assert_allclose(det(d, p - points), 0.0, atol=1e-12)  # the same line


def test_contact_time_by_hand() -> None:
    rel_pos = np.array([[[2.0, 0.0], [2.0, 0.0], [0.3, 0.0], [2.0, 0.0], [0.0, 3.0]]])
    rel_vel = np.array([[[2.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.2, 0.0], [1.0, 0.0]]])
    t = contact_time(rel_pos, rel_vel, np.full((1, 5), 0.4), horizon=2.0)
    # head-on: gap 1.6 at 2 m/s; receding; overlapping; too slow to meet within the horizon; a miss
    np.testing.assert_allclose(t, [[0.8, 2.0, MIN_CONTACT_TIME, 2.0, 2.0]])


def test_braking_is_along_the_heading_and_the_least_violating_speed() -> None:
    # two lines no velocity meets: v_x <= -0.2 and v_x >= 0.4 (allowed side on the left)
    points = np.array([[[-0.2, 0.0], [0.4, 0.0]]])
    dirs = np.array([[[0.0, -1.0], [0.0, 1.0]]])
    heading = np.array([0.5])
    v = brake_along_heading(points, dirs, np.ones((1, 2), bool), heading, VMAX)
    assert det(np.array([np.cos(0.5), np.sin(0.5)]), v[0]) == pytest.approx(0.0, abs=1e-15)
    # along the heading v_x = s cos 0.5; the worst violation max(s c + 0.2, 0.4 - s c) is least at s c = 0.1
    s = np.hypot(*v[0])
    assert s * math.cos(0.5) == pytest.approx(0.1, abs=VMAX / 40)
    assert 0.0 <= s <= VMAX


def test_an_infeasible_robot_brakes_along_its_heading_without_a_sideways_command() -> None:
    # a robot boxed in by four neighbours closer than the margin, pushing in: no velocity meets all
    pos = np.array([[0.0, 0.0], [0.41, 0.0], [-0.41, 0.0], [0.0, 0.41], [0.0, -0.41]])
    vel = np.array([[0.3, 0.1], [-0.5, 0.0], [0.5, 0.0], [0.0, -0.5], [0.0, 0.5]])
    heads = np.array([0.3, np.pi, 0.0, -np.pi / 2, np.pi / 2])
    active = np.array([True, False, False, False, False])  # the others: unaware, full avoidance
    out = safe_velocities(
        pos, vel, np.array([[1.0, 0.0]] * 5), radius=R, max_speed=VMAX, active=active, headings=heads
    )
    assert not out.feasible[0]
    h = np.array([math.cos(0.3), math.sin(0.3)])
    assert det(h, out.velocities[0]) == pytest.approx(0.0, abs=1e-12) and out.velocities[0] @ h >= 0.0


def test_a_changed_command_keeps_the_robots_forward_side_where_the_other_lines_allow_it() -> None:
    # heading +x; lines (allowed on the left of d): v_y >= 0.3, and in a second row v_x <= -0.2
    points = np.array([[[0.0, 0.3]], [[-0.2, 0.0]]])
    dirs = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])
    valid = np.ones((2, 1), bool)
    commands = np.array([[-0.5, 0.0], [-0.1, 0.5]])  # both behind the robot, both cut by their line
    heads = np.zeros(2)
    plain = solve(points, dirs, valid, 0, commands, VMAX, heads, keep_forward=False)
    forward = solve(points, dirs, valid, 0, commands, VMAX, heads, keep_forward=True)
    np.testing.assert_allclose(plain.velocities, [[-0.5, 0.3], [-0.2, 0.5]], atol=1e-12)
    # row 0 by hand: the point of {v_y >= 0.3, v_x >= 0} nearest (-0.5, 0) is (0, 0.3)
    np.testing.assert_allclose(forward.velocities[0], [0.0, 0.3], atol=1e-12)
    # row 1: v_x <= -0.2 leaves no forward velocity, so the other lines' optimum stands, feasible
    np.testing.assert_allclose(forward.velocities[1], plain.velocities[1], atol=1e-12)
    assert forward.feasible.all() and forward.changed.all()
    # a command behind the robot that meets every line is the policy's: it passes unchanged
    passing = solve(points[:1], dirs[:1], valid[:1], 0, np.array([[-0.5, 0.5]]), VMAX, heads[:1], True)
    assert not passing.changed[0] and passing.velocities[0].tolist() == [-0.5, 0.5]


def test_a_robot_moving_fast_at_a_near_neighbour_is_told_to_slow_before_the_holonomic_filter_would() -> None:
    # A at 1 m/s along +x, B parked 0.6 m ahead, slightly off axis: A's command keeps its speed.
    kwargs = dict(radius=R, max_speed=VMAX, active=np.array([True, False]))
    pos = np.array([[0.0, 0.0], [0.6, 0.3]])
    vel = np.array([[1.0, 0.0], [0.0, 0.0]])
    cmd = np.array([[0.8, -0.3], [0.0, 0.0]])  # veer right, away from B, barely slower
    holonomic = safe_velocities(pos, vel, cmd, **kwargs, config=SafetyConfig(dynamics="holonomic"))
    lag = safe_velocities(pos, vel, cmd, **kwargs, headings=np.zeros(2))
    assert not holonomic.changed[0]  # as if the robot were already going that way
    assert lag.changed[0] and lag.velocities[0, 0] < cmd[0, 0]  # it is not: slow down along x


def test_one_robot_form_equals_scene_form_with_the_lag() -> None:
    rng = np.random.default_rng(3)
    n = 12
    pos, vel = rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(-1, 1, (n, 2))
    cmd, heads = rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n)
    scene = safe_velocities(pos, vel, cmd, radius=R, max_speed=VMAX, headings=heads)
    from rvop_dist.safety import Neighbours

    for i in range(n):
        others = np.arange(n) != i
        one = safe_velocity(
            pos[i],
            vel[i],
            cmd[i],
            radius=R,
            max_speed=VMAX,
            neighbours=Neighbours(pos[others], vel[others], R),
            heading=heads[i],
        )
        np.testing.assert_allclose(one.velocity, scene.velocities[i], atol=1e-12)
        assert one.feasible == scene.feasible[i]


# --------------------------------------------------------------------------- closed loop, MuJoCo


@pytest.mark.parametrize("dynamics, most", [("lag", 0), ("holonomic", None)])
def test_robots_driving_at_each_other_through_the_filter_never_touch(dynamics: str, most: int | None) -> None:
    """20 robots on a circle, each driving at its nearest neighbour at full speed, 8 s. Through the
    lag filter no contact starts; the holonomic filter on the same episode lets robots touch, so
    this test would catch a filter that forgot the robot's dynamics."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import safety_guarantee

    from rvop_dist.config import load_config
    from rvop_dist.env import MultiRobotEnv
    from rvop_dist.eval.adversaries import ChaserPolicy

    cfg = load_config([], ["env.episode_seconds=8"])
    env = MultiRobotEnv(cfg.env, observe=False)
    settings = SafetyConfig.of(cfg.safety)
    from dataclasses import replace

    result = safety_guarantee.episode(
        env, ChaserPolicy(), replace(settings, dynamics=dynamics), "circle:N=20,r=4", 7
    )
    if most is None:
        assert len(result["onsets"]) > 0
    else:
        assert result["onsets"] == []


def test_a_zero_direction_line_stays_one_that_holds_everywhere_without_a_warning() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no 0/0: padding and coincident neighbours give such lines
        p, d = lag_lines(
            np.zeros((1, 2, 2)),
            np.array([[[0.0, 0.0], [1.0, 0.0]]]),
            np.ones((1, 2)),
            np.zeros(1),
            np.full((1, 2, 2), 0.3),
        )
    assert not p[0, 0].any() and not d[0, 0].any() and np.isfinite(p).all()


def test_the_guarantee_benchmark_goes_on_from_its_episodes_file(tmp_path, capsys) -> None:
    """A stopped ``tools/safety_guarantee.py`` run is rerun with the same command: the episodes in
    its file are read back, not run again, and the counts are the same; a cut last line reruns."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import safety_guarantee

    log = tmp_path / "episodes.jsonl"
    argv = ["--episodes", "2", "--filters", "lag", "--adversaries", "chaser", "--scenes", "circle:N=4,r=1"]
    argv += ["--seconds", "0.4", "--episodes-file", str(log), "--json", str(tmp_path / "a.json")]
    assert safety_guarantee.main(argv) == 0
    lines = log.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0])["k"] == 0
    log.write_text(lines[0] + "\n" + lines[1][:20])  # stopped while writing the second episode
    assert safety_guarantee.main([*argv[:-1], str(tmp_path / "b.json")]) == 0
    assert len(log.read_text().splitlines()) == 3  # the cut line, then episode 1 run again
    first, again = (json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json"))
    assert [{**r, "seconds": 0} for r in first] == [{**r, "seconds": 0} for r in again]
    other_seed = [*argv, "--seed", "1"]  # another seed: nothing in the file is its
    assert safety_guarantee.main(other_seed) == 0 and len(log.read_text().splitlines()) == 5


@settings(max_examples=200, deadline=None)
@given(
    v=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    v0=st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)),
    heading=st.floats(-3.2, 3.2),
    k_f=st.floats(0, 1),
    k_s=st.floats(0, 1),
)
def test_the_mean_velocity_is_never_faster_than_the_bound_the_braking_lines_are_pruned_with(
    v, v0, heading, k_f, k_s
) -> None:
    """w = (I - K) v + K v0, K = k_f h h^T + k_s h' h'^T, |v| <= v_max: |w| <= hypot(v_max, |v0|),
    the bound past which a braking line cannot bind (filter._lines drops those)."""
    v_arr, v0_arr = np.array(v), np.array(v0)
    if np.hypot(*v_arr) > 1.0:
        v_arr = v_arr / np.hypot(*v_arr)
    h = np.array([np.cos(heading), np.sin(heading)])
    across = np.array([-h[1], h[0]])
    k = k_f * np.outer(h, h) + k_s * np.outer(across, across)
    w = (np.eye(2) - k) @ v_arr + k @ v0_arr
    assert np.hypot(*w) <= np.sqrt(1.0 + v0_arr @ v0_arr) + 1e-12
