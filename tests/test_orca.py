"""ORCA baseline: hand cases, properties, and agreement with RVO2 (pyrvo) on random cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.eval.orca import ObstacleEdges, OrcaPlanner, obstacle_polygons
from rvop_dist.layout import Obstacles

PARAMS = dict(
    radius=0.23,
    max_speed=1.0,
    neighbor_dist=3.0,
    max_neighbors=16,
    time_horizon=2.0,
    time_horizon_obst=2.0,
    time_step=0.04,
)


def planner(obstacles: Obstacles | None = None, **overrides: float) -> OrcaPlanner:
    p = OrcaPlanner(**{**PARAMS, **overrides})
    if obstacles is not None:
        p.set_obstacles(obstacles)
    return p


def min_distance_within(rel_pos: np.ndarray, rel_vel: np.ndarray, horizon: float) -> float:
    """Smallest |rel_pos - rel_vel t| over t in [0, horizon] (B approached by A at rel_vel)."""
    t = np.clip(rel_pos @ rel_vel / max(rel_vel @ rel_vel, 1e-12), 0.0, horizon)
    return float(np.linalg.norm(rel_pos - rel_vel * t))


# --------------------------------------------------------------------------- hand cases


def test_lone_robot_gets_preferred_velocity_clipped_to_max_speed() -> None:
    p = planner()
    out = p.compute_velocities(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[3.0, 4.0]]), np.array([True]))
    np.testing.assert_allclose(out, [[0.6, 0.8]], atol=1e-12)
    out = p.compute_velocities(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[0.3, -0.1]]), np.array([True]))
    np.testing.assert_allclose(out, [[0.3, -0.1]], atol=1e-12)


def test_head_on_pair_swerves_symmetrically_and_avoids_each_other() -> None:
    pos = np.array([[-1.2, 0.0], [1.2, 0.0]])  # 2.4 m apart: within neighbor_dist, 1.2 s to contact
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    out = planner().compute_velocities(pos, vel, vel.copy(), np.array([True, True]))
    np.testing.assert_allclose(out[0], -out[1], atol=1e-12)  # point-symmetric response
    assert out[0, 1] < -0.05 and out[1, 1] > 0.05  # both deflect to their right (RVO2's tie rule) ...
    assert out[0, 0] < 1.0  # ... and slows down
    # Together the two halves remove the conflict over the time horizon.
    gap = min_distance_within(pos[1] - pos[0], out[0] - out[1], PARAMS["time_horizon"])
    assert gap >= 2 * PARAMS["radius"] - 1e-6


def test_robot_heading_at_wall_slows_so_it_cannot_reach_it_within_the_horizon() -> None:
    wall = Obstacles(walls=np.array([[1.0, -5.0, 1.0, 5.0]]))
    p = planner(wall)
    for pref in ([1.0, 0.0], [1.0, 0.4]):
        out = p.compute_velocities(
            np.zeros((1, 2)), np.array([[1.0, 0.0]]), np.array([pref]), np.array([True])
        )
        # Within tau_obst the shell must not reach the wall: v_x * tau_obst <= 1 - radius.
        assert out[0, 0] <= (1.0 - PARAMS["radius"]) / PARAMS["time_horizon_obst"] + 1e-9
        assert np.linalg.norm(out[0]) <= 1.0 + 1e-9
    assert out[0, 1] > 0.3  # the oblique one slides along the wall instead of stopping


def test_inactive_robots_stay_put_and_are_avoided_with_full_responsibility() -> None:
    pos = np.array([[0.0, 0.0], [1.2, 0.05]])
    pref = np.array([[1.0, 0.0], [1.0, 0.0]])
    still = np.array([[1.0, 0.0], [0.0, 0.0]])
    moving = np.array([[1.0, 0.0], [0.7, 0.0]])
    both = planner().compute_velocities(pos, still, pref, np.array([True, True]))
    parked = planner().compute_velocities(pos, moving, pref, np.array([True, False]))
    parked_still = planner().compute_velocities(pos, still, pref, np.array([True, False]))
    np.testing.assert_array_equal(parked[1], [0.0, 0.0])
    np.testing.assert_allclose(parked, parked_still, atol=1e-12)  # a parked robot's velocity is ignored
    horizon, contact = PARAMS["time_horizon"], 2 * PARAMS["radius"]
    # Against a parked robot A alone must leave the velocity obstacle ...
    assert min_distance_within(pos[1], parked[0], horizon) >= contact - 1e-6
    # ... whereas against a reciprocating one (at rest now) it only does half of the work.
    assert min_distance_within(pos[1], both[0], horizon) < contact - 0.01


def test_no_active_robots_returns_zeros() -> None:
    out = planner().compute_velocities(np.ones((3, 2)), np.ones((3, 2)), np.ones((3, 2)), np.zeros(3, bool))
    np.testing.assert_array_equal(out, 0.0)


def test_circle_becomes_circumscribing_ccw_polygon() -> None:
    (poly,) = obstacle_polygons(Obstacles(circles=np.array([[1.0, 2.0, 0.5]])), circle_sides=16)
    assert poly.shape == (16, 2)
    mid = 0.5 * (poly + np.roll(poly, -1, axis=0))
    np.testing.assert_allclose(np.linalg.norm(mid - [1.0, 2.0], axis=1), 0.5)  # apothem = r
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    assert area > 0


def test_clockwise_polygon_is_rejected() -> None:
    square_cw = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="counter-clockwise"):
        ObstacleEdges.from_polygons([square_cw])


# --------------------------------------------------------------------------- properties


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12))
def test_speed_bounded_and_permutation_equivariant(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-3, 3, (n, 2))
    vel = rng.uniform(-0.7, 0.7, (n, 2))
    pref = rng.uniform(-2, 2, (n, 2))
    active = rng.random(n) < 0.8
    obs = Obstacles(circles=np.array([[0.0, 0.0, 0.4]]), walls=np.array([[-4.0, 3.5, 4.0, 3.5]]))
    p = planner(obs)
    out = p.compute_velocities(pos, vel, pref, active)
    assert np.all(np.linalg.norm(out, axis=1) <= PARAMS["max_speed"] + 1e-9)
    assert np.all(out[~active] == 0.0)
    perm = rng.permutation(n)
    out_perm = p.compute_velocities(pos[perm], vel[perm], pref[perm], active[perm])
    np.testing.assert_allclose(out_perm, out[perm], atol=1e-9)


# --------------------------------------------------------------------------- reference: RVO2


def _random_obstacles(
    rng: np.random.Generator,
    count: int,
) -> tuple[Obstacles, list[tuple[np.ndarray, float]]]:
    """Separated obstacles (bounding discs 0.1 m apart): circles, convex polygons, walls."""
    discs: list[tuple[np.ndarray, float]] = []
    circles, polygons, walls = [], [], []
    while len(discs) < count:
        c, r = rng.uniform(-4, 4, 2), rng.uniform(0.15, 0.8)
        if any(np.linalg.norm(c - c2) < r + r2 + 0.1 for c2, r2 in discs):
            continue
        discs.append((c, r / np.cos(np.pi / 16)))
        kind = rng.integers(3)
        if kind == 0:
            circles.append([*c, 0.9 * r])
        elif kind == 1:
            ang = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(3, 6)))
            polygons.append(c + r * np.c_[np.cos(ang), np.sin(ang)])
        else:
            a = rng.uniform(0, np.pi)
            d = r * np.array([np.cos(a), np.sin(a)])
            walls.append([*(c - d), *(c + d)])
    obstacles = Obstacles(
        circles=np.array(circles).reshape(-1, 3),
        polygons=tuple(polygons),
        walls=np.array(walls).reshape(-1, 4),
    )
    return obstacles, discs


def _random_case(rng: np.random.Generator, clean: bool):
    n = int(rng.integers(1, 25))
    obstacles, discs = _random_obstacles(rng, int(rng.integers(0, 5)))
    pos: list[np.ndarray] = []
    while len(pos) < n:
        q = rng.uniform(-4.5, 4.5, 2)
        if clean and (
            any(np.linalg.norm(q - c) < r + 0.24 for c, r in discs)
            or any(np.linalg.norm(q - o) < 0.47 for o in pos)
        ):
            continue  # clean: nobody touches an obstacle or another robot
        pos.append(q)
    vel = rng.uniform(-1, 1, (n, 2))
    vel *= rng.uniform(0, 1, (n, 1)) / np.maximum(np.linalg.norm(vel, axis=1, keepdims=True), 1e-9)
    return np.array(pos), vel, rng.uniform(-1.5, 1.5, (n, 2)), obstacles


def _rvo2_step(pyrvo, pos, vel, pref, obstacles: Obstacles) -> np.ndarray:  # noqa: ANN001
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(PARAMS["time_step"])
    sim.set_agent_defaults(
        PARAMS["neighbor_dist"],
        PARAMS["max_neighbors"],
        PARAMS["time_horizon"],
        PARAMS["time_horizon_obst"],
        PARAMS["radius"],
        PARAMS["max_speed"],
    )
    for poly in obstacle_polygons(obstacles, circle_sides=16):
        sim.add_obstacle([tuple(map(float, v)) for v in poly])
    sim.process_obstacles()
    for i in range(len(pos)):
        sim.add_agent(tuple(map(float, pos[i])))
        sim.set_agent_velocity(i, tuple(map(float, vel[i])))
        sim.set_agent_pref_velocity(i, tuple(map(float, pref[i])))
    sim.do_step()
    return np.array([sim.get_agent_velocity(i).to_tuple() for i in range(len(pos))])


@pytest.mark.parametrize("clean, min_fraction", [(True, 1.0), (False, 0.995)])
def test_matches_rvo2_on_random_cases(clean: bool, min_fraction: float) -> None:
    """One step of our ORCA vs one RVO2 ``do_step`` (pyrvo, float32), |dv| < 1e-3 m/s.

    Both seeded sets agree on every robot (738 and 757). Over a larger sweep (7,333 robots,
    overlapping obstacles and robots inside obstacles allowed) 99.74 % agree; the rest are RVO2
    artefacts: its BSP tree splits obstacle edges at other obstacles' edge lines and the split
    points act as extra vertices when a robot touches that edge, and the infeasible-LP fallback
    (LP3) is sensitive to RVO2's float32 round-off. Dropping the "already covered" pruning of
    obstacle lines makes the clean set fail (1 robot), so the threshold there is exact.
    """
    import pyrvo  # a test extra (pyproject.toml: dev): a missing install fails, not skips

    rng = np.random.default_rng(7 if clean else 8)
    matched = total = 0
    for _ in range(60):
        pos, vel, pref, obstacles = _random_case(rng, clean)
        ours = planner(obstacles).compute_velocities(pos, vel, pref, np.ones(len(pos), bool))
        ref = _rvo2_step(pyrvo, pos, vel, pref, obstacles)
        matched += int(np.sum(np.linalg.norm(ours - ref, axis=1) < 1e-3))
        total += len(pos)
    assert matched / total >= min_fraction, f"{matched}/{total} match RVO2"
