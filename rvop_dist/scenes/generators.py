"""Seeded scene generators: every named RL-RVOp scene and the parametric baseline families.

``make_layout(name, seed)`` returns a :class:`SceneLayout` (world frame, metres, radians).
Names:

* ``"MODE-mode"``: training-curriculum scenes 0-0…0-4, 1-0…1-4, 2-0…2-4, 3-0…3-6 (``envCreator.py``)
  and evaluation scenes 2-x (shared), 5-0…5-4 (control), 6-0…6-4 (difference) (thesis Tables 5-1…5-3);
* parametric families ``"circle:N=20,r=4[,obstacles=10]"`` and ``"random:N=10,size=8"``
  (see :mod:`rvop_dist.scenes.families`);
* a path ending in ``.yaml``/``.yml``: a user scene file (:mod:`rvop_dist.scenes.scene_file`).

Same seed ⇒ same layout. Every draw is checked with :func:`validate_layout`; the original rules
cannot produce overlaps at robot radius 0.2 m (minimum slot spacing 0.4375 m), but a larger
radius or gate ratio can, so a failing draw is redrawn from the same generator up to
``validation.MAX_ATTEMPTS`` times (deterministic, :func:`draw_valid`), then the last error is raised.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from rvop_dist.layout import FloatArray, SceneLayout
from rvop_dist.scenes import primitives as P
from rvop_dist.scenes.families import FAMILIES, make_family_layout
from rvop_dist.scenes.scene_file import load_scene_file
from rvop_dist.scenes.validation import draw_valid
from rvop_dist.suggest import did_you_mean

Target = Literal["circle", "line", "spin"]
Builder = Callable[[np.random.Generator, float], tuple[FloatArray, Target, P.ObstacleBuilder]]

TRAIN_GATE_RATIO = 1.0 / 3.0  # the original's base_config.py
EVAL_GATE_RATIO = 1.0 / 4.0  # the original's nornntest_statistic.py


def goals_for(starts: FloatArray, target: Target) -> FloatArray:
    """Goals from starts p0 = (x0, y0), (N, 2): circle −p0; line (−x0, y0); spin (−y0, x0)."""
    x, y = starts[:, 0], starts[:, 1]
    if target == "circle":
        return -starts
    if target == "line":
        return np.stack([-x, y], axis=1)
    if target == "spin":
        return np.stack([-y, x], axis=1)
    raise ValueError(f"unknown target type {target!r}")


@dataclass(frozen=True)
class NamedScene:
    """One entry of the scene table: how to build it and how to show it."""

    name: str
    description: str
    view: tuple[float, float]
    build: Builder
    default_gate_ratio: float = TRAIN_GATE_RATIO
    forced_gate_ratio: float | None = None  # MODE 3 scenes 3 and 4 ignore the caller's ratio


# --------------------------------------------------------------------------- builders


def _circle_mix(n_l: int, n_s: int, obs_l: int, obs_s: int, *, t: bool) -> Builder:
    """Robots on the r = 5 / 3.3 rings, small obstacles on the r = 2.5 / 1.0 rings; circle target."""

    def build(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
        starts = np.concatenate([P.circle_robot(rng, n_l, "l"), P.circle_robot(rng, n_s, "s")])
        obs = P.ObstacleBuilder()
        P.small_obstacles(obs, rng, P.circle_obstacle_centers(rng, obs_l, "l"), t=t)
        P.small_obstacles(obs, rng, P.circle_obstacle_centers(rng, obs_s, "s"), t=t)
        return starts, "circle", obs

    return build


def _line_mix(n: int, obs_l: int, obs_s: int, *, t: bool, target: Target = "line") -> Builder:
    """Two robot columns at x = ±5, small obstacles in columns at ±3.75 and ±1.5."""

    def build(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
        starts = P.line_robot(rng, n, "l")
        obs = P.ObstacleBuilder()
        P.small_obstacles(obs, rng, P.line_obstacle_centers(rng, obs_l, "l"), t=t)
        P.small_obstacles(obs, rng, P.line_obstacle_centers(rng, obs_s, "s"), t=t)
        return starts, target, obs

    return build


def _gate(n: int, small_s: int = 0) -> Builder:
    """Corridor with one barrier; optionally small obstacles in the ±1.5 columns."""

    def build(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
        starts = P.gate_robot(rng, n)
        obs = P.ObstacleBuilder()
        P.gate_obstacle(obs, rng, g, t=False)
        if small_s:
            P.small_obstacles(obs, rng, P.line_obstacle_centers(rng, small_s, "s"), t=False)
        return starts, "line", obs

    return build


def _big(n: int, *, t: bool, mode: int, target: Target = "line") -> Builder:
    def build(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
        starts = P.gate_robot(rng, n)
        obs = P.ObstacleBuilder()
        P.big_obstacle(obs, rng, g, t=t, mode=mode)
        return starts, target, obs

    return build


def _ring_scene(n: int, radius: float, rings: tuple[tuple[int, float], ...], *, rotate: bool) -> Builder:
    """``n`` robots evenly on ``radius``; small "t" obstacles evenly on each (count, radius) ring."""

    def build(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
        starts = P.evenly_on_ring(rng if rotate else None, n, radius=radius)
        obs = P.ObstacleBuilder()
        for count, r in rings:
            P.small_obstacles(obs, rng, P.evenly_on_ring(rng, count, radius=r), t=True)
        return starts, "circle", obs

    return build


def _scene_3_0(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
    starts = P.ring_slots(rng, 25, radius=6.0, slots=40)
    obs = P.ObstacleBuilder()
    P.small_obstacles(obs, rng, P.ring_slots(rng, 15, radius=5.0, slots=30), t=False)
    P.small_obstacles(obs, rng, P.ring_slots(rng, 20, radius=7.0, slots=40), t=False)
    return starts, "circle", obs


def _scene_3_1(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
    slots = np.concatenate([P.jittered_column(rng, x=x, step=1.0, count=14) for x in (-5.0, 5.0)])
    starts = slots[rng.choice(len(slots), size=20, replace=False)]
    obs = P.ObstacleBuilder()
    P.small_obstacles(obs, rng, P.line_obstacle_centers(rng, 14, "l"), t=False)
    P.small_obstacles(obs, rng, P.line_obstacle_centers(rng, 6, "s"), t=False)
    return starts, "circle", obs


def _scene_3_2(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
    return P.evenly_on_ring(rng, 6, radius=6.0), "circle", P.ObstacleBuilder()


def _cross(target: Target) -> Builder:
    """16 of 20 slots in a cross-shaped street between 4 squares of circumradius 6 at (±5.8, ±5.8)."""

    def build(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
        arms = [P.jittered_column(rng, x=x, step=0.6, count=5) for x in (-4.5, 4.5)]
        arms += [P.jittered_column(rng, x=y, step=0.6, count=5)[:, ::-1] for y in (-4.5, 4.5)]
        slots = np.concatenate(arms)
        starts = slots[rng.choice(len(slots), size=16, replace=False)]
        obs = P.ObstacleBuilder()
        for cx in (5.8, -5.8):
            for cy in (5.8, -5.8):
                obs.polygon(np.array([cx, cy]), 6.0, np.deg2rad([-135.0, -45.0, 45.0, 135.0]))
        return starts, target, obs

    return build


def _scene_6_3(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
    starts = np.concatenate(
        [P.jittered_column(rng, x=x, step=1.3, count=7) for x in (-8.5, 8.5)]
        + [P.jittered_column(rng, x=x, step=1.3, count=4) for x in (-5.0, 5.0)]
    )
    obs = P.ObstacleBuilder()
    P.corridor_walls(obs, half_width=5.5)
    thin = np.deg2rad([-174.0, -6.0, 6.0, 174.0])
    narrow = np.deg2rad([-170.0, -10.0, 10.0, 170.0])
    for sign in (1.0, -1.0):  # a thin long quad on each wall and a shorter one inside it
        obs.polygon(np.array([0.0, 5.0 * sign]), 5.0, thin)
        obs.polygon(np.array([0.0, 4.0 * sign]), 3.5, narrow)
    return starts, "line", obs


def _scene_6_4(rng: np.random.Generator, g: float) -> tuple[FloatArray, Target, P.ObstacleBuilder]:
    starts = np.concatenate([P.jittered_column(rng, x=x, step=1.0, count=15) for x in (-2.5, 2.5)])
    obs = P.ObstacleBuilder()
    square = np.deg2rad([-135.0, -45.0, 45.0, 135.0]) + rng.random() * 2.0 * np.pi
    obs.polygon(np.zeros(2), 1.5, square)
    return starts, "spin", obs


# --------------------------------------------------------------------------- the table

_SQ, _TALL, _BIG, _CORR = (12.0, 12.0), (12.0, 16.0), (16.0, 16.0), (16.0, 10.0)
_E = EVAL_GATE_RATIO

_TABLE: tuple[NamedScene, ...] = (
    NamedScene(
        "0-0", "circle, 4 robots r=5; 4+1 small obstacles on rings", _SQ, _circle_mix(4, 0, 4, 1, t=False)
    ),
    NamedScene(
        "0-1", "line, 4 robots x=±5; 3+2 small obstacles in columns", _TALL, _line_mix(4, 3, 2, t=False)
    ),
    NamedScene("0-2", "line, 4 gate robots; corridor + 1 barrier", _BIG, _gate(4)),
    NamedScene("0-3", "line, 4 gate robots; corridor + 2 wall triangles", _CORR, _big(4, t=False, mode=0)),
    NamedScene("0-4", "line, 4 gate robots; corridor + central triangle", _CORR, _big(4, t=False, mode=1)),
    NamedScene(
        "1-0", "circle, 6+2 robots on r=5/3.3; 6+2 small obstacles", _SQ, _circle_mix(6, 2, 6, 2, t=False)
    ),
    NamedScene("1-1", "line, 8 robots x=±5; 8+4 small obstacles", _TALL, _line_mix(8, 8, 4, t=False)),
    NamedScene("1-2", "line, 6 gate robots; corridor + barrier + 4 small", _BIG, _gate(6, small_s=4)),
    NamedScene("1-3", "line, 6 gate robots; corridor + 2 wall triangles", _CORR, _big(6, t=False, mode=0)),
    NamedScene("1-4", "line, 6 gate robots; corridor + central triangle", _CORR, _big(6, t=False, mode=1)),
    NamedScene(
        "2-0",
        "circle, 10+4 robots on r=5/3.3; 6+2 small obstacles",
        _SQ,
        _circle_mix(10, 4, 6, 2, t=False),
        _E,
    ),
    NamedScene("2-1", "line, 14 robots x=±5; 8+4 small obstacles", _TALL, _line_mix(14, 8, 4, t=False), _E),
    NamedScene("2-2", "circle, 4 robots r=5; 1+1 small obstacles", _SQ, _circle_mix(4, 0, 1, 1, t=False), _E),
    NamedScene(
        "2-3", "line, 14 gate robots; corridor + 2 wall triangles", _CORR, _big(14, t=False, mode=0), _E
    ),
    NamedScene(
        "2-4", "line, 14 gate robots; corridor + central triangle", _CORR, _big(14, t=False, mode=1), _E
    ),
    NamedScene("3-0", "circle, 25 robots r=6; 15+20 small obstacles r=5/7", (15.0, 15.0), _scene_3_0),
    NamedScene("3-1", "circle, 20 of 28 slots x=±5; 14+6 small obstacles", _TALL, _scene_3_1),
    NamedScene("3-2", "circle, 6 robots evenly on r=6; no obstacles", _BIG, _scene_3_2),
    NamedScene(
        "3-3",
        "line, 22 gate robots; 2 wall triangles (g=1/3)",
        _CORR,
        _big(22, t=False, mode=0),
        forced_gate_ratio=1.0 / 3.0,
    ),
    NamedScene(
        "3-4",
        "circle, 22 gate robots; central triangle (g=1/3)",
        _CORR,
        _big(22, t=False, mode=1, target="circle"),
        forced_gate_ratio=1.0 / 3.0,
    ),
    NamedScene("3-5", "circle, 16 robots in a cross street between 4 squares", _CORR, _cross("circle")),
    NamedScene("3-6", "spin, 16 robots in a cross street between 4 squares", _CORR, _cross("spin")),
    NamedScene("5-0", "as 2-0 with triangles and quads", _SQ, _circle_mix(10, 4, 6, 2, t=True), _E),
    NamedScene("5-1", "as 2-1 with triangles and quads", _TALL, _line_mix(14, 8, 4, t=True), _E),
    NamedScene(
        "5-2",
        "2-1 placement with antipodal (circle) goals",
        _TALL,
        _line_mix(14, 8, 4, t=True, target="circle"),
        _E,
    ),
    NamedScene(
        "5-3", "line, 14 gate robots; corridor + central cylinder", _CORR, _big(14, t=True, mode=0), _E
    ),
    NamedScene("5-4", "line, 14 gate robots; corridor + central quad", _CORR, _big(14, t=True, mode=1), _E),
    NamedScene(
        "6-0",
        "circle, 30 robots evenly on r=8; no obstacles",
        (18.0, 18.0),
        _ring_scene(30, 8.0, (), rotate=False),
        _E,
    ),
    NamedScene(
        "6-1",
        "circle, 20 robots on r=8; 10 small obstacles on r=5",
        (20.0, 20.0),
        _ring_scene(20, 8.0, ((10, 5.0),), rotate=False),
        _E,
    ),
    NamedScene(
        "6-2",
        "circle, 30 robots on r=10; 20+10+5 small obstacles",
        (20.0, 20.0),
        _ring_scene(30, 10.0, ((20, 8.0), (10, 5.0), (5, 2.5)), rotate=False),
        _E,
    ),
    NamedScene("6-3", "line, 22 robots through a bottleneck in a corridor", (18.0, 12.0), _scene_6_3, _E),
    NamedScene("6-4", "spin, 2 columns of 15 robots around a rotated square", (15.0, 15.0), _scene_6_4, _E),
)
SCENES: dict[str, NamedScene] = {s.name: s for s in _TABLE}


# --------------------------------------------------------------------------- entry point


def as_generator(seed: int | np.random.Generator) -> np.random.Generator:
    """A generator as is (it is advanced), an int → ``np.random.default_rng(seed)``."""
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def resolve_gate_ratio(scene: NamedScene, gate_ratio: float | None) -> float:
    """The gate ratio a scene uses: forced, else the caller's, else the scene default."""
    if scene.forced_gate_ratio is not None:
        return scene.forced_gate_ratio
    g = scene.default_gate_ratio if gate_ratio is None else float(gate_ratio)
    if not 0.0 < g < 1.0:
        raise ValueError(f"gate_ratio must be in (0, 1), got {gate_ratio}")
    return g


def _draw_named(scene: NamedScene, rng: np.random.Generator, gate_ratio: float) -> SceneLayout:
    starts, target, obs = scene.build(rng, gate_ratio)
    return SceneLayout(
        name=scene.name,
        starts=starts,
        headings=P.random_headings(rng, len(starts)),
        goals=goals_for(starts, target),
        obstacles=obs.build(),
        view=scene.view,
    )


def make_layout(
    name: str,
    seed: int | np.random.Generator,
    *,
    gate_ratio: float | None = None,
    robot_radius: float = 0.2,
) -> SceneLayout:
    """Generate one validated layout of scene ``name`` (see module docstring for the names).

    ``gate_ratio`` (g, barrier length / corridor width) defaults to the scene's own: 1/3 for
    MODE 0, 1, 3 and 1/4 for the evaluation scenes 2-x, 5-x, 6-x; scenes 3-3 and 3-4 always use
    1/3. ``robot_radius`` (m) is used for validation only. A scene file ignores seed and gate_ratio.
    Raises ``ValueError`` for an unknown name (with a suggestion) and ``SceneError`` if no valid
    layout can be drawn.
    """
    if name.endswith((".yaml", ".yml")):
        return load_scene_file(Path(name), robot_radius=robot_radius)
    rng = as_generator(seed)
    if ":" in name or name in FAMILIES:  # parametric; an unknown family gets its own suggestion
        return make_family_layout(name, rng, robot_radius=robot_radius)
    scene = SCENES.get(name)
    if scene is None:
        known = [*SCENES, *FAMILIES]
        hint = did_you_mean(name, known, n=3, cutoff=0.5)
        raise ValueError(f"unknown scene {name!r}{hint}; known: {', '.join(known)} or a .yaml path")
    g = resolve_gate_ratio(scene, gate_ratio)
    return draw_valid(lambda: _draw_named(scene, rng, g), robot_radius)
