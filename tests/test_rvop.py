"""RVOp geometry (docs/reference.md#inflated-contours, docs/reference.md#rvop): contours, test
vectors, vectorised code vs the loop reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import robot_arcs, static_contours
from rvop_dist.obs.reference import reference_rvop
from rvop_dist.obs.rvop import compute_rvop

R_THESIS = 0.17  # robot radius of the thesis run (docs/reference.md#the-thesis-configuration)
D_MAX = 3.0


def polygon(centre, radius, angles_deg):
    a = np.deg2rad(np.asarray(angles_deg, dtype=float))
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


# --------------------------------------------------------------------------- contours


def test_square_contour_pieces():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # CCW
    c = static_contours(Obstacles(polygons=(square,)), 0.1)
    assert c.straight.shape == (4, 6) and c.arcs.shape == (4, 9)
    # edge x_3 -> x_0 (left side, x = 0): outward normal (-1, 0), stored inward (1, 0)
    np.testing.assert_allclose(c.straight[0], [1.0, 0.0, -0.1, 1.0, -0.1, 0.0])
    # edge x_0 -> x_1 (bottom): inward normal (0, 1), offset to y = -0.1
    np.testing.assert_allclose(c.straight[1], [0.0, 1.0, 0.0, -0.1, 1.0, -0.1])
    # corner arc at x_0 = (0, 0): from (-0.1, 0) to (0, -0.1), midpoint on the diagonal
    s = 0.1 / math.sqrt(2.0)
    np.testing.assert_allclose(c.arcs[0], [0.0, 0.0, 0.1, -0.1, 0.0, 0.0, -0.1, -s, -s], atol=1e-12)
    assert c.num_entities == 1 and c.num_circles == 0
    np.testing.assert_array_equal(c.piece_table, [[0, 1, 2, 3, 4, 5, 6, 7]])


def test_circle_and_wall_contours_and_entity_order():
    obstacles = Obstacles(
        circles=np.array([[1.0, 2.0, 0.5]]),
        polygons=(polygon((5.0, 5.0), 1.0, (0, 120, 240)),),
        walls=np.array([[0.0, 0.0, 4.0, 0.0]]),
    )
    c = static_contours(obstacles, 0.2)
    np.testing.assert_allclose(c.arcs[0], [1.0, 2.0, 0.7, 1.7, 2.0, 0.3, 2.0, 1.0, 2.7])  # upper
    np.testing.assert_allclose(c.arcs[1], [1.0, 2.0, 0.7, 1.7, 2.0, 0.3, 2.0, 1.0, 1.3])  # lower
    np.testing.assert_array_equal(c.arc_owner, [0, 0, 1, 1, 1, 2, 2])
    np.testing.assert_array_equal(c.straight_owner, [1, 1, 1, 2, 2])
    # wall along +x: right normal (0, -1); piece offset to y = -0.2 has inward normal (0, 1)
    np.testing.assert_allclose(c.straight[3], [0.0, 1.0, 0.0, -0.2, 4.0, -0.2])
    np.testing.assert_allclose(c.straight[4], [0.0, -1.0, 0.0, 0.2, 4.0, 0.2])
    np.testing.assert_allclose(c.arcs[5], [0.0, 0.0, 0.2, 0.0, -0.2, 0.0, 0.2, -0.2, 0.0])  # cap at p1
    np.testing.assert_allclose(c.arcs[6], [4.0, 0.0, 0.2, 4.0, -0.2, 4.0, 0.2, 4.2, 0.0])  # cap at p2
    np.testing.assert_allclose(c.bounds[2], [2.0, 0.0, 2.2])
    # 5 straight pieces (ids 0-4), then arcs (ids 5-11); per entity straight first
    np.testing.assert_array_equal(
        c.piece_table, [[5, 6, -1, -1, -1, -1], [0, 1, 2, 7, 8, 9], [3, 4, 10, 11, -1, -1]]
    )
    arcs = robot_arcs(np.array([[1.0, 1.0]]), 0.2)
    np.testing.assert_allclose(arcs[:, 2], [0.4, 0.4])


# --------------------------------------------------------------------------- hand-derived vectors


def test_hand_derived_vectors():
    """Hand-derived RVOp (docs/reference.md#rvop): robot at the origin, heading 0, v_A = (0.5, 0), apex
    rvo, R = 0.17."""
    obstacles = Obstacles(
        circles=np.array([[2.0, 0.0, 0.125]]),
        polygons=(polygon((1.5, 0.5), 0.25, (0, 120, 240)),),
        walls=np.array([[-20.0, 1.0, 20.0, 1.0]]),
    )
    contours = static_contours(obstacles, R_THESIS)
    positions = np.array([[0.0, 0.0], [1.0, 1.0]])
    velocities = np.array([[0.5, 0.0], [-0.5, 0.0]])
    result = compute_rvop(
        positions, velocities, contours, robot_radius=R_THESIS, sensing_range=D_MAX, apex="rvo"
    )
    expected = {
        0: [0.25, 0, 1.9565, 0.2918, 1.9565, -0.2918, 1.705, 0],  # cylinder
        1: [0.25, 0, 1.2804, 0.8577, 1.3889, 0.1141, 1.2085, 0.2492],  # triangle
        2: [0.25, 0, -2.8829, 0.83, 2.8829, 0.83, 0, 0.83],  # wall
        4: [0, 0, 0.7088, 1.1756, 1.1756, 0.7088, 0.7596, 0.7596],  # robot 1 = entity 3 + 1
    }
    for entity, row in expected.items():
        assert result.observed[0, entity]
        np.testing.assert_allclose(result.rvop[0, entity], row, atol=1e-4)
        assert result.distance[0, entity] == pytest.approx(np.hypot(row[6], row[7]), abs=1e-4)
    assert not result.observed[0, 3]  # itself
    np.testing.assert_array_equal(result.is_robot, [False, False, False, True, True])
    # "vo" apex: the other's velocity
    vo = compute_rvop(positions, velocities, contours, robot_radius=R_THESIS, sensing_range=D_MAX, apex="vo")
    np.testing.assert_allclose(vo.rvop[0, 4, :2], [-0.5, 0.0])
    np.testing.assert_allclose(vo.rvop[0, 0, :2], [0.0, 0.0])
    np.testing.assert_allclose(vo.rvop[0, :, 2:], result.rvop[0, :, 2:])


def test_reference_matches_hand_derived_vectors():
    tri = static_contours(Obstacles(polygons=(polygon((1.5, 0.5), 0.25, (0, 120, 240)),)), R_THESIS)
    straight, arcs = tri.pieces_of(0)
    seen, row = reference_rvop((0, 0), (0.5, 0), (0, 0), straight, arcs, sensing_range=D_MAX)
    assert seen
    np.testing.assert_allclose(row, [0.25, 0, 1.2804, 0.8577, 1.3889, 0.1141, 1.2085, 0.2492], atol=1e-4)


# --------------------------------------------------------------------------- random scenes


def random_scene(rng: np.random.Generator, n_robots: int, n_circles: int, n_polygons: int, n_walls: int):
    """Robots and obstacles scattered in an 8 m x 8 m box (overlaps and penetration allowed)."""
    positions = rng.uniform(-4, 4, (n_robots, 2))
    velocities = rng.uniform(-1, 1, (n_robots, 2))
    circles = np.concatenate([rng.uniform(-4, 4, (n_circles, 2)), rng.uniform(0.05, 1.5, (n_circles, 1))], 1)
    polygons = tuple(
        polygon(
            rng.uniform(-4, 4, 2),
            rng.uniform(0.1, 2.0),
            np.sort(rng.choice(16, size=rng.integers(3, 6), replace=False)) * 22.5 + rng.uniform(0, 22.5),
        )
        for _ in range(n_polygons)
    )
    walls = np.concatenate([rng.uniform(-6, 6, (n_walls, 2)), rng.uniform(-6, 6, (n_walls, 2))], 1)
    return positions, velocities, Obstacles(circles=circles, polygons=polygons, walls=walls)


def reference_all(positions, velocities, contours, robot_radius, apex, nearest="min"):
    """Loop over every (robot, entity) pair with the reference."""
    n, n_static = len(positions), contours.num_entities
    rvop = np.zeros((n, n_static + n, 8))
    observed = np.zeros((n, n_static + n), dtype=bool)
    others = robot_arcs(positions, robot_radius)
    for i in range(n):
        for e in range(n_static + n):
            if e == n_static + i:
                continue
            if e < n_static:
                straight, arcs, v_b = *contours.pieces_of(e), (0.0, 0.0)
            else:
                j = e - n_static
                straight, arcs, v_b = np.zeros((0, 6)), others[2 * j : 2 * j + 2], velocities[j]
            observed[i, e], rvop[i, e] = reference_rvop(
                positions[i],
                velocities[i],
                v_b,
                straight,
                arcs,
                sensing_range=D_MAX,
                apex=apex,
                nearest=nearest,
            )
    return observed, rvop


scene_shape = st.tuples(
    st.integers(
        0, 2**32 - 1
    ),  # coordinates come from numpy: hypothesis' "simple" floats would sit on boundaries
    st.integers(1, 6),
    st.integers(0, 3),
    st.integers(0, 3),
    st.integers(0, 2),
)


@settings(max_examples=50, deadline=None)
@given(
    shape=scene_shape,
    apex=st.sampled_from(["rvo", "vo"]),
    radius=st.sampled_from([0.17, 0.2]),
    closed_form=st.booleans(),
    crowd=st.sampled_from([1.0, 0.3]),  # 0.3: packed scenes, many penetrations
)
def test_vectorised_matches_reference(shape, apex, radius, closed_form, crowd):
    seed, *counts = shape
    positions, velocities, obstacles = random_scene(np.random.default_rng(seed), *counts)
    positions *= crowd
    contours = static_contours(obstacles, radius)
    result = compute_rvop(
        positions,
        velocities,
        contours,
        robot_radius=radius,
        sensing_range=D_MAX,
        apex=apex,
        circle_closed_form=closed_form,
    )
    observed, rvop = reference_all(positions, velocities, contours, radius, apex)
    np.testing.assert_array_equal(result.observed, observed)
    np.testing.assert_allclose(result.rvop, rvop, atol=1e-7)
    assert np.all(np.isfinite(result.rvop))
    expected_distance = np.where(observed, np.hypot(rvop[..., 6], rvop[..., 7]), np.inf)
    np.testing.assert_allclose(result.distance, expected_distance, atol=1e-7)


def test_penetration_is_finite_and_points_out():
    """A robot inside a cylinder, a polygon and another robot (at its very centre too)."""
    obstacles = Obstacles(
        circles=np.array([[0.0, 0.0, 0.5]]), polygons=(polygon((5.0, 0.0), 0.5, (0, 90, 180, 270)),)
    )
    contours = static_contours(obstacles, 0.2)
    positions = np.array([[0.1, 0.0], [5.05, 0.0], [5.05, 0.0], [0.0, 0.0]])
    result = compute_rvop(positions, np.zeros((4, 2)), contours, robot_radius=0.2, sensing_range=D_MAX)
    assert np.all(np.isfinite(result.rvop))
    assert result.observed[0, 0] and result.distance[0, 0] == pytest.approx(0.6)  # 0.7 - 0.1
    np.testing.assert_allclose(result.rvop[0, 0, 6:], [0.6, 0.0])  # outward, to the nearest contour point
    assert result.observed[1, 1]
    assert result.observed[1, 2 + 2] and result.distance[1, 2 + 2] == pytest.approx(0.4)  # coincident robots


@settings(max_examples=30, deadline=None)
@given(shape=scene_shape)
def test_nearest_of_all_points_equals_last_point_rule_from_outside(shape):
    """The documented deviation is invisible while no robot penetrates a contour."""
    seed, n_robots, *counts = shape
    rng = np.random.default_rng(seed)
    positions, velocities, obstacles = random_scene(rng, 1, *counts)
    contours = static_contours(obstacles, 0.2)
    for e in range(contours.num_entities):
        straight, arcs = contours.pieces_of(e)
        if clearance(positions[0], obstacles, e, 0.2) <= 1e-9:
            continue
        a = reference_rvop(
            positions[0], velocities[0], (0, 0), straight, arcs, sensing_range=D_MAX, nearest="min"
        )
        b = reference_rvop(
            positions[0], velocities[0], (0, 0), straight, arcs, sensing_range=D_MAX, nearest="last"
        )
        assert a[0] == b[0]
        np.testing.assert_allclose(a[1], b[1], atol=1e-12)


# --------------------------------------------------------------------------- range and nearest point


def segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def clearance(p, obstacles: Obstacles, entity: int, inflate: float) -> float:
    """Signed distance from p to the inflated obstacle (independent of the contour code)."""
    n_c, n_p = len(obstacles.circles), len(obstacles.polygons)
    if entity < n_c:
        c = obstacles.circles[entity]
        return float(np.hypot(*(p - c[:2])) - c[2] - inflate)
    if entity < n_c + n_p:
        v = obstacles.polygons[entity - n_c]
        edges = [segment_distance(p, v[i - 1], v[i]) for i in range(len(v))]
        e = v - np.roll(v, 1, axis=0)
        inside = np.all(
            e[:, 0] * (p[1] - np.roll(v, 1, 0)[:, 1]) - e[:, 1] * (p[0] - np.roll(v, 1, 0)[:, 0]) >= 0
        )
        return (-1.0 if inside else 1.0) * min(edges) - inflate
    w = obstacles.walls[entity - n_c - n_p]
    return segment_distance(p, w[:2], w[2:]) - inflate


@settings(max_examples=50, deadline=None)
@given(shape=scene_shape)
def test_observed_iff_inflated_contour_in_range_and_v_n_is_clearance(shape):
    seed, n_robots, *counts = shape
    positions, velocities, obstacles = random_scene(np.random.default_rng(seed), n_robots, *counts)
    positions *= 2.0  # spread the robots so that some obstacles are out of range
    contours = static_contours(obstacles, 0.2)
    result = compute_rvop(positions, velocities, contours, robot_radius=0.2, sensing_range=D_MAX)
    for i in range(n_robots):
        for e in range(contours.num_entities):
            gap = clearance(positions[i], obstacles, e, 0.2)
            if gap < 1e-6 or abs(gap - D_MAX) < 1e-6:
                continue  # penetration or on the range boundary
            assert result.observed[i, e] == (gap <= D_MAX)
            if gap <= D_MAX:
                assert result.distance[i, e] == pytest.approx(gap, abs=1e-9)
        for j in range(n_robots):
            gap = np.hypot(*(positions[i] - positions[j])) - 0.4
            if i != j and gap > 1e-6 and abs(gap - D_MAX) > 1e-6:
                assert result.observed[i, contours.num_entities + j] == (gap <= D_MAX)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), angle=st.floats(0, 2 * np.pi), extra=st.floats(0.01, 20.0))
def test_entities_beyond_range_are_not_observed(seed, angle, extra):
    """Every entity whose inflated contour is entirely farther than d_max is unobserved."""
    rng = np.random.default_rng(seed)
    _, _, obstacles = random_scene(rng, 0, 3, 3, 2)
    contours = static_contours(obstacles, 0.2)
    # put the robot beyond d_max + extra of every bounding disc, in direction `angle`
    far = np.max(np.hypot(contours.bounds[:, 0], contours.bounds[:, 1]) + contours.bounds[:, 2])
    robot = (far + D_MAX + extra) * np.array([[np.cos(angle), np.sin(angle)]])
    direction = np.array([[np.cos(angle), np.sin(angle)]])
    positions = np.concatenate([robot, robot + (D_MAX + 0.41 + extra) * direction])  # robots apart too
    result = compute_rvop(positions, np.zeros((2, 2)), contours, robot_radius=0.2, sensing_range=D_MAX)
    assert not result.observed.any()
    assert np.all(np.isinf(result.distance)) and np.all(result.rvop == 0.0)


def test_ties_go_to_the_later_point():
    """The tie rule of ``obs/reference.py`` (the later point wins), on the segmented reduction used
    for v_1 / v_2 (exact ties are rare in real scenes, so the rule is checked on the helper
    directly)."""
    from rvop_dist.obs.rvop import _last_argmin

    score = np.array([0.5, 0.2, 0.2, 0.9, 0.1, 0.1, 0.1])
    first, segment = np.array([0, 4]), np.array([0, 0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(_last_argmin(score, first, segment, np.arange(7)), [2, 6])


def test_unknown_apex_rejected():
    with pytest.raises(ValueError, match="apex"):
        compute_rvop(
            np.zeros((1, 2)),
            np.zeros((1, 2)),
            static_contours(Obstacles(), 0.2),
            robot_radius=0.2,
            sensing_range=3.0,
            apex="avevel",
        )
