"""Robot-frame observation (docs/reference.md#observation-and-rvop): layout, sorting, padding, invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rvop_dist.config import ObsConfig
from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import static_contours
from rvop_dist.obs.observation import SELF_DIM, SLOT_DIM, build_observation, rotate_to_body
from rvop_dist.obs.rvop import compute_rvop

R = 0.2
CFG = ObsConfig()


def observe(positions, headings, velocities, goals, obstacles, yaw_rates=None, cfg=CFG):
    positions = np.asarray(positions, dtype=float)
    n = len(positions)
    result = compute_rvop(
        positions,
        velocities,
        static_contours(obstacles, R),
        robot_radius=R,
        sensing_range=cfg.sensing_range,
        apex=cfg.apex,
    )
    obs = build_observation(
        result,
        positions=positions,
        headings=headings,
        velocities=velocities,
        yaw_rates=np.zeros(n) if yaw_rates is None else yaw_rates,
        goals=goals,
        cfg=cfg,
    )
    return obs, result


def slots(obs):
    return obs[:, SELF_DIM:].reshape(len(obs), -1, SLOT_DIM)


def test_rotate_to_body():
    v = np.array([[[1.0, 0.0], [0.0, 2.0]], [[1.0, 1.0], [3.0, 0.0]]])
    out = rotate_to_body(v, np.array([np.pi / 2, np.pi]))
    np.testing.assert_allclose(out, [[[0.0, -1.0], [2.0, 0.0]], [[-1.0, -1.0], [-3.0, 0.0]]], atol=1e-12)
    np.testing.assert_allclose(
        rotate_to_body(np.array([[1.0, 0.0]]), np.array([np.pi / 2])), [[0.0, -1.0]], atol=1e-12
    )


def test_self_state_signed_speed_and_goal_in_body_frame():
    obs, _ = observe(
        positions=[[1.0, 1.0]],
        headings=[np.pi / 2],
        velocities=[[0.0, -0.5]],
        goals=[[1.0, 3.0]],
        obstacles=Obstacles(),
        yaw_rates=[0.7],
    )
    assert obs.shape == (1, 180) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[0, :4], [2.0, 0.0, -0.5, 0.7], atol=1e-6)  # goal straight ahead, reversing


def test_nothing_in_range_gives_all_empty_slots():
    obs, _ = observe(
        positions=[[0.0, 0.0], [10.0, 0.0]],
        headings=[0.3, 1.0],
        velocities=[[1.0, 0.0], [0.0, 1.0]],
        goals=[[5.0, 5.0], [0.0, 0.0]],
        obstacles=Obstacles(circles=np.array([[0.0, 6.0, 0.5]])),
    )
    assert np.all(obs[:, SELF_DIM:] == 0.0)


def test_head_on_robot():
    """A at (0, 0) heading +x with (1, 0); B at (2, 0) heading -x with (-1, 0); hand-derived."""
    obs, _ = observe(
        positions=[[0.0, 0.0], [2.0, 0.0]],
        headings=[0.0, np.pi],
        velocities=[[1.0, 0.0], [-1.0, 0.0]],
        goals=[[4.0, 0.0], [-2.0, 1.0]],
        obstacles=Obstacles(),
    )
    # circle of radius 2R = 0.4 at distance 2: cos(beta) = 0.2, tangent points at c + 0.4 (-0.2, +-sqrt(0.96))
    side = 0.4 * np.sqrt(0.96)
    slot_a = slots(obs)[0, 0]
    np.testing.assert_allclose(
        slot_a, [1, 0, 0, 1.92, side, 1.92, -side, 1.6, 0, -4.0, 1.0], atol=1e-6
    )  # apex (v_A + v_B)/2 = 0; intent = B's goal vector (-4, 1)
    slot_b = slots(obs)[1, 0]  # B sees the mirror image in its own frame; A's intent (4, 0) -> (-4, 0)
    np.testing.assert_allclose(slot_b, [1, 0, 0, 1.92, side, 1.92, -side, 1.6, 0, -4.0, 0.0], atol=1e-6)
    assert np.all(slots(obs)[:, 1:] == 0.0)


def test_more_than_max_entities_keeps_the_nearest_sorted():
    angles = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    dist = 0.6 + 0.1 * np.random.default_rng(3).permutation(20)  # 20 distinct centre distances in range
    circles = np.stack([dist * np.cos(angles), dist * np.sin(angles), np.full(20, 0.05)], axis=1)
    obs, result = observe(
        positions=[[0.0, 0.0]],
        headings=[0.4],
        velocities=[[0.0, 0.0]],
        goals=[[1.0, 0.0]],
        obstacles=Obstacles(circles=circles),
    )
    s = slots(obs)[0]
    assert np.all(s[:, 0] == 1.0) and s.shape[0] == 16
    got = np.hypot(s[:, 7], s[:, 8])
    np.testing.assert_allclose(got, np.sort(dist)[:16] - 0.25, atol=1e-5)  # clearance = d - r - R
    assert np.all(np.diff(got) > 0)
    assert np.all(s[:, 9:] == 0.0)  # static obstacles carry no intent
    assert result.observed.sum() == 20


def test_fewer_entities_than_slots_and_padding_are_zero():
    obs, _ = observe(
        positions=[[0.0, 0.0]],
        headings=[0.0],
        velocities=[[0.0, 0.0]],
        goals=[[1.0, 0.0]],
        obstacles=Obstacles(circles=np.array([[1.0, 0.0, 0.1]])),
        cfg=ObsConfig(max_entities=4),
    )
    assert obs.shape == (1, 4 + 4 * 11)
    s = slots(obs)[0]
    assert s[0, 0] == 1.0 and np.all(s[1:] == 0.0)


# --------------------------------------------------------------------------- property tests


def separated_scene(rng: np.random.Generator, n_robots: int, n_circles: int, n_polygons: int, n_walls: int):
    """A scene without penetration: robots and obstacles kept apart (rejection sampling)."""

    def clear(p, placed, gap):
        return all(np.hypot(*(p - q)) > gap + r for q, r in placed)

    placed, circles, polygons, walls = [], [], [], []
    for _ in range(n_walls):
        y = rng.uniform(-6, 6)
        walls.append([-8.0, y, 8.0, y + rng.uniform(-1, 1)])
    for _ in range(n_circles):
        c, r = rng.uniform(-5, 5, 2), rng.uniform(0.05, 1.0)
        circles.append([*c, r])
        placed.append((c, r))
    for _ in range(n_polygons):
        c, r = rng.uniform(-5, 5, 2), rng.uniform(0.1, 1.0)
        a = np.sort(rng.choice(16, size=rng.integers(3, 5), replace=False)) * 22.5 + rng.uniform(0, 22.5)
        polygons.append(c + r * np.stack([np.cos(np.deg2rad(a)), np.sin(np.deg2rad(a))], 1))
        placed.append((c, r))
    positions = []
    for _ in range(200 * n_robots):
        if len(positions) == n_robots:
            break
        p = rng.uniform(-5, 5, 2)
        far_from_walls = all(_segment_distance(p, np.array(w[:2]), np.array(w[2:])) > R + 0.05 for w in walls)
        if (
            far_from_walls
            and clear(p, placed, R + 0.05)
            and clear(p, [(q, 0.0) for q in positions], 2 * R + 0.05)
        ):
            positions.append(p)
    assume(len(positions) == n_robots)
    n = n_robots
    return dict(
        positions=np.array(positions),
        headings=rng.uniform(-np.pi, np.pi, n),
        velocities=rng.uniform(-1, 1, (n, 2)),
        goals=rng.uniform(-6, 6, (n, 2)),
        yaw_rates=rng.uniform(-2, 2, n),
        obstacles=Obstacles(
            circles=np.array(circles).reshape(-1, 3),
            polygons=tuple(polygons),
            walls=np.array(walls).reshape(-1, 4),
        ),
    )


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.hypot(*(p - (a + t * ab))))


def assume_no_boundary_cases(result, d_max=CFG.sensing_range):
    """Sorting ties and entities right at d_max are discontinuities; skip such draws."""
    d = result.distance[np.isfinite(result.distance)]
    assume(np.all(np.abs(d - d_max) > 1e-6))
    for row in result.distance:
        assume(np.all(np.diff(np.sort(row[np.isfinite(row)])) > 1e-6))


scene_shape = st.tuples(
    st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(0, 6), st.integers(0, 4), st.integers(0, 2)
)


@settings(max_examples=50, deadline=None)
@given(
    shape=scene_shape, angle=st.floats(-np.pi, np.pi), shift=st.tuples(st.floats(-20, 20), st.floats(-20, 20))
)
def test_observation_invariant_under_rigid_motion(shape, angle, shift):
    seed, *counts = shape
    scene = separated_scene(np.random.default_rng(seed), *counts)
    obs, result = observe(**scene)
    assume_no_boundary_cases(result)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    t = np.array(shift)

    def move(points):
        return np.asarray(points).reshape(-1, 2) @ rot.T + t

    o = scene["obstacles"]
    moved = dict(
        positions=move(scene["positions"]),
        headings=scene["headings"] + angle,
        velocities=scene["velocities"] @ rot.T,
        goals=move(scene["goals"]),
        yaw_rates=scene["yaw_rates"],
        obstacles=Obstacles(
            circles=np.concatenate([move(o.circles[:, :2]), o.circles[:, 2:]], axis=1),
            polygons=tuple(move(v) for v in o.polygons),
            walls=move(o.walls.reshape(-1, 2)).reshape(-1, 4),
        ),
    )
    obs_moved, _ = observe(**moved)
    np.testing.assert_allclose(obs_moved, obs, atol=2e-5, rtol=1e-5)


@settings(max_examples=50, deadline=None)
@given(shape=scene_shape, perm_seed=st.integers(0, 2**32 - 1))
def test_observation_invariant_under_entity_and_robot_order(shape, perm_seed):
    seed, *counts = shape
    scene = separated_scene(np.random.default_rng(seed), *counts)
    obs, result = observe(**scene)
    assume_no_boundary_cases(result)
    rng = np.random.default_rng(perm_seed)
    o = scene["obstacles"]
    robots = rng.permutation(len(scene["positions"]))
    shuffled = {k: v[robots] for k, v in scene.items() if k != "obstacles"}
    shuffled["obstacles"] = Obstacles(
        circles=o.circles[rng.permutation(len(o.circles))],
        polygons=tuple(o.polygons[k] for k in rng.permutation(len(o.polygons))),
        walls=o.walls[rng.permutation(len(o.walls))],
    )
    obs_shuffled, _ = observe(**shuffled)
    np.testing.assert_allclose(obs_shuffled, obs[robots], atol=1e-6)


def test_intent_rotated_into_observer_frame_and_flag_matches_observed():
    obs, result = observe(
        positions=[[0.0, 0.0], [0.0, 1.0]],
        headings=[np.pi / 2, 0.0],
        velocities=[[0.0, 0.0], [0.0, 0.0]],
        goals=[[0.0, 5.0], [2.0, 1.0]],
        obstacles=Obstacles(),
    )
    # robot 1's goal vector (2, 0) in robot 0's frame (heading +y) is (0, -2)
    np.testing.assert_allclose(slots(obs)[0, 0, 9:], [0.0, -2.0], atol=1e-6)
    assert slots(obs)[0, 0, 0] == 1.0 and result.observed[0, 1]
    # v_n from robot 0 (heading +y): world (0, 0.6) -> body (0.6, 0)
    np.testing.assert_allclose(slots(obs)[0, 0, 7:9], [0.6, 0.0], atol=1e-6)
    assert slots(obs)[0, 0, 1:3] == pytest.approx([0.0, 0.0])


@settings(max_examples=30, deadline=None)
@given(shape=scene_shape)
def test_matches_a_per_robot_loop(shape):
    """build_observation (complex, gathered) equals a plain loop over robots and slots."""
    seed, *counts = shape
    scene = separated_scene(np.random.default_rng(seed), *counts)
    obs, result = observe(**scene)
    n, n_static = len(scene["positions"]), result.num_static
    for i in range(n):
        heading = scene["headings"][i : i + 1]
        to_goal = scene["goals"][i] - scene["positions"][i]
        expected = np.zeros(CFG.obs_dim)
        expected[0:2] = rotate_to_body(to_goal[None], heading)[0]
        expected[2] = scene["velocities"][i] @ [np.cos(heading[0]), np.sin(heading[0])]
        expected[3] = scene["yaw_rates"][i]
        seen = [e for e in np.argsort(result.distance[i], kind="stable") if result.observed[i, e]][
            : CFG.max_entities
        ]
        for k, e in enumerate(seen):
            base = SELF_DIM + k * SLOT_DIM
            intent = (
                scene["goals"][e - n_static] - scene["positions"][e - n_static]
                if e >= n_static
                else np.zeros(2)
            )
            vectors = np.concatenate([result.rvop[i, e].reshape(4, 2), intent[None]])
            expected[base] = 1.0
            expected[base + 1 : base + 11] = rotate_to_body(vectors[None], heading)[0].reshape(-1)
        np.testing.assert_allclose(obs[i], expected, atol=1e-5, rtol=1e-6)
