"""Scene generators, validation, parametric families, registry and drawing (docs/reference.md#obstacles,
docs/reference.md#scene-generation, docs/reference.md#the-15-scenes)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.layout import Obstacles, SceneLayout
from rvop_dist.scenes.draw import draw_layout, draw_obstacles
from rvop_dist.scenes.families import parse_family
from rvop_dist.scenes.generators import SCENES, make_layout
from rvop_dist.scenes.registry import GROUPS, list_scenes, resolve_scenes
from rvop_dist.scenes.validation import SceneError, check_polygon, polygon_signed_distance, validate_layout

R = 0.2

# Robot counts: the original's scene code (training phases: docs/reference.md#data-flow-and-curriculum)
# and the table of docs/reference.md#the-15-scenes.
ROBOTS = {
    "0-0": 4, "0-1": 4, "0-2": 4, "0-3": 4, "0-4": 4,
    "1-0": 8, "1-1": 8, "1-2": 6, "1-3": 6, "1-4": 6,
    "2-0": 14, "2-1": 14, "2-2": 4, "2-3": 14, "2-4": 14,
    "3-0": 25, "3-1": 20, "3-2": 6, "3-3": 22, "3-4": 22, "3-5": 16, "3-6": 16,
    "5-0": 14, "5-1": 14, "5-2": 14, "5-3": 14, "5-4": 14,
    "6-0": 30, "6-1": 20, "6-2": 30, "6-3": 22, "6-4": 30,
}  # fmt: skip
# Evaluation scenes: (small + large obstacle count, view, target), docs/reference.md#the-15-scenes.
EVAL = {
    "2-0": (8, (12, 12), "circle"), "2-1": (12, (12, 16), "line"), "2-2": (2, (12, 12), "circle"),
    "2-3": (4, (16, 10), "line"), "2-4": (3, (16, 10), "line"),
    "5-0": (8, (12, 12), "circle"), "5-1": (12, (12, 16), "line"), "5-2": (12, (12, 16), "circle"),
    "5-3": (3, (16, 10), "line"), "5-4": (3, (16, 10), "line"),
    "6-0": (0, (18, 18), "circle"), "6-1": (10, (20, 20), "circle"), "6-2": (35, (20, 20), "circle"),
    "6-3": (6, (18, 12), "line"), "6-4": (1, (15, 15), "spin"),
}  # fmt: skip
TRAIN_TARGET = {
    "0-1": "line",
    "1-2": "line",
    "3-0": "circle",
    "3-1": "circle",
    "3-3": "line",
    "3-4": "circle",
    "3-5": "circle",
    "3-6": "spin",
}


def expected_goals(starts: np.ndarray, target: str) -> np.ndarray:
    x, y = starts.T
    return {"circle": -starts, "line": np.stack([-x, y], 1), "spin": np.stack([-y, x], 1)}[target]


def layouts_equal(a: SceneLayout, b: SceneLayout) -> bool:
    same = [np.array_equal(getattr(a, f), getattr(b, f)) for f in ("starts", "headings", "goals")]
    same += [
        np.array_equal(a.obstacles.circles, b.obstacles.circles),
        np.array_equal(a.obstacles.walls, b.obstacles.walls),
        len(a.obstacles.polygons) == len(b.obstacles.polygons),
        all(np.array_equal(p, q) for p, q in zip(a.obstacles.polygons, b.obstacles.polygons, strict=False)),
    ]
    return all(same) and a.view == b.view and a.name == b.name


# --------------------------------------------------------------------------- named scenes


def test_table_covers_every_scene() -> None:
    assert set(SCENES) == set(ROBOTS)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_scene_valid_deterministic_and_sized(name: str) -> None:
    first = [make_layout(name, seed) for seed in range(20)]
    for layout in first:
        validate_layout(layout, R)  # every draw of every scene is valid
        assert layout.num_robots == ROBOTS[name]
        assert layout.name == name
        assert np.all((layout.headings >= 0) & (layout.headings < 2 * np.pi))
    assert layouts_equal(make_layout(name, 7), first[7])
    assert not np.array_equal(first[0].headings, first[1].headings)
    gen_a, gen_b = np.random.default_rng(3), np.random.default_rng(3)
    assert layouts_equal(make_layout(name, gen_a), make_layout(name, gen_b))
    assert not layouts_equal(make_layout(name, gen_a), make_layout(name, np.random.default_rng(3)))


@pytest.mark.parametrize("name", sorted(EVAL))
def test_eval_scene_obstacles_view_and_goals(name: str) -> None:
    count, view, target = EVAL[name]
    layout = make_layout(name, 11)
    assert layout.obstacles.count == count
    assert layout.view == view
    np.testing.assert_allclose(layout.goals, expected_goals(layout.starts, target))


@pytest.mark.parametrize("name", sorted(TRAIN_TARGET))
def test_training_goals(name: str) -> None:
    layout = make_layout(name, 5)
    np.testing.assert_allclose(layout.goals, expected_goals(layout.starts, TRAIN_TARGET[name]))


def small_obstacle_kinds(names: list[str], seeds: int = 12) -> tuple[set[int], set[float]]:
    """Polygon vertex counts and cylinder radii seen over many draws."""
    sizes, radii = set(), set()
    for name in names:
        for seed in range(seeds):
            obs = make_layout(name, seed).obstacles
            radii |= {round(float(r), 9) for r in obs.circles[:, 2]}
            sizes |= {len(v) for v in obs.polygons}
    return sizes, radii


def test_small_obstacles_training_vs_control() -> None:
    train_sizes, train_radii = small_obstacle_kinds(["2-0", "2-1", "1-2"])
    ctrl_sizes, ctrl_radii = small_obstacle_kinds(["5-0", "5-1", "6-2"])
    assert train_sizes == {3} and ctrl_sizes == {3, 4}  # quads only in "t" mode
    assert train_radii == {0.125} and ctrl_radii == {0.125}


def circumcentre(verts: np.ndarray) -> np.ndarray:
    """The point equidistant from all vertices (least squares on |x − v_i|² = |x − v_0|²)."""
    a = 2 * (verts[1:] - verts[0])
    b = (verts[1:] ** 2).sum(1) - (verts[0] ** 2).sum()
    return np.linalg.lstsq(a, b, rcond=None)[0]


def test_small_polygons_use_16_angle_slots_ccw() -> None:
    # 6-1 obstacles sit exactly on a ring of radius 5, so each circumcentre lies on it.
    for seed in range(10):
        for verts in make_layout("6-1", seed).obstacles.polygons:
            check_polygon("p", verts)  # strictly convex and CCW
            centre = circumcentre(verts)
            rel = verts - centre
            np.testing.assert_allclose(np.linalg.norm(rel, axis=1), 0.25, atol=1e-9)
            slots = np.arctan2(rel[:, 1], rel[:, 0]) / (2 * np.pi / 16)
            np.testing.assert_allclose(slots, np.round(slots), atol=1e-9)
            assert np.linalg.norm(centre) == pytest.approx(5.0)


def wall_lengths(layout: SceneLayout) -> np.ndarray:
    w = layout.obstacles.walls
    return np.hypot(w[:, 2] - w[:, 0], w[:, 3] - w[:, 1])


def test_corridor_walls_are_40_m_and_gate_ratio() -> None:
    for name in ("0-3", "2-3", "5-3", "6-3"):
        lengths = wall_lengths(make_layout(name, 0))
        np.testing.assert_allclose(lengths, 40.0)
    # 0-2: one barrier of length 8·g; training default g = 1/3, override honoured.
    np.testing.assert_allclose(sorted(wall_lengths(make_layout("0-2", 0))), [8 / 3, 40, 40])
    np.testing.assert_allclose(sorted(wall_lengths(make_layout("0-2", 0, gate_ratio=0.25))), [2, 40, 40])


def circumradius(verts: np.ndarray, centre: np.ndarray) -> float:
    d = np.linalg.norm(verts - centre, axis=1)
    assert np.allclose(d, d[0])
    return float(d[0])


def test_big_obstacle_sizes_follow_gate_ratio() -> None:
    tri = make_layout("2-4", 0).obstacles.polygons[0]  # evaluation default g = 1/4 → r_b = 4/3
    assert circumradius(tri, np.zeros(2)) == pytest.approx(4 / 3)
    tri = make_layout("0-4", 0).obstacles.polygons[0]  # training default g = 1/3 → r_b = 16/9
    assert circumradius(tri, np.zeros(2)) == pytest.approx(16 / 9)
    tri = make_layout("3-4", 0, gate_ratio=0.25).obstacles.polygons[0]  # 3-4 forces g = 1/3
    assert circumradius(tri, np.zeros(2)) == pytest.approx(16 / 9)
    assert make_layout("5-3", 0).obstacles.circles[0, 2] == pytest.approx(0.75 * 4 / 3)
    # 2-3: the two triangles touch the walls (a vertex at |y| = 4) and are point-symmetric.
    a, b = make_layout("2-3", 0).obstacles.polygons
    assert np.abs(a[:, 1]).max() == pytest.approx(4.0) and np.abs(b[:, 1]).max() == pytest.approx(4.0)
    np.testing.assert_allclose(np.sort(-a, axis=0), np.sort(b, axis=0), atol=1e-12)
    with pytest.raises(ValueError, match="gate_ratio"):
        make_layout("2-3", 0, gate_ratio=1.5)


def test_unknown_scene_suggests() -> None:
    with pytest.raises(ValueError, match="did you mean '6-4'"):
        make_layout("6-44", 0)
    with pytest.raises(ValueError, match="did you mean 'circle'"):
        make_layout("circel:N=4", 0)


@settings(max_examples=50, deadline=None)
@given(name=st.sampled_from(sorted(ROBOTS)), seed=st.integers(0, 2**32 - 1))
def test_any_seed_gives_valid_layout(name: str, seed: int) -> None:
    validate_layout(make_layout(name, seed), R)


# --------------------------------------------------------------------------- validation


def layout(starts, goals=None, obstacles=None, headings=None) -> SceneLayout:
    starts = np.asarray(starts, dtype=float)
    goals = -starts if goals is None else np.asarray(goals, dtype=float)
    headings = np.zeros(len(starts)) if headings is None else np.asarray(headings, dtype=float)
    return SceneLayout("t", starts, headings, goals, obstacles or Obstacles())


def square(cx: float, cy: float, h: float) -> np.ndarray:
    return np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (
            layout([[0, 0], [3, 0], [5, 0], [3.31, 0]]),
            r"robot 3: start overlaps robot 1 \(distance 0\.31 m < 0\.40 m\)",
        ),
        (layout([[0, 0], [3, 0]], goals=[[1, 1], [1.1, 1.1]]), r"robot 1: goal overlaps the goal of robot 0"),
        (
            layout(
                [[0, 0], [3, 0], [-3, 0]],
                goals=[[4, 4], [5, 5], [1, 2]],
                obstacles=Obstacles(polygons=(square(1, 2, 0.5),)),
            ),
            r"robot 2: goal \(1\.00, 2\.00\) is inside obstacle polygon 0",
        ),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(circles=np.array([[5, 5, 1], [3.5, 0, 0.35]]))),
            r"robot 1: start \(3\.00, 0\.00\) touches obstacle cylinder 1 \(clearance 0\.15 m",
        ),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(walls=np.array([[-1, 0.1, 1, 0.1]]))),
            r"robot 0: start \(0\.00, 0\.00\) touches obstacle wall 0",
        ),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(walls=np.array([[-3, -1, -3, 1]]))),
            r"robot 1: goal \(-3\.00, -0\.00\) is inside obstacle wall 0",
        ),
        (layout([[0, 0], [np.nan, 0]]), r"robot starts: contains NaN"),
        (layout([[0, 0], [3, 0]], headings=[0.0, np.inf]), r"robot headings: contains NaN or infinite"),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(polygons=(square(5, 5, 1)[::-1],))),
            r"obstacle polygon 0: vertices are clockwise",
        ),
        (
            layout(
                [[0, 0], [3, 0]],
                obstacles=Obstacles(polygons=(square(5, 5, 1), np.array([[6, 6], [8, 6], [7, 6.5], [8, 8]]))),
            ),
            r"obstacle polygon 1: not strictly convex",
        ),
        (
            layout(
                [[0, 0], [3, 0]],
                obstacles=Obstacles(
                    polygons=(  # a pentagram: all left turns, winds twice
                        5 + np.stack([np.cos(a := np.arange(5) * 4 * np.pi / 5), np.sin(a)], 1),
                    )
                ),
            ),
            r"obstacle polygon 0: not strictly convex .*self-intersecting",
        ),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(polygons=(np.array([[5, 5], [6, 5]]),))),
            r"obstacle polygon 0: needs at least 3 vertices",
        ),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(circles=np.array([[5, 5, 0.3], [7, 7, 0.0]]))),
            r"obstacle cylinder 1: radius must be positive",
        ),
        (
            layout([[0, 0], [3, 0]], obstacles=Obstacles(walls=np.array([[5, 5, 6, 5], [7, 7, 7, 7]]))),
            r"obstacle wall 1: has zero length",
        ),
        (
            SceneLayout("t", np.zeros((2, 3)), np.zeros(2), np.zeros((2, 2))),
            r"robot starts: expected shape \(N, 2\)",
        ),
        (SceneLayout("t", np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))), r"has no robots"),
    ],
)
def test_validation_errors_name_the_item(bad: SceneLayout, message: str) -> None:
    with pytest.raises(SceneError, match=message):
        validate_layout(bad, R)


def test_validation_accepts_clear_layout_and_rejects_bad_radius() -> None:
    good = layout([[0, 0], [3, 0]], obstacles=Obstacles(circles=np.array([[1.5, 1.0, 0.3]])))
    validate_layout(good, R)
    assert issubclass(SceneError, ValueError)
    with pytest.raises(SceneError, match="robot radius"):
        validate_layout(good, 0.0)
    with pytest.raises(SceneError, match="overlaps"):  # the same layout, but robots too big
        validate_layout(good, 1.6)


@settings(max_examples=50, deadline=None)
@given(
    angles=st.lists(st.integers(0, 15), min_size=3, max_size=6, unique=True),
    px=st.floats(-1, 1),
    py=st.floats(-1, 1),
)
def test_polygon_signed_distance_matches_brute_force(angles: list[int], px: float, py: float) -> None:
    a = np.sort(np.array(angles)) * 2 * np.pi / 16
    verts = 0.5 * np.stack([np.cos(a), np.sin(a)], 1)
    check_polygon("p", verts)  # sorted angles on a circle: always convex CCW
    with pytest.raises(SceneError, match="clockwise"):
        check_polygon("p", verts[::-1])
    d = polygon_signed_distance(np.array([[px, py]]), verts)[0]
    # brute force: distance to densely sampled edges; inside test by matplotlib's Path
    from matplotlib.path import Path as MplPath

    t = np.linspace(0, 1, 2001)[:, None]
    edges = np.concatenate([verts[i] + t * (np.roll(verts, -1, 0)[i] - verts[i]) for i in range(len(verts))])
    dist = np.linalg.norm(edges - [px, py], axis=1).min()
    inside = MplPath(verts).contains_point((px, py))
    assert abs(abs(d) - dist) < 1e-3
    if abs(d) > 1e-3:
        assert (d < 0) == inside


# --------------------------------------------------------------------------- parametric families


def test_circle_family() -> None:
    lay = make_layout("circle:N=20,r=4", 0)
    assert lay.num_robots == 20 and lay.obstacles.count == 0 and lay.name == "circle:N=20,r=4"
    np.testing.assert_allclose(np.linalg.norm(lay.goals, axis=1), 4.0)  # goals: antipodes of the slots
    jitter = lay.starts + lay.goals  # start − slot
    assert np.all(np.abs(jitter) <= 0.05) and np.any(np.abs(jitter) > 0)
    slot_angles = np.arctan2(-lay.goals[:, 1], -lay.goals[:, 0]) % (2 * np.pi)
    np.testing.assert_allclose(np.sort(slot_angles), np.arange(20) * 2 * np.pi / 20, atol=1e-9)
    lay = make_layout("circle:N=20,r=4,obstacles=10", 0)
    assert lay.obstacles.count == 10
    assert make_layout("circle", 0).num_robots == 20  # every parameter has a default


def test_random_family_spacing() -> None:
    for seed in range(5):
        lay = make_layout("random:N=10,size=8", seed)
        assert lay.num_robots == 10
        for pts in (lay.starts, lay.goals):
            assert np.all(np.abs(pts) <= 4.0)
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(10) * 99
            assert d.min() >= 2 * R + 0.1
    assert layouts_equal(make_layout("random:N=10,size=8", 4), make_layout("random:N=10,size=8", 4))


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("circle:n=20", r"unknown parameter 'n' \(did you mean 'N'\?\)"),
        ("circle:M=20", r"unknown parameter 'M'; known: N, r, obstacles"),
        ("circle:N=abc", r"parameter 'N' must be a positive integer, got 'abc'"),
        ("circle:N=2.5", r"parameter 'N' must be a positive integer"),
        ("circle:N=20,r=-4", r"parameter 'r' must be a positive number"),
        ("circle:N=20,r=nan", r"parameter 'r' must be a positive number"),
        ("circle:N=20,obstacles=-1", r"parameter 'obstacles' must be a non-negative integer"),
        ("circle:N", r"parameter 'N' is not of the form key=value"),
        ("circle:N=3,,r=4", r"parameter '' is not of the form key=value"),
        ("circle:N=3,N=4", r"parameter 'N' given twice"),
        ("random:N=5,sise=3", r"unknown parameter 'sise' \(did you mean 'size'\?\)"),
        ("random:r=3", r"unknown parameter 'r'"),
    ],
)
def test_family_parsing_is_strict(name: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_family(name)


def test_family_parse_values_and_infeasible() -> None:
    assert parse_family("circle:N=7, r=2.5") == ("circle", {"N": 7, "r": 2.5, "obstacles": 0})
    with pytest.raises(SceneError, match="cannot place start"):
        make_layout("random:N=100,size=2", 0)
    with pytest.raises(SceneError, match="overlaps"):
        make_layout("circle:N=100,r=1", 0)


# --------------------------------------------------------------------------- registry and drawing


def test_list_scenes_and_groups() -> None:
    names = [name for name, _ in list_scenes()]
    assert names[: len(SCENES)] == list(SCENES) and all(desc for _, desc in list_scenes())
    for name in names[len(SCENES) :]:  # the family examples are real, loadable names
        validate_layout(make_layout(name, 0), R)
    assert GROUPS["training"] == ["2-0", "2-1", "2-2", "2-3", "2-4"]
    assert GROUPS["control"] == [f"5-{i}" for i in range(5)]
    assert GROUPS["difference"] == [f"6-{i}" for i in range(5)]
    assert len(GROUPS["all"]) == 15 and len(set(GROUPS["all"])) == 15
    assert GROUPS["curriculum"][0] == "0-0" and GROUPS["curriculum"][-1] == "3-6"
    assert len(GROUPS["curriculum"]) == 22


def test_resolve_scenes() -> None:
    assert resolve_scenes("all") == GROUPS["all"]
    assert resolve_scenes("2-0,6-1") == ["2-0", "6-1"]
    assert resolve_scenes("training, 2-0, 6-1") == GROUPS["training"] + ["6-1"]
    assert resolve_scenes("circle:N=20,r=4,2-2,random:N=3") == ["circle:N=20,r=4", "2-2", "random:N=3"]
    assert resolve_scenes("configs/scenes/example.yaml") == ["configs/scenes/example.yaml"]
    with pytest.raises(ValueError, match="did you mean 'training'"):
        resolve_scenes("trainig")
    with pytest.raises(ValueError, match="unknown parameter 'x'"):
        resolve_scenes("circle:N=3,x=1")
    with pytest.raises(ValueError, match="empty item"):
        resolve_scenes("2-0,")


def test_draw_layout_writes_png(tmp_path) -> None:
    out = tmp_path / "sub" / "scene.png"
    draw_layout(make_layout("2-3", 0), out, title="corridor")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5_000
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    draw_obstacles(ax, make_layout("5-0", 1).obstacles)
    assert len(ax.collections) == 1  # cylinders and polygons in one collection, no walls
    draw_obstacles(ax, make_layout("2-3", 1).obstacles)
    assert len(ax.collections) == 3
    plt.close(fig)
