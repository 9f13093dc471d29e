"""Evaluation metrics and confidence intervals on hand-built trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvop_dist.eval.intervals import bootstrap_interval, wilson_interval
from rvop_dist.eval.metrics import EpisodeRecord, aggregate, episode_metrics, obstacle_distance
from rvop_dist.layout import Obstacles

R = 0.2
DT = 0.5


def record(
    paths: list[list[tuple[float, float]]], *, goals, reached, collisions=(), limit=None, obstacles=None
) -> EpisodeRecord:
    """paths[i] = robot i's states 0..T; collisions = (state, robot) pairs (state >= 1)."""
    pos = np.transpose(np.array(paths, dtype=float), (1, 0, 2))  # (T+1, N, 2)
    collided = np.zeros((len(pos) - 1, pos.shape[1]), bool)
    for state, robot in collisions:
        collided[state - 1, robot] = True
    return EpisodeRecord(
        positions=pos,
        velocities=np.gradient(pos, DT, axis=0),
        collided=collided,
        reached_step=np.array(reached),
        goals=np.array(goals, float),
        dt=DT,
        max_speed=1.0,
        time_limit_steps=limit or len(pos) - 1,
        obstacles=obstacles,
    )


def clean_episode() -> EpisodeRecord:
    """Robot 0: an L to (1, 1) in 4 steps, then drifts while parked. Robot 1: straight, 6 steps."""
    r0 = [(0, 0), (0.5, 0), (1, 0), (1, 0.5), (1, 1), (1, 1.1), (1, 1.3)]
    r1 = [(3, 0), (3, 0.5), (3, 1), (3, 1.5), (3, 2), (3, 2.5), (3, 3)]
    return record([r0, r1], goals=[(1, 1), (3, 3)], reached=[4, 6])


def test_clean_arrival_hand_computed() -> None:
    m = episode_metrics(clean_episode(), R)
    np.testing.assert_array_equal(m["success"], [True, True])
    np.testing.assert_allclose(m["time_to_goal"], [2.0, 3.0])
    np.testing.assert_allclose(m["path_length"], [2.0, 3.0])  # the drift after arrival is not counted
    np.testing.assert_allclose(m["extra_distance"], [math.sqrt(2.0), 1.0])
    np.testing.assert_allclose(m["average_speed"], [1.0, 1.0])
    # Closest approach (1, y) vs (3, y + 1): sqrt(5) centre distance, minus two radii.
    np.testing.assert_allclose(m["min_robot_separation"], [math.sqrt(5) - 2 * R] * 2)
    assert m["episode_success"] and not m["episode_collision"]
    assert m["episode_time"] == pytest.approx(3.0)
    assert np.all(np.isinf(m["min_obstacle_clearance"]))


def test_collision_then_never_arrives() -> None:
    path = [(0, 0), (0.5, 0), (1, 0), (1, 0), (1, 0)]
    m = episode_metrics(record([path], goals=[(3, 0)], reached=[-1], collisions=[(2, 0)]), R)
    assert m["collided"][0] and not m["arrived"][0] and not m["success"][0] and not m["timeout"][0]
    assert math.isnan(m["time_to_goal"][0]) and math.isnan(m["average_speed"][0])
    assert m["path_length"][0] == pytest.approx(1.0)
    assert m["episode_collision"] and not m["episode_success"] and math.isnan(m["episode_time"])


def test_timeout_and_arrival_after_the_time_limit() -> None:
    path = [(0, 0), (0.5, 0), (1, 0), (1.5, 0), (2, 0), (2.5, 0)]
    # Reaches at state 5 but the limit is 4 steps; the collision at state 5 is past the limit too.
    m = episode_metrics(record([path], goals=[(2.5, 0)], reached=[5], collisions=[(5, 0)], limit=4), R)
    assert m["timeout"][0] and not m["arrived"][0] and not m["collided"][0]
    assert m["path_length"][0] == pytest.approx(2.0)  # measured up to the limit


def test_arrival_after_collision_is_not_success_but_counts_as_arrival() -> None:
    path = [(0, 0), (0.5, 0), (1, 0), (1.5, 0)]
    m = episode_metrics(record([path], goals=[(1.5, 0)], reached=[3], collisions=[(1, 0)]), R)
    assert m["arrived"][0] and m["collided"][0] and not m["success"][0]
    # A collision in the arrival state itself also spoils the success.
    m = episode_metrics(record([path], goals=[(1.5, 0)], reached=[3], collisions=[(3, 0)]), R)
    assert m["collided"][0] and not m["success"][0]


def test_collision_after_arrival_does_not_count() -> None:
    path = [(0, 0), (0.5, 0), (1, 0), (1, 0), (1, 0)]
    m = episode_metrics(record([path], goals=[(1, 0)], reached=[2], collisions=[(4, 0)]), R)
    assert m["success"][0] and not m["collided"][0]


def test_obstacle_clearance_and_signed_distance() -> None:
    obstacles = Obstacles(
        circles=np.array([[1.0, 1.0, 0.3]]),
        polygons=(np.array([[5.0, 0.0], [6.0, 0.0], [6.0, 1.0], [5.0, 1.0]]),),
        walls=np.array([[0.0, -2.0, 4.0, -2.0]]),
    )
    pts = np.array([[1.0, 0.0], [5.5, 0.25], [2.0, -1.5], [7.0, 0.5]])
    np.testing.assert_allclose(obstacle_distance(pts, obstacles), [0.7, -0.25, 0.5, 1.0])
    path = [(0, 0), (0.5, 0), (1, 0), (1.5, 0)]
    m = episode_metrics(record([path], goals=[(1.5, 0)], reached=[3], obstacles=obstacles), R)
    assert m["min_obstacle_clearance"][0] == pytest.approx(0.7 - R)
    assert m["min_separation"][0] == pytest.approx(0.7 - R)  # no other robot


def test_aggregate_over_two_episodes() -> None:
    a = clean_episode()
    # Episode b: robot 0 arrives after a collision, robot 1 times out.
    r0 = [(0, 0), (0.5, 0), (1, 0), (1, 0), (1, 0), (1, 0), (1, 0)]
    r1 = [(0, 5), (0, 5), (0, 5), (0, 5), (0, 5), (0, 5), (0, 5)]
    b = record([r0, r1], goals=[(1, 0), (9, 9)], reached=[2, -1], collisions=[(1, 0)])
    out = aggregate([a, b], robot_radius=R, n_boot=200)
    assert out["num_episodes"] == 2 and out["num_robots"] == 4
    assert out["robot_success_rate"] == pytest.approx(0.5)
    assert out["arrival_rate"] == pytest.approx(0.75)
    assert out["robot_collision_rate"] == pytest.approx(0.25)
    assert out["timeout_rate"] == pytest.approx(0.25)
    assert out["episode_success_rate"] == pytest.approx(0.5)
    bounds = (out["episode_success_rate_lo"], out["episode_success_rate_hi"])
    assert bounds == pytest.approx(wilson_interval(1, 2))
    assert out["episode_collision_rate"] == pytest.approx(0.5)
    assert out["avg_speed"] == pytest.approx(1.0) and out["avg_speed_norm"] == pytest.approx(1.0)
    assert out["extra_distance"] == pytest.approx((math.sqrt(2) + 1) / 2)
    assert out["time_to_goal"] == pytest.approx(2.5)
    assert out["episode_time"] == pytest.approx(3.0)
    assert out["robot_success_rate_lo"] <= 0.5 <= out["robot_success_rate_hi"]
    assert out["min_separation"] == pytest.approx(math.sqrt(5) - 2 * R)


def test_record_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match="collided"):
        EpisodeRecord(
            positions=np.zeros((3, 2, 2)),
            velocities=np.zeros((3, 2, 2)),
            collided=np.zeros((3, 2), bool),
            reached_step=np.array([-1, -1]),
            goals=np.zeros((2, 2)),
            dt=0.1,
            max_speed=1.0,
            time_limit_steps=2,
        )


# --------------------------------------------------------------------------- intervals


@pytest.mark.parametrize(
    "k, n, lo, hi",
    [
        (0, 10, 0.0, 0.27754),
        (10, 10, 0.72246, 1.0),
        (5, 10, 0.23659, 0.76341),
        (99, 100, 0.94551, 0.99823),
        (90, 100, 0.82563, 0.94477),
    ],
)
def test_wilson_known_values(k: int, n: int, lo: float, hi: float) -> None:
    assert wilson_interval(k, n) == pytest.approx((lo, hi), abs=1e-5)


def test_wilson_rejects_bad_counts() -> None:
    with pytest.raises(ValueError):
        wilson_interval(11, 10)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_bootstrap_is_deterministic_by_seed_and_ignores_zero_weight_episodes() -> None:
    rng = np.random.default_rng(0)
    values, weights = rng.random(30), rng.integers(1, 10, 30).astype(float)
    assert bootstrap_interval(values, weights, seed=3) == bootstrap_interval(values, weights, seed=3)
    assert bootstrap_interval(values, weights, seed=3) != bootstrap_interval(values, weights, seed=4)
    padded = bootstrap_interval(np.r_[values, np.nan], np.r_[weights, 0.0], seed=3)
    assert all(np.isfinite(padded))
    assert all(math.isnan(x) for x in bootstrap_interval([np.nan], [0.0]))


def test_bootstrap_coverage_with_independent_robots() -> None:
    rng = np.random.default_rng(1)
    p, episodes, robots = 0.8, 40, 5
    hits = 0
    for trial in range(200):
        frac = rng.binomial(robots, p, episodes) / robots
        lo, hi = bootstrap_interval(frac, np.full(episodes, robots), n_boot=400, seed=trial)
        hits += lo <= p <= hi
    assert 0.88 <= hits / 200 <= 0.99


def test_bootstrap_is_wider_than_binomial_when_robots_fail_together() -> None:
    # Whole episodes succeed or fail: 100 robot outcomes but only 10 independent trials.
    frac = np.array([1.0] * 7 + [0.0] * 3)
    lo, hi = bootstrap_interval(frac, np.full(10, 10.0), n_boot=2000)
    naive_lo, naive_hi = wilson_interval(70, 100)
    assert hi - lo > 1.5 * (naive_hi - naive_lo)
