"""Parametric scene families for baselines, named ``"family:key=value,key=value"``.

* ``circle:N=20,r=4``: N robots evenly on a circle of radius r (m), first slot at angle 0 (no
  random rotation), each start jittered by U(±0.05 m) per axis; the goal is the antipode of the
  robot's *slot* (not of the jittered start), so the jitter breaks the perfect symmetry that
  deadlocks reciprocal planners such as ORCA. Random headings. View (2r + 4) square.
* ``circle:N=20,r=4,obstacles=10``: plus that many small obstacles (the original generator's "t" draw:
  cylinders, triangles, quads) evenly on a ring of radius r/2 with a random rotation.
* ``random:N=10,size=8``: starts and goals uniform in the square [−size/2, size/2]², rejection
  sampled so that starts are ≥ 2R + 0.1 m apart and goals too (R = robot radius).

Parameters are parsed strictly: an unknown, repeated or malformed parameter raises ``ValueError``
naming it. Omitted parameters take the defaults in ``FAMILIES``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rvop_dist.layout import FloatArray, SceneLayout
from rvop_dist.scenes import primitives as P
from rvop_dist.scenes.primitives import random_headings
from rvop_dist.scenes.scene_file import MAX_COORDINATE
from rvop_dist.scenes.validation import MAX_OBSTACLES, MAX_ROBOTS, SceneError, draw_valid, validate_layout
from rvop_dist.suggest import did_you_mean

START_JITTER = 0.05  # m, per axis, circle family
RANDOM_SEPARATION_MARGIN = 0.1  # m, added to 2R in the random family
_CANDIDATES = 64  # random family: candidates drawn per rejection round
_MAX_ROUNDS = 200  # random family: rounds per robot before giving up


def _positive_int(v: str) -> int:
    n = int(v)
    if n <= 0:
        raise ValueError
    return n


def _non_negative_int(v: str) -> int:
    n = int(v)
    if n < 0:
        raise ValueError
    return n


def _positive_float(v: str) -> float:
    x = float(v)
    if not (np.isfinite(x) and x > 0.0):
        raise ValueError
    return x


class _TooLarge(ValueError):
    """A parameter above its bound; the message says which bound."""


def _at_most(parse: Callable[[str], Any], upper: float, unit: str) -> Callable[[str], Any]:
    """``parse`` bounded above: sizes are refused before a layout is built (circle:N=10**8 once
    allocated gigabytes before any check ran)."""

    def bounded(v: str) -> Any:
        x = parse(v)
        if x > upper:
            raise _TooLarge(f"at most {upper:g} {unit}")
        return x

    return bounded


# family → {parameter: (parser, default, what the parser accepts)}
FAMILIES: dict[str, dict[str, tuple[Callable[[str], Any], Any, str]]] = {
    "circle": {
        "N": (_at_most(_positive_int, MAX_ROBOTS, "robots per scene"), 20, "a positive integer"),
        "r": (
            _at_most(_positive_float, MAX_COORDINATE, "m (a scene spans at most ±1 km)"),
            4.0,
            "a positive number (m)",
        ),
        "obstacles": (
            _at_most(_non_negative_int, MAX_OBSTACLES, "obstacles per scene"),
            0,
            "a non-negative integer",
        ),
    },
    "random": {
        "N": (_at_most(_positive_int, MAX_ROBOTS, "robots per scene"), 10, "a positive integer"),
        "size": (
            _at_most(_positive_float, 2 * MAX_COORDINATE, "m (a scene spans at most ±1 km)"),
            8.0,
            "a positive number (m)",
        ),
    },
}


def parse_family(name: str) -> tuple[str, dict[str, Any]]:
    """``"circle:N=20,r=4"`` → ``("circle", {"N": 20, "r": 4.0, "obstacles": 0})``; strict."""
    family, _, rest = name.partition(":")
    if family not in FAMILIES:
        raise ValueError(f"unknown scene family {family!r}{did_you_mean(family, FAMILIES)}")
    schema = FAMILIES[family]
    params = {key: default for key, (_, default, _) in schema.items()}
    seen: set[str] = set()
    for item in rest.split(",") if rest.strip() else []:
        key, eq, value = (s.strip() for s in item.partition("="))
        if not eq or not key:
            raise ValueError(f"scene {name!r}: parameter {item.strip()!r} is not of the form key=value")
        if key not in schema:
            hint = did_you_mean(key, schema, ignore_case=True)  # so that "n=20" suggests "N"
            raise ValueError(f"scene {name!r}: unknown parameter {key!r}{hint}; known: {', '.join(schema)}")
        if key in seen:
            raise ValueError(f"scene {name!r}: parameter {key!r} given twice")
        parser, _, accepts = schema[key]
        try:
            params[key] = parser(value)
        except _TooLarge as err:
            raise ValueError(f"scene {name!r}: parameter {key!r} must be {err}, got {value!r}") from None
        except ValueError:
            raise ValueError(f"scene {name!r}: parameter {key!r} must be {accepts}, got {value!r}") from None
        seen.add(key)
    return family, params


def _circle(
    rng: np.random.Generator, N: int, r: float, obstacles: int
) -> tuple[FloatArray, FloatArray, P.ObstacleBuilder]:
    slots = P.evenly_on_ring(None, N, radius=r)
    starts = slots + rng.uniform(-START_JITTER, START_JITTER, size=slots.shape)
    obs = P.ObstacleBuilder()
    if obstacles:
        P.small_obstacles(obs, rng, P.evenly_on_ring(rng, obstacles, radius=r / 2.0), t=True)
    return starts, -slots, obs


def _spread_points(rng: np.random.Generator, n: int, half: float, min_dist: float, what: str) -> FloatArray:
    """``n`` points uniform in [−half, half]², each ≥ ``min_dist`` from the earlier ones. (n, 2)."""
    points = np.empty((0, 2))
    for i in range(n):
        for _ in range(_MAX_ROUNDS):
            cand = rng.uniform(-half, half, size=(_CANDIDATES, 2))
            d = np.linalg.norm(cand[:, None, :] - points[None, :, :], axis=-1).min(axis=1, initial=np.inf)
            ok = np.flatnonzero(d >= min_dist)
            if len(ok):
                points = np.vstack([points, cand[ok[0]]])
                break
        else:
            raise SceneError(
                f"random scene: cannot place {what} {i} of {n} at least {min_dist:.2f} m apart "
                f"in a {2 * half:g} m square"
            )
    return points


def make_family_layout(name: str, rng: np.random.Generator, *, robot_radius: float) -> SceneLayout:
    """A validated layout of a parametric family scene (see module docstring)."""
    family, params = parse_family(name)
    if family == "circle":
        view = (2.0 * params["r"] + 4.0,) * 2

        def draw() -> SceneLayout:
            starts, goals, obs = _circle(rng, params["N"], params["r"], params["obstacles"])
            return SceneLayout(name, starts, random_headings(rng, len(starts)), goals, obs.build(), view)

        return draw_valid(draw, robot_radius)
    half, n = params["size"] / 2.0, params["N"]
    min_dist = 2.0 * robot_radius + RANDOM_SEPARATION_MARGIN
    starts = _spread_points(rng, n, half, min_dist, "start")
    goals = _spread_points(rng, n, half, min_dist, "goal")
    view = (params["size"] + 2.0,) * 2
    layout = SceneLayout(name, starts, random_headings(rng, n), goals, P.ObstacleBuilder().build(), view)
    validate_layout(layout, robot_radius)
    return layout
