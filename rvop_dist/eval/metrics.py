"""Evaluation metrics: pure functions over a recorded episode (docs/evaluation.md "Metric definitions").

Recording convention (``EpisodeRecord``): state 0 is the start; state t (1 <= t <= T) is the
state after t control steps of ``dt`` seconds. ``collided[t - 1, i]`` says robot i was in
geometric collision (shell-shell overlap or shell-obstacle contact) in state t.
``reached_step[i] = k`` means robot i was first within the reach distance of its goal in state k
(so after k control steps, at time k * dt); -1 if never. A robot that has reached its goal is
*parked*: nothing that happens to it afterwards counts.

Per robot i, with k = reached_step[i] and L = time_limit_steps:

* **arrived**: 1 <= k <= L (reached within the time limit; collisions allowed).
* **end step** e: k if arrived, else min(L, T). Everything below is measured over states 0..e.
* **collided**: collided in any state 1..e (up to and *including* the arrival state; collisions
  after arrival do not count, the robot is parked; the robot that hits a parked one does count).
* **success**: arrived and not collided.
* **timeout**: neither arrived nor collided (stuck or too slow).
  (These four flags are computed by :mod:`rvop_dist.outcomes`, which training uses too.)
* **time_to_goal** (s): k * dt for arrived robots, NaN otherwise.
* **path_length** (m): sum of |p_{t+1} - p_t| over t < e (no accumulation after arrival).
* **extra_distance**: path_length / |p_k - p_0|, for arrived robots (NaN otherwise). The
  denominator is the straight line to the *arrival point* (within the reach distance of the
  goal), so the ratio is >= 1 by the triangle inequality.
* **average_speed** (m/s): path_length / time_to_goal, for arrived robots.
* **min_robot_separation** (m): min over other robots j and states 0..e of |p_i - p_j| - 2R
  (negative = overlap; a parked neighbour still counts, it is an obstacle).
* **min_obstacle_clearance** (m): min over states 0..e of (signed distance from the centre to
  the nearest obstacle surface) - R; +inf without obstacles.
* **min_separation**: the smaller of the two.

Per episode: **episode_success** (every robot succeeded), **episode_collision** (some robot
collided), **episode_time** (s, time when the last robot arrived; NaN unless all arrived).

Scene aggregate (``aggregate``, over episodes): robot-level rates are pooled over all robots
of all episodes (RL-RVOp's "success rate" is ``robot_success_rate``) with an episode-bootstrap
95 % interval; episode-level rates (RL-RVO's "success rate" is ``episode_success_rate``) with a
Wilson interval. ``avg_speed``, ``extra_distance`` and ``time_to_goal`` are means over
*successful* robots (pooled, i.e. each successful robot weighs the same), ``avg_speed_norm`` is
the mean of average_speed / max_speed. ``min_separation`` is the worst case over all episodes,
``min_separation_mean`` the mean of the per-episode minima. With the safety filter,
``safety_acted_rate`` is the fraction of active robot-steps whose command it changed and
``safety_mean_change`` the mean |v_filtered - v_command| (m/s) over those.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rvop_dist.eval.intervals import bootstrap_interval, wilson_interval
from rvop_dist.layout import Obstacles
from rvop_dist.outcomes import OUTCOME_RATES, outcome_rates, robot_outcomes
from rvop_dist.safety_env import SafetyCounts

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluated episode; all world frame, metres, seconds (see the module docstring).

    positions: (T+1, N, 2); velocities: (T+1, N, 2) m/s; collided: (T, N) bool;
    reached_step: (N,) int, -1 if never; goals: (N, 2); dt: control period (s);
    max_speed: v_max (m/s); time_limit_steps: control steps allowed (T may be larger);
    obstacles: the episode's static obstacles, or None. ``safety``: with the safety filter, the
    robot-steps it saw (active robots), how many it changed and the summed change |v_out - v_cmd|
    (m/s) of those; None without it.
    """

    positions: FloatArray
    velocities: FloatArray
    collided: npt.NDArray[np.bool_]
    reached_step: npt.NDArray[np.int64]
    goals: FloatArray
    dt: float
    max_speed: float
    time_limit_steps: int
    obstacles: Obstacles | None = None
    safety: SafetyCounts | None = None

    def __post_init__(self) -> None:
        t1, n, _ = np.shape(self.positions)
        checks = {
            "velocities": (np.shape(self.velocities), (t1, n, 2)),
            "collided": (np.shape(self.collided), (t1 - 1, n)),
            "reached_step": (np.shape(self.reached_step), (n,)),
            "goals": (np.shape(self.goals), (n, 2)),
        }
        for name, (got, want) in checks.items():
            if got != want:
                raise ValueError(f"EpisodeRecord.{name} has shape {got}, expected {want}")
        if self.dt <= 0 or self.max_speed <= 0 or self.time_limit_steps <= 0:
            raise ValueError("dt, max_speed and time_limit_steps must be positive")

    @property
    def num_steps(self) -> int:
        return len(self.positions) - 1

    @property
    def num_robots(self) -> int:
        return self.positions.shape[1]


def _segment_distance(points: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points (P, 2) to segments a, b (S, 2) -> (P, S)."""
    ab = b - a
    ap = points[:, None, :] - a[None]
    s = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - s[..., None] * ab, axis=-1)


def obstacle_distance(points: FloatArray, obstacles: Obstacles) -> FloatArray:
    """Signed distance (m) from points (..., 2) to the nearest obstacle surface, negative inside
    a circle or polygon; +inf without obstacles. Returns shape (...)."""
    shape = points.shape[:-1]
    flat = points.reshape(-1, 2)
    best = np.full(len(flat), np.inf)
    circles = np.asarray(obstacles.circles, dtype=float).reshape(-1, 3)
    if len(circles):
        d = np.linalg.norm(flat[:, None] - circles[None, :, :2], axis=-1) - circles[None, :, 2]
        best = np.minimum(best, d.min(axis=1))
    for verts in obstacles.polygons:
        nxt = np.roll(verts, -1, axis=0)
        d = _segment_distance(flat, verts, nxt).min(axis=1)
        edge, rel = nxt - verts, flat[:, None] - verts[None]
        inside = np.all(edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0] > 0, axis=1)
        best = np.minimum(best, np.where(inside, -d, d))
    walls = np.asarray(obstacles.walls, dtype=float).reshape(-1, 4)
    if len(walls):
        best = np.minimum(best, _segment_distance(flat, walls[:, :2], walls[:, 2:]).min(axis=1))
    return best.reshape(shape)


def episode_metrics(record: EpisodeRecord, robot_radius: float) -> dict[str, FloatArray | float]:
    """Per-robot arrays (N,) and episode scalars for one episode (definitions: module docstring).

    Keys, per robot: arrived, collided, success, timeout (bool); time_to_goal, path_length,
    straight_distance, extra_distance, average_speed, min_robot_separation,
    min_obstacle_clearance, min_separation (float, NaN where undefined). Per episode:
    episode_success, episode_collision (bool), episode_time (s), num_robots.
    """
    n, horizon = record.num_robots, record.num_steps
    k = np.asarray(record.reached_step, dtype=np.int64)
    arrived = (k >= 1) & (k <= record.time_limit_steps) & (k <= horizon)
    end = np.where(arrived, k, min(record.time_limit_steps, horizon))  # last counted state
    steps = np.arange(1, horizon + 1)[:, None]  # state index of collided[t - 1]
    counted = steps <= end[None, :]  # (T, N)
    outcomes = robot_outcomes(arrived, np.any(np.asarray(record.collided, bool) & counted, axis=0))
    collided, success = outcomes["collided"], outcomes["success"]

    pos = np.asarray(record.positions, dtype=float)
    step_len = np.linalg.norm(np.diff(pos, axis=0), axis=-1)  # (T, N)
    path_length = (step_len * counted).sum(axis=0)
    final = pos[end, np.arange(n)]
    straight = np.linalg.norm(final - pos[0], axis=-1)
    time_to_goal = np.where(arrived, k * record.dt, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        extra = np.where(arrived, path_length / straight, np.nan)
        speed = np.where(arrived, path_length / time_to_goal, np.nan)

    in_window = np.arange(horizon + 1)[:, None] <= end[None, :]  # (T+1, N) states 0..e
    centre = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)  # (T+1, N, N)
    centre[:, np.arange(n), np.arange(n)] = np.inf
    robot_sep = np.where(in_window, centre.min(axis=2), np.inf).min(axis=0) - 2.0 * robot_radius
    if record.obstacles is not None and record.obstacles.count:
        clearance = obstacle_distance(pos, record.obstacles) - robot_radius
        obst_sep = np.where(in_window, clearance, np.inf).min(axis=0)
    else:
        obst_sep = np.full(n, np.inf)

    return {
        **outcomes,
        "time_to_goal": time_to_goal,
        "path_length": path_length,
        "straight_distance": straight,
        "extra_distance": extra,
        "average_speed": speed,
        "min_robot_separation": robot_sep,
        "min_obstacle_clearance": obst_sep,
        "min_separation": np.minimum(robot_sep, obst_sep),
        "episode_success": bool(success.all()),
        "episode_collision": bool(collided.any()),
        "episode_time": float(k.max() * record.dt) if arrived.all() else math.nan,
        "num_robots": n,
    }


def _mean(values: FloatArray) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def aggregate(
    records: Sequence[EpisodeRecord],
    *,
    robot_radius: float,
    z: float = 1.96,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, float]:
    """Scene-level metrics over episodes (definitions: module docstring).

    Rates come with ``<name>_lo`` / ``<name>_hi`` 95 % bounds: Wilson (``z``) for episode-level
    rates, episode bootstrap (``n_boot``, ``seed``) for robot-level ones.
    """
    if not records:
        raise ValueError("aggregate needs at least one episode")
    per = [episode_metrics(r, robot_radius) for r in records]
    robots = np.array([p["num_robots"] for p in per], dtype=float)
    out: dict[str, float] = {"num_episodes": float(len(per)), "num_robots": float(robots.sum())}

    per_episode = [outcome_rates(p) for p in per]
    for name in OUTCOME_RATES:
        frac = np.array([rates[name] for rates in per_episode])
        out[name] = float((frac * robots).sum() / robots.sum())
        out[f"{name}_lo"], out[f"{name}_hi"] = bootstrap_interval(frac, robots, n_boot=n_boot, seed=seed)

    for name, key in (
        ("episode_success_rate", "episode_success"),
        ("episode_collision_rate", "episode_collision"),
    ):
        hits = int(sum(bool(p[key]) for p in per))
        out[name] = hits / len(per)
        out[f"{name}_lo"], out[f"{name}_hi"] = wilson_interval(hits, len(per), z)

    succ = [np.asarray(p["success"]) for p in per]
    n_succ = np.array([s.sum() for s in succ], dtype=float)
    for name, key in (
        ("avg_speed", "average_speed"),
        ("extra_distance", "extra_distance"),
        ("time_to_goal", "time_to_goal"),
    ):
        pooled = np.concatenate([np.asarray(p[key])[s] for p, s in zip(per, succ, strict=True)])
        out[name] = _mean(pooled)
        if name == "avg_speed":
            means = np.array([_mean(np.asarray(p[key])[s]) for p, s in zip(per, succ, strict=True)])
            out["avg_speed_lo"], out["avg_speed_hi"] = bootstrap_interval(
                means, n_succ, n_boot=n_boot, seed=seed
            )
    out["avg_speed_norm"] = _mean(
        np.concatenate(
            [
                np.asarray(p["average_speed"])[s] / r.max_speed
                for p, s, r in zip(per, succ, records, strict=True)
            ]
        )
    )
    out["episode_time"] = _mean(np.array([p["episode_time"] for p in per if p["episode_success"]]))
    minima = np.array([float(np.min(p["min_separation"])) for p in per])
    out["min_separation"] = float(minima.min())
    out["min_separation_mean"] = float(minima.mean()) if np.all(np.isfinite(minima)) else math.nan
    counts = [r.safety for r in records if r.safety is not None]
    if counts:  # with the safety filter: how often it acted and by how much
        steps, acted = sum(c.steps for c in counts), sum(c.acted for c in counts)
        out["safety_acted_rate"] = acted / steps if steps else 0.0
        out["safety_mean_change"] = sum(c.change for c in counts) / acted if acted else 0.0
    return out
