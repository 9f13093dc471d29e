"""Safety filter (rvop_dist.safety): hand-derived cases, brute-force checks, properties, bad input."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import static_contours
from rvop_dist.safety import (
    Neighbours,
    SafetyConfig,
    command_velocity,
    filter_action,
    filter_actions,
    half_planes,
    safe_velocities,
    safe_velocity,
    velocity_to_action,
    velocity_wheel_speeds,
)
from rvop_dist.safety.filter import solve
from rvop_dist.sim.control import differential_wheel_speeds

R, VMAX = 0.2, 1.0
# The geometry of the lines themselves: the "holonomic" dynamics (the "lag" lines map these; below)
CFG = SafetyConfig(margin=0.03, horizon=2.0, obstacle_horizon=1.0, dynamics="holonomic")


def grid(step: float = 0.005) -> np.ndarray:
    """Velocities on a square grid inside the speed disc, (G, 2)."""
    axis = np.arange(-VMAX, VMAX + step / 2, step)
    g = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)
    return g[np.hypot(g[:, 0], g[:, 1]) <= VMAX]


def line_violation(points: np.ndarray, dirs: np.ndarray, v: np.ndarray) -> np.ndarray:
    """det(d, p - v) per (velocity, line): > 0 where v is outside the half-plane. v (G, 2)."""
    w = points[None] - v[:, None]
    return dirs[None, :, 0] * w[..., 1] - dirs[None, :, 1] * w[..., 0]


def min_gap(rel_pos: np.ndarray, rel_vel: np.ndarray, horizon: float) -> float:
    """Smallest centre distance |rel_pos - rel_vel t| over t in [0, horizon]."""
    t = np.clip(rel_pos @ rel_vel / max(rel_vel @ rel_vel, 1e-12), 0.0, horizon)
    return float(np.linalg.norm(rel_pos - rel_vel * t))


# --------------------------------------------------------------------------- hand-derived cases


def test_head_on_pair_both_turn_to_their_right_and_keep_the_margin() -> None:
    pos = np.array([[-1.0, 0.0], [1.0, 0.0]])
    vel = np.array([[0.8, 0.0], [-0.8, 0.0]])
    out = safe_velocities(pos, vel, vel, radius=R, max_speed=VMAX, config=CFG)
    v = out.velocities
    assert out.changed.all() and out.feasible.all()
    np.testing.assert_allclose(v[0], -v[1], atol=1e-12)  # point-symmetric: the same turn for both
    assert v[0, 1] < -0.05 and v[1, 1] > 0.05  # each to its own right (+x robot to -y, -x robot to +y)
    # the two halves together keep the discs a margin apart over the horizon
    assert min_gap(pos[1] - pos[0], v[0] - v[1], CFG.horizon) >= 2 * R + CFG.margin - 1e-9


@pytest.mark.parametrize("command", [[1.0, 0.0], [0.6, 0.6], [0.3, -0.2]])
def test_robot_driving_at_a_wall_approaches_it_at_most_at_gap_over_tau(command: list[float]) -> None:
    contours = static_contours(Obstacles(walls=np.array([[1.0, -5.0, 1.0, 5.0]])), R)
    out = safe_velocity(
        [0.0, 0.0], [1.0, 0.0], command, radius=R, max_speed=VMAX, contours=contours, config=CFG
    )
    bound = (1.0 - R - CFG.margin) / CFG.tau_obstacle  # 0.77 m/s towards the wall
    assert out.velocity[0] <= bound + 1e-12
    # the closest point of {v_x <= bound} in the disc keeps the tangential part
    expected = [min(command[0], bound), command[1]]
    np.testing.assert_allclose(out.velocity, expected, atol=1e-12)
    assert out.changed == (command[0] > bound)


def test_an_obstacle_margin_of_its_own_moves_only_the_obstacle_lines() -> None:
    """safety.obstacle_margin: the wall's bound is (gap - obstacle_margin) / tau; a robot's line
    keeps the robots' margin."""
    contours = static_contours(Obstacles(walls=np.array([[1.0, -5.0, 1.0, 5.0]])), R)
    wide = dataclasses.replace(CFG, obstacle_margin=0.2)
    assert wide.margin_obstacle == 0.2 and CFG.margin_obstacle == CFG.margin
    out = safe_velocity(
        [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], radius=R, max_speed=VMAX, contours=contours, config=wide
    )
    np.testing.assert_allclose(out.velocity, [(1.0 - R - 0.2) / CFG.tau_obstacle, 0.0], atol=1e-12)
    pos, vel = np.array([[-1.0, 0.0], [1.0, 0.0]]), np.array([[0.8, 0.0], [-0.8, 0.0]])
    same = safe_velocities(pos, vel, vel, radius=R, max_speed=VMAX, config=wide).velocities
    np.testing.assert_array_equal(
        same, safe_velocities(pos, vel, vel, radius=R, max_speed=VMAX, config=CFG).velocities
    )
    with pytest.raises(ValueError, match="obstacle_margin"):
        dataclasses.replace(CFG, obstacle_margin=-0.1)


def test_robot_inside_the_margin_of_a_wall_must_back_off() -> None:
    contours = static_contours(Obstacles(walls=np.array([[1.0, -5.0, 1.0, 5.0]])), R)
    out = safe_velocity(
        [0.79, 0.0], [0.0, 0.0], [1.0, 0.0], radius=R, max_speed=VMAX, contours=contours, config=CFG
    )
    gap = 1.0 - 0.79 - R - CFG.margin  # -0.02: inside the margin
    np.testing.assert_allclose(out.velocity, [gap / CFG.tau_obstacle, 0.0], atol=1e-12)


def test_safe_command_passes_through_bit_for_bit() -> None:
    contours = static_contours(Obstacles(circles=np.array([[0.0, 2.0, 0.3]])), R)
    nb = Neighbours(positions=[[1.0, 0.0], [-1.5, 0.5]], velocities=[[0.5, 0.0], [0.0, 0.1]], radii=R)
    command = np.array([-0.1234567891234, -0.3456789123456])  # moving away from everything
    out = safe_velocity(
        [0.0, 0.0],
        [0.0, 0.0],
        command,
        radius=R,
        max_speed=VMAX,
        neighbours=nb,
        contours=contours,
        heading=-0.9,
    )
    assert not out.changed and out.feasible and out.violation == 0.0
    assert out.velocity.tobytes() == command.tobytes()
    action = np.array([0.31, -0.47], dtype=np.float32)
    kept, result = filter_action(
        action, -0.9, [0.0, 0.0], [0.0, 0.0], radius=R, max_speed=VMAX, neighbours=nb, contours=contours
    )
    assert kept is action and not result.changed  # the policy's own action object


def test_infeasible_crowd_gets_the_least_violating_velocity() -> None:
    # six robots all around, closer than 2R + margin and closing in: no velocity satisfies all
    angles = np.arange(6) * np.pi / 3 + 0.1
    ring = 0.41 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    nb = Neighbours(positions=ring, velocities=-0.5 * ring, radii=R)
    out = safe_velocity(
        [0.0, 0.0], [0.2, 0.0], [1.0, 0.0], radius=R, max_speed=VMAX, neighbours=nb, config=CFG
    )
    assert not out.feasible and out.violation > 0.0
    points, dirs, n_hard = half_planes(
        [0.0, 0.0], [0.2, 0.0], radius=R, max_speed=VMAX, neighbours=nb, config=CFG
    )
    assert n_hard == 0 and len(points) == 6
    worst_on_grid = line_violation(points, dirs, grid()).max(axis=1).min()
    worst_here = line_violation(points, dirs, out.velocity[None]).max()
    np.testing.assert_allclose(out.violation, worst_here, atol=1e-12)
    assert worst_here <= worst_on_grid + 1e-9  # no velocity in the disc violates less
    assert worst_here >= worst_on_grid - 0.005  # and the grid (step 5 mm/s) comes close to it


def test_infeasible_crowd_by_a_wall_keeps_the_wall_hard() -> None:
    contours = static_contours(Obstacles(walls=np.array([[0.5, -5.0, 0.5, 5.0]])), R)
    nb = Neighbours(
        positions=[[-0.4, 0.0], [0.0, 0.42], [0.0, -0.42]],
        velocities=[[0.6, 0], [0, -0.6], [0, 0.6]],
        radii=R,
    )
    args: dict[str, Any] = dict(radius=R, max_speed=VMAX, neighbours=nb, contours=contours, config=CFG)
    out = safe_velocity([0.0, 0.0], [0.0, 0.0], [1.0, 0.0], **args)
    points, dirs, n_hard = half_planes([0.0, 0.0], [0.0, 0.0], **args)
    assert n_hard == 1 and not out.feasible
    assert line_violation(points[:1], dirs[:1], out.velocity[None]).max() <= 1e-12
    g = grid()
    g = g[line_violation(points[:1], dirs[:1], g)[:, 0] <= 0.0]
    worst_on_grid = line_violation(points[1:], dirs[1:], g).max(axis=1).min()
    assert line_violation(points[1:], dirs[1:], out.velocity[None]).max() <= worst_on_grid + 1e-9


def test_conflicting_obstacle_lines_give_a_finite_least_violating_velocity() -> None:
    # a corridor narrower than the robot plus margins: both walls are violated whatever it does
    walls = np.array([[-5.0, 0.22, 5.0, 0.22], [5.0, -0.22, -5.0, -0.22]])
    contours = static_contours(Obstacles(walls=walls), R)
    out = safe_velocity(
        [0.0, 0.01], [0.5, 0.0], [0.5, 0.3], radius=R, max_speed=VMAX, contours=contours, config=CFG
    )
    assert np.all(np.isfinite(out.velocity)) and not out.feasible
    # least violating: centre the robot, y-velocity splitting the two equal violations
    assert out.velocity[1] == pytest.approx(-0.01 / CFG.tau_obstacle, abs=1e-9)


def test_lone_robot_gets_its_command_limited_to_v_max() -> None:
    out = safe_velocity([0.0, 0.0], [0.0, 0.0], [3.0, 4.0], radius=R, max_speed=VMAX, heading=0.3)
    np.testing.assert_allclose(out.velocity, [0.6, 0.8], atol=1e-15)
    assert np.hypot(*out.velocity) <= VMAX and out.changed
    same = safe_velocity(
        [0.0, 0.0],
        [0.0, 0.0],
        [0.3, -0.1],
        radius=R,
        max_speed=VMAX,
        neighbours=Neighbours([], [], R),
        heading=0.0,
    )
    assert same.velocity.tolist() == [0.3, -0.1] and not same.changed


# --------------------------------------------------------------------------- scene form, actions


def _scene(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    pos = rng.uniform(-2.5, 2.5, (n, 2))
    vel = rng.uniform(-0.7, 0.7, (n, 2))
    cmd = rng.uniform(-1.0, 1.0, (n, 2))
    return pos, vel, cmd, rng.random(n) < 0.8


OBSTACLES = Obstacles(
    circles=np.array([[0.0, 0.0, 0.3]]),
    polygons=(np.array([[1.5, 1.5], [2.2, 1.6], [1.8, 2.2]]),),
    walls=np.array([[-3.0, 3.0, 3.0, 3.0]]),
)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 20))
def test_scene_form_equals_one_robot_form_bit_for_bit(seed: int, n: int) -> None:
    pos, vel, cmd, active = _scene(np.random.default_rng(seed), n)
    contours = static_contours(OBSTACLES, R)
    kw: dict[str, Any] = dict(
        radius=R, max_speed=VMAX, contours=contours, config=CFG, max_neighbours=6, sensing_range=3.0
    )
    batch = safe_velocities(pos, vel, cmd, active=active, **kw)
    for i in range(n):
        if not active[i]:
            assert batch.velocities[i].tobytes() == cmd[i].tobytes() and not batch.changed[i]
            continue
        others = np.arange(n) != i
        nb = Neighbours(pos[others], vel[others], R, reciprocal=active[others])
        one = safe_velocity(pos[i], vel[i], cmd[i], neighbours=nb, **kw)
        assert one.velocity.tobytes() == batch.velocities[i].tobytes()
        assert (one.changed, one.feasible) == (batch.changed[i], batch.feasible[i])
    assert np.all(np.hypot(batch.velocities[active, 0], batch.velocities[active, 1]) <= VMAX)


def test_actions_round_trip_and_wheels_use_the_training_controller() -> None:
    rng = np.random.default_rng(3)
    actions, headings = rng.uniform(-1, 1, (50, 2)), rng.uniform(-np.pi, np.pi, 50)
    v = command_velocity(actions, headings, VMAX)
    assert np.all(np.hypot(v[:, 0], v[:, 1]) <= VMAX)
    inside = np.hypot(actions[:, 0], actions[:, 1]) <= 1.0
    np.testing.assert_allclose(velocity_to_action(v, headings, VMAX)[inside], actions[inside], atol=1e-12)
    kw: dict[str, Any] = dict(max_speed=VMAX, wheel_radius=0.04, wheel_separation=0.28, heading_tau=0.2)
    np.testing.assert_allclose(
        velocity_wheel_speeds(v, headings, **kw), differential_wheel_speeds(actions * VMAX, **kw), atol=1e-9
    )
    pos, vel, _, active = _scene(rng, 12)
    out, batch = filter_actions(
        actions[:12], headings[:12], pos, vel, radius=R, max_speed=VMAX, active=active
    )
    assert np.array_equal(out[~batch.changed], actions[:12][~batch.changed])
    np.testing.assert_allclose(
        command_velocity(out, headings[:12], VMAX)[batch.changed], batch.velocities[batch.changed], atol=1e-12
    )


# --------------------------------------------------------------------------- properties


@st.composite
def feasible_problem(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random lines that all keep a known velocity v0 (|v0| < v_max) strictly inside, and a command."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    k = draw(st.integers(1, 12))
    v0 = rng.uniform(-0.6, 0.6, 2)
    angle = rng.uniform(-np.pi, np.pi, k)
    dirs = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    slack = rng.uniform(1e-6, 0.5, k)  # distance of v0 inside each line
    points = v0 + slack[:, None] * np.stack([dirs[:, 1], -dirs[:, 0]], axis=1)  # right of v0
    points += rng.uniform(-2, 2, (k, 1)) * dirs  # anywhere along the line
    return points, dirs, v0, rng.uniform(-1.5, 1.5, 2)


@settings(max_examples=300, deadline=None)
@given(problem=feasible_problem())
def test_feasible_problems_satisfy_every_half_plane_and_are_closest(problem) -> None:  # noqa: ANN001
    points, dirs, v0, cmd = problem
    out = solve(points[None], dirs[None], np.ones((1, len(points)), bool), 0, cmd[None], VMAX)
    v = out.velocities[0]
    assert out.feasible[0]
    assert line_violation(points, dirs, v[None]).max() <= 1e-9
    assert np.hypot(*v) <= VMAX
    # no feasible point is closer to the command: v0 and the feasible points of a grid
    g = grid(0.02)
    g = np.concatenate([g[line_violation(points, dirs, g).max(axis=1) <= 0.0], v0[None]])
    assert np.linalg.norm(v - cmd) <= np.min(np.linalg.norm(g - cmd, axis=1)) + 1e-9


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 24))
def test_filter_output_keeps_its_half_planes_and_never_exceeds_v_max(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    pos, vel, cmd, active = _scene(rng, n + 1)
    contours = static_contours(OBSTACLES, R)
    nb = Neighbours(pos[1:], vel[1:], rng.uniform(0.1, 0.3, n), reciprocal=active[1:])
    kw: dict[str, Any] = dict(radius=R, max_speed=VMAX, neighbours=nb, contours=contours, config=CFG)
    out = safe_velocity(pos[0], vel[0], 3.0 * cmd[0], **kw)
    assert np.hypot(*out.velocity) <= VMAX
    points, dirs, n_hard = half_planes(pos[0], vel[0], **kw)
    worst = line_violation(points, dirs, out.velocity[None]).max(initial=0.0)
    if out.feasible:
        assert worst <= 1e-9
        g = grid(0.02)
        g = g[line_violation(points, dirs, g).max(axis=1, initial=0.0) <= 0.0]
        assert (
            np.linalg.norm(out.velocity - 3.0 * cmd[0])
            <= np.linalg.norm(g - 3.0 * cmd[0], axis=1).min(initial=np.inf) + 1e-9
        )
    else:
        assert worst == pytest.approx(out.violation, abs=1e-12) and worst > 0.0


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "field, value",
    [
        ("neighbours.positions", Neighbours([[1.0, np.nan]], [[0.0, 0.0]], R)),
        ("neighbours.velocities", Neighbours([[1.0, 0.0]], [[np.inf, 0.0]], R)),
        ("neighbours.radii", Neighbours([[1.0, 0.0]], [[0.0, 0.0]], [np.nan])),
    ],
)
def test_non_finite_neighbour_data_is_a_clear_error(field: str, value: Neighbours) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.") + " must be finite"):
        safe_velocity(
            [0.0, 0.0], [0.0, 0.0], [0.5, 0.0], radius=R, max_speed=VMAX, neighbours=value, heading=0.0
        )


@pytest.mark.parametrize("field", ["position", "velocity", "command"])
def test_non_finite_own_state_is_a_clear_error(field: str) -> None:
    args: dict[str, Any] = {"position": [0.0, 0.0], "velocity": [0.0, 0.0], "command": [0.5, 0.0]}
    args[field] = [0.0, -np.inf]
    with pytest.raises(ValueError, match=f"^{field} must be finite"):
        safe_velocity(**args, radius=R, max_speed=VMAX, heading=0.0)
    with pytest.raises(ValueError, match="max_speed must be finite"):
        safe_velocity([0.0, 0.0], [0.0, 0.0], [0.5, 0.0], radius=R, max_speed=np.nan, heading=0.0)
    with pytest.raises(ValueError, match="^heading must be finite"):
        safe_velocity([0.0, 0.0], [0.0, 0.0], [0.5, 0.0], radius=R, max_speed=VMAX, heading=np.inf)
    with pytest.raises(ValueError, match="^heading is needed: the safety filter's 'lag' dynamics"):
        safe_velocity([0.0, 0.0], [0.0, 0.0], [0.5, 0.0], radius=R, max_speed=VMAX)


def test_bad_shapes_and_settings_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="^heading must be finite"):
        filter_action([0.5, 0.0], np.nan, [0, 0], [0, 0], radius=R, max_speed=VMAX)
    with pytest.raises(ValueError, match="^actions must be finite"):
        filter_actions([[np.nan, 0.0]], [0.0], [[0, 0]], [[0, 0]], radius=R, max_speed=VMAX)
    with pytest.raises(ValueError, match="neighbours.velocities must have shape"):
        safe_velocity(
            [0, 0],
            [0, 0],
            [1, 0],
            radius=R,
            max_speed=VMAX,
            neighbours=Neighbours([[1, 0]], [[0, 0], [0, 0]], R),
            heading=0.0,
        )
    with pytest.raises(ValueError, match="commands must be finite"):
        safe_velocities(
            np.zeros((2, 2)), np.zeros((2, 2)), np.array([[0, 0], [np.nan, 0]]), radius=R, max_speed=VMAX
        )
    with pytest.raises(ValueError, match="radius must be > 0"):
        safe_velocity([0, 0], [0, 0], [1, 0], radius=0.0, max_speed=VMAX, heading=0.0)
    with pytest.raises(ValueError, match="horizon must be finite and > 0"):
        SafetyConfig(horizon=0.0)
    with pytest.raises(ValueError, match="margin must be finite and >= 0"):
        SafetyConfig(margin=-0.01)
    with pytest.raises(ValueError, match="dynamics must be one of lag, holonomic, got 'ackermann'"):
        SafetyConfig(dynamics="ackermann")
    with pytest.raises(ValueError, match="turn_lag must be finite and >= 0"):
        SafetyConfig(turn_lag=-1.0)


def test_more_than_o_max_neighbours_keeps_the_nearest() -> None:
    rng = np.random.default_rng(5)
    far = rng.uniform(-6, 6, (30, 2))
    far = far[np.hypot(far[:, 0], far[:, 1]) > 1.0][:20]
    near = np.array([[0.5, 0.1]] + [[0.0, 0.0]] * 0)
    positions = np.concatenate([far[:10], near, far[10:]])
    velocities = rng.uniform(-0.5, 0.5, (len(positions), 2))
    kw: dict[str, Any] = dict(radius=R, max_speed=VMAX, config=CFG, max_neighbours=16)
    every = safe_velocity([0, 0], [0.5, 0], [1.0, 0.0], neighbours=Neighbours(positions, velocities, R), **kw)
    keep = np.argsort(np.hypot(positions[:, 0], positions[:, 1]), kind="stable")[:16]
    nearest = safe_velocity(
        [0, 0], [0.5, 0], [1.0, 0.0], neighbours=Neighbours(positions[keep], velocities[keep], R), **kw
    )
    assert every.velocity.tobytes() == nearest.velocity.tobytes() and every.changed
    assert len(half_planes([0, 0], [0.5, 0], neighbours=Neighbours(positions, velocities, R), **kw)[0]) <= 16


def test_coincident_neighbour_gives_a_finite_command() -> None:
    nb = Neighbours([[0.0, 0.0]], [[0.0, 0.0]], R)
    out = safe_velocity(
        [0.0, 0.0], [0.0, 0.0], [0.5, 0.2], radius=R, max_speed=VMAX, neighbours=nb, config=CFG
    )
    assert np.all(np.isfinite(out.velocity)) and np.hypot(*out.velocity) <= VMAX


def _contour_samples(straight: np.ndarray, arcs: np.ndarray, k: int = 2000) -> np.ndarray:
    """Points along one entity's contour pieces, (m, 2): at most 3 mm apart on these obstacles."""
    s = np.linspace(0.0, 1.0, k)[:, None]
    out = [p[2:4] + s * (p[4:6] - p[2:4]) for p in straight]
    for a in arcs:
        c, rho = a[0:2], a[2]
        ang = [np.arctan2(*(q - c)[::-1]) for q in (a[3:5], a[7:9], a[5:7])]
        span = (ang[2] - ang[0]) % (2 * np.pi)
        if (ang[1] - ang[0]) % (2 * np.pi) > span:  # the midpoint is on the other way round
            span -= 2 * np.pi
        phi = ang[0] + np.linspace(0.0, span, k)
        out.append(c + rho * np.stack([np.cos(phi), np.sin(phi)], axis=1))
    return np.concatenate(out)


def test_obstacle_clearance_matches_the_sampled_contour() -> None:
    from rvop_dist.safety.halfplanes import contour_clearance

    contours = static_contours(OBSTACLES, R)
    points = np.random.default_rng(11).uniform(-3.5, 3.5, (300, 2))
    normal, clearance = contour_clearance(points, contours)
    for e in range(contours.num_entities):
        samples = _contour_samples(*contours.pieces_of(e))
        centre = samples.mean(axis=0)
        ring = samples[np.argsort(np.arctan2(*(samples - centre).T[::-1]))]  # convex: angular order
        edge, to_x = np.roll(ring, -1, axis=0) - ring, points[:, None] - ring
        inside = np.all(edge[:, 0] * to_x[..., 1] - edge[:, 1] * to_x[..., 0] >= 0.0, axis=1)
        gap = np.linalg.norm(points[:, None] - samples, axis=2)
        np.testing.assert_allclose(np.abs(clearance[:, e]), gap.min(axis=1), atol=2e-3)
        assert np.array_equal(clearance[:, e] < 0.0, inside)
        # the normal points from the robot at the nearest contour point (away from it when inside)
        nearest = samples[gap.argmin(axis=1)] - points
        towards = np.where(inside[:, None], -nearest, nearest)
        ok = gap.min(axis=1) > 0.05
        cosine = np.sum(towards[ok] * normal[ok, e], axis=1) / np.linalg.norm(towards[ok], axis=1)
        assert np.all(cosine > 0.99)


def test_closed_loop_circle_swap_keeps_every_pair_apart() -> None:
    # holonomic robots that track the filtered velocity exactly (ORCA's assumption), antipodal swap
    n, dt = 8, 0.1
    angle = 2 * np.pi * np.arange(n) / n
    pos = 2.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    goals, vel = -pos, np.zeros((n, 2))
    closest = np.inf
    for _ in range(150):
        to_goal = goals - pos
        dist = np.linalg.norm(to_goal, axis=1, keepdims=True)
        cmd = to_goal / np.maximum(dist, 1e-9) * np.minimum(dist / dt, VMAX)  # stop at the goal
        vel = safe_velocities(pos, vel, cmd, radius=R, max_speed=VMAX, config=CFG).velocities
        pos = pos + dt * vel
        gaps = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(n) * 1e9
        closest = min(closest, float(gaps.min()))
    assert closest >= 2 * R  # no contact at any step (the margin absorbs the discrete steps)
    assert np.all(np.isfinite(pos))


def test_a_map_without_obstacles_gives_no_obstacle_lines():
    """Contours of an empty map (an open circle scene) are valid input: the same as none."""
    empty = static_contours(Obstacles(), 0.2)
    pos, vel = np.zeros((2, 2)), np.zeros((2, 2))
    pos[1] = [0.5, 0.0]
    cmds = np.array([[1.0, 0.0], [-1.0, 0.0]])
    heads = np.array([0.0, np.pi])
    with_empty = safe_velocities(pos, vel, cmds, radius=0.2, max_speed=1.0, contours=empty, headings=heads)
    without = safe_velocities(pos, vel, cmds, radius=0.2, max_speed=1.0, headings=heads)
    np.testing.assert_array_equal(with_empty.velocities, without.velocities)
    assert with_empty.changed.all()
