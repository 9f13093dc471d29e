"""User scene files: a small YAML format → :class:`SceneLayout`.

Format (world frame, metres, radians; the view is centred on the origin)::

    name: my-crossing          # optional, default: the file name without extension
    view: [12, 12]             # optional drawing extent (width, height); default: fits the scene
    robots:                    # required, at least one; numbered 0, 1, ... in this order
      - {start: [-4, 0], heading: 0.0, goal: [4, 0]}   # heading optional, default: towards goal
      - {start: [4, 0], goal: [-4, 0]}
    obstacles:                 # optional
      - {type: cylinder, center: [0, 1], radius: 0.3}
      - {type: polygon, vertices: [[1, 1], [2, 1], [1.5, 2]]}   # convex, counter-clockwise
      - {type: wall, from: [-6, -3], to: [6, -3]}               # zero-thickness segment

Numbers may be written ``0.3``, ``3e-1`` or ``3.0e-1``; a key given twice in one mapping is an
error, and so is a coordinate beyond ±MAX_COORDINATE (1 km) or a robot whose start is its goal.
Obstacles are 0.5 m tall and static. Polygons must be convex with vertices listed
counter-clockwise; clockwise input is rejected (not silently reversed) so that what you wrote is
what is simulated. The loader parses the whole file, builds the layout and validates it with
:func:`validate_layout` before returning; any problem raises :class:`SceneError` naming the file
and the item, e.g. ``"scene.yaml: robots[1]: unknown field 'strat' (did you mean 'start'?)"``
or ``"scene.yaml: robot 1: start overlaps robot 0 (distance 0.30 m < 0.40 m)"``.
:func:`save_scene_file` writes any layout (e.g. a generated one) in the same format.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rvop_dist.io import atomic_write_text
from rvop_dist.layout import FloatArray, Obstacles, SceneLayout
from rvop_dist.scenes.validation import SceneError, check_polygon, validate_layout
from rvop_dist.strict_yaml import StrictLoader
from rvop_dist.suggest import did_you_mean

TOP_FIELDS = {"name": False, "view": False, "robots": True, "obstacles": False}  # field → required
ROBOT_FIELDS = {"start": True, "goal": True, "heading": False}
OBSTACLE_FIELDS: dict[str, dict[str, bool]] = {
    "cylinder": {"type": True, "center": True, "radius": True},
    "polygon": {"type": True, "vertices": True},
    "wall": {"type": True, "from": True, "to": True},
}
_OBSTACLE_REF = re.compile(r"obstacle (cylinder|polygon|wall) (\d+)")
VIEW_MARGIN = 1.0  # m, added on each side of the default view
MAX_COORDINATE = 1000.0  # m; far beyond any scene, small enough for float32 observations and drawing
PROGRESS_BYTES = 500_000  # scene files larger than this report progress on stderr


def _suggest(word: str, options: list[str]) -> str:
    return did_you_mean(word, options, cutoff=0.5) or f" (expected one of: {', '.join(options)})"


def _check_fields(item: str, data: object, fields: Mapping[str, bool]) -> Mapping[str, Any]:
    """Mapping check: every required field present, no unknown field."""
    if not isinstance(data, Mapping):
        raise SceneError(
            f"{item}: expected a mapping with fields {', '.join(fields)}, got {type(data).__name__}"
        )
    for key in data:
        if key not in fields:
            raise SceneError(f"{item}: unknown field {key!r}{_suggest(str(key), list(fields))}")
    for key, required in fields.items():
        if required and key not in data:
            raise SceneError(f"{item}: missing field {key!r}")
    return data


def _number(item: str, value: object) -> float:
    # bool is an int subclass; YAML's yes/no must not become 1/0 metres.
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise SceneError(f"{item}: expected a finite number, got {value!r}")
    return float(value)


def _array(item: str, value: object, shape: tuple[int | None, ...]) -> FloatArray:
    """A nested list of numbers with the given shape (None = any length ≥ 1)."""
    want = "[x, y]" if shape == (2,) else "a list of [x, y] pairs" if shape == (None, 2) else str(shape)
    if not isinstance(value, list) or (shape[0] is not None and len(value) != shape[0]) or not value:
        raise SceneError(f"{item}: expected {want}, got {value!r}")
    if len(shape) == 1:
        point = np.array([_number(item, v) for v in value])
        if np.any(np.abs(point) > MAX_COORDINATE):
            raise SceneError(f"{item}: {value!r} lies outside the ±{MAX_COORDINATE:g} m a scene may span")
        return point
    return np.stack([_array(f"{item}[{i}]", v, shape[1:]) for i, v in enumerate(value)])


def _parse_robots(prefix: str, robots: object) -> tuple[FloatArray, FloatArray, FloatArray]:
    if not isinstance(robots, list) or not robots:
        raise SceneError(f"{prefix}robots: expected a non-empty list of robots, got {robots!r}")
    starts, goals, headings = [], [], []
    for i, data in enumerate(robots):
        item = f"{prefix}robots[{i}]"
        r = _check_fields(item, data, ROBOT_FIELDS)
        start, goal = _array(f"{item}.start", r["start"], (2,)), _array(f"{item}.goal", r["goal"], (2,))
        d = goal - start
        if np.allclose(d, 0.0, rtol=0.0, atol=1e-9):
            raise SceneError(f"{item}: start and goal are the same point {start.tolist()}")
        default = float(np.arctan2(d[1], d[0])) if np.any(d != 0.0) else 0.0
        starts.append(start)
        goals.append(goal)
        headings.append(_number(f"{item}.heading", r["heading"]) if "heading" in r else default)
    return np.stack(starts), np.stack(goals), np.array(headings)


def _parse_obstacles(prefix: str, obstacles: object, file_index: dict[tuple[str, int], int]) -> Obstacles:
    """Parse the obstacle list; fills ``file_index[(kind, index within kind)] = position in the file``."""
    if obstacles is None:
        return Obstacles()
    if not isinstance(obstacles, list):
        raise SceneError(f"{prefix}obstacles: expected a list of obstacles, got {obstacles!r}")
    circles, polygons, walls = [], [], []
    per_kind: dict[str, int] = {}  # counted as we go: a search per obstacle made 150 000 take hours
    for i, data in enumerate(obstacles):
        item = f"{prefix}obstacles[{i}]"
        if not isinstance(data, Mapping):
            raise SceneError(f"{item}: expected a mapping with a 'type' field, got {data!r}")
        if "type" not in data:
            raise SceneError(f"{item}: missing field 'type' (one of: {', '.join(OBSTACLE_FIELDS)})")
        kind = data["type"]
        if not isinstance(kind, str) or kind not in OBSTACLE_FIELDS:
            raise SceneError(
                f"{item}: unknown obstacle type {kind!r}{_suggest(str(kind), list(OBSTACLE_FIELDS))}"
            )
        o = _check_fields(item, data, OBSTACLE_FIELDS[kind])
        if kind == "cylinder":
            c, r = _array(f"{item}.center", o["center"], (2,)), _number(f"{item}.radius", o["radius"])
            if r <= 0.0:
                raise SceneError(f"{item}.radius: must be positive, got {r:g}")
            circles.append([c[0], c[1], r])
        elif kind == "polygon":
            polygons.append(check_polygon(item, _array(f"{item}.vertices", o["vertices"], (None, 2))))
        else:
            a, b = _array(f"{item}.from", o["from"], (2,)), _array(f"{item}.to", o["to"], (2,))
            if np.allclose(a, b, rtol=0.0, atol=1e-9):
                raise SceneError(f"{item}: wall has zero length (from == to)")
            walls.append(np.concatenate([a, b]))
        file_index[(kind, per_kind.get(kind, 0))] = i
        per_kind[kind] = per_kind.get(kind, 0) + 1
    return Obstacles(
        circles=np.array(circles, dtype=np.float64).reshape(-1, 3),
        polygons=tuple(polygons),
        walls=np.array(walls, dtype=np.float64).reshape(-1, 4),
    )


def default_view(starts: FloatArray, goals: FloatArray, obstacles: Obstacles) -> tuple[float, float]:
    """A view centred on the origin that shows every start, goal, cylinder and polygon (not walls)."""
    pts = [starts, goals, *obstacles.polygons]
    if len(obstacles.circles):
        c, r = obstacles.circles[:, :2], obstacles.circles[:, 2:]
        pts += [c + r, c - r]
    half = np.abs(np.concatenate(pts)).max(axis=0) + VIEW_MARGIN
    return (float(2 * half[0]), float(2 * half[1]))


def parse_scene(data: object, *, source: str, robot_radius: float = 0.2) -> SceneLayout:
    """Build and validate a layout from already-loaded YAML ``data``; ``source`` prefixes errors."""
    prefix = f"{source}: "
    top = _check_fields(source, data, TOP_FIELDS)
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise SceneError(f"{prefix}name: expected a non-empty string, got {name!r}")
    starts, goals, headings = _parse_robots(prefix, top["robots"])
    file_index: dict[tuple[str, int], int] = {}
    obstacles = _parse_obstacles(prefix, top.get("obstacles"), file_index)
    if "view" in top:
        view_arr = _array(f"{prefix}view", top["view"], (2,))
        if np.any(view_arr <= 0.0):
            raise SceneError(f"{prefix}view: width and height must be positive, got {top['view']!r}")
        view = (float(view_arr[0]), float(view_arr[1]))
    else:
        view = default_view(starts, goals, obstacles)
    layout = SceneLayout(name, starts, headings, goals, obstacles, view)
    try:
        validate_layout(layout, robot_radius)
    except SceneError as err:
        # Validation numbers obstacles per kind; point the user at their own list position.
        message = _OBSTACLE_REF.sub(
            lambda m: f"obstacles[{file_index[(m[1], int(m[2]))]}] ({m[1]})", str(err)
        )
        raise SceneError(f"{prefix}{message}") from None
    return layout


class _FastStrictLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """StrictLoader's rules on libyaml's parser: a 10 MB scene parses in ~25 s, not ~90 s."""

    yaml_constructors = StrictLoader.yaml_constructors
    yaml_implicit_resolvers = StrictLoader.yaml_implicit_resolvers


def load_scene_file(path: str | Path, *, robot_radius: float = 0.2) -> SceneLayout:
    """Read, parse and validate a scene YAML file; raises :class:`SceneError` naming the file.
    A large file (over PROGRESS_BYTES) says on stderr what it is doing: it takes seconds per MB."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > PROGRESS_BYTES:
            print(f"reading scene file {path} ({size / 1e6:.1f} MB) ...", file=sys.stderr, flush=True)
        data = yaml.load(path.read_text(), Loader=_FastStrictLoader)
    except OSError as err:
        raise SceneError(f"{path}: cannot read scene file ({err.strerror})") from None
    except yaml.YAMLError as err:
        raise SceneError(f"{path}: not valid YAML: {' '.join(str(err).split())}") from None
    if size > PROGRESS_BYTES:
        print(f"checking scene file {path} ...", file=sys.stderr, flush=True)
    return parse_scene(data, source=str(path), robot_radius=robot_radius)


def layout_to_dict(layout: SceneLayout) -> dict[str, Any]:
    """The scene-file representation of ``layout`` (plain lists and floats, headings explicit)."""
    obs = layout.obstacles
    obstacles: list[dict[str, Any]] = [
        {"type": "cylinder", "center": [float(x), float(y)], "radius": float(r)} for x, y, r in obs.circles
    ]
    obstacles += [{"type": "polygon", "vertices": np.asarray(v, dtype=float).tolist()} for v in obs.polygons]
    obstacles += [
        {"type": "wall", "from": [float(a), float(b)], "to": [float(c), float(d)]} for a, b, c, d in obs.walls
    ]
    robots = [
        {"start": [float(s[0]), float(s[1])], "heading": float(h), "goal": [float(g[0]), float(g[1])]}
        for s, h, g in zip(layout.starts, layout.headings, layout.goals, strict=True)
    ]
    return {
        "name": layout.name,
        "view": [float(v) for v in layout.view],
        "robots": robots,
        "obstacles": obstacles,
    }


def save_scene_file(layout: SceneLayout, path: str | Path) -> None:
    """Write ``layout`` as a scene YAML file (atomically); :func:`load_scene_file` reads it back exactly."""
    text = yaml.safe_dump(layout_to_dict(layout), sort_keys=False, default_flow_style=None)
    atomic_write_text(Path(path), text)
