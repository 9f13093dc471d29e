"""The compiled scene filter (``rvop_dist.safety.fast``) against the numpy path it replaces: the same
velocities to rounding and the same flags, on recorded scenes and on random crowds with obstacles
(overlaps, parked robots, infeasible steps, a sensing range, few neighbour slots)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rvop_dist.safety.fast as fast
from rvop_dist.config import EnvConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.layout import Obstacles
from rvop_dist.obs.contours import static_contours
from rvop_dist.safety import SafetyConfig, command_velocity, filter_actions, safe_velocities
from rvop_dist.safety.commands import velocity_to_action

R, VMAX = 0.2, 1.0
TOL = 1e-9  # m/s: the two paths add the same terms in the same order; rounding differs by ~1e-15


def both(pos, vel, cmd, **kw: Any):  # noqa: ANN001, ANN201
    return (
        safe_velocities(pos, vel, cmd, kernel="numpy", **kw),
        safe_velocities(pos, vel, cmd, kernel="numba", **kw),
    )


def assert_same(a, b, cmd) -> None:  # noqa: ANN001
    """Velocities to TOL; a decision may flip only at its edge (as in test_safety_regression: numpy
    picks SIMD kernels by CPU, so a command on a line's edge can fall either side): ``changed``
    where the command moved by at most TOL, ``feasible`` where both violate by at most TOL. A row
    whose feasibility flipped is left out of the velocity check (braking differs from the LP)."""
    moved = np.abs(a.velocities - cmd).max(axis=1)
    flip_changed = a.changed != b.changed
    flip_feasible = a.feasible != b.feasible
    assert not (flip_changed & (moved > TOL)).any()
    assert not (flip_feasible & ((a.violation > TOL) | (b.violation > TOL))).any()
    same = ~flip_feasible
    np.testing.assert_allclose(b.velocities[same], a.velocities[same], rtol=0.0, atol=TOL)
    np.testing.assert_allclose(b.violation[same], a.violation[same], rtol=0.0, atol=TOL)


@pytest.mark.parametrize("scene", ["6-2", "2-4"])
def test_recorded_scene_steps_give_the_numpy_velocities(scene: str) -> None:
    """A filtered goal-seeking episode of a table scene (35 polygons on 6-2, a corridor on 2-4)."""
    env = MultiRobotEnv(EnvConfig(scene=scene))
    env.reset(0)
    rng = np.random.default_rng(0)
    cfg = SafetyConfig()
    acted = 0
    for _ in range(60):
        sim, active = env.sim, ~env.reached
        actions = rng.uniform(-1.0, 1.0, (env.num_robots, 2))
        actions[:, 0] = np.abs(actions[:, 0])
        kw: dict[str, Any] = dict(
            radius=env.cfg.robot.radius,
            max_speed=env.cfg.robot.max_speed,
            active=active,
            contours=env.contours,
            config=cfg,
            max_neighbours=env.cfg.obs.max_entities,
            sensing_range=env.cfg.obs.sensing_range,
        )
        heads = sim.headings.copy()
        ours, out = filter_actions(actions, heads, sim.positions, sim.velocities, **kw)
        theirs, _ = filter_actions(actions, heads, sim.positions, sim.velocities, kernel="numpy", **kw)
        np.testing.assert_allclose(ours, theirs, rtol=0.0, atol=TOL)  # the actions executed
        cmd = command_velocity(actions, heads, kw["max_speed"])
        a, b = both(sim.positions, sim.velocities, cmd, headings=heads, **kw)
        assert_same(a, b, cmd)
        np.testing.assert_allclose(out.velocities, b.velocities, rtol=0.0, atol=TOL)  # auto = numba
        acted += int(a.changed.sum())
        env.step(np.where(active[:, None], ours, 0.0))
    assert acted > 0


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 40), max_speed=st.sampled_from([0.3, 1.0, 1.2]))
def test_the_compiled_conversions_are_the_numpy_ones(seed: int, n: int, max_speed: float) -> None:
    """Action -> command velocity (clip, norm limit, rotation, the ulp pull-in) and back."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.6, 1.6, (n, 2))
    actions[rng.random(n) < 0.2] = [1.0, 1.0]  # on the corner: the norm limit and the pull-in bind
    heads = rng.uniform(-4.0, 4.0, n)
    v = fast.command_velocities(actions, heads, max_speed)
    np.testing.assert_allclose(v, command_velocity(actions, heads, max_speed), rtol=0.0, atol=1e-12)
    assert (np.hypot(v[:, 0], v[:, 1]) <= max_speed).all()
    changed = rng.random(n) < 0.5
    back = actions.copy()
    fast.actions_of(back, v, heads, changed, max_speed)
    np.testing.assert_array_equal(back[~changed], actions[~changed])
    expected = velocity_to_action(v[changed], heads[changed], max_speed)
    np.testing.assert_allclose(back[changed], expected, rtol=0.0, atol=1e-12)


OBSTACLES = Obstacles(
    circles=np.array([[0.0, 0.0, 0.3], [1.0, -1.5, 0.2]]),
    polygons=(
        np.array([[1.5, 1.5], [2.2, 1.6], [1.8, 2.2]]),
        np.array([[-2.0, -2.0], [-1.0, -2.0], [-1.0, -1.2], [-2.0, -1.2]]),
    ),
    walls=np.array([[-3.0, 3.0, 3.0, 3.0], [-3.0, -3.0, -3.0, 3.0]]),
)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 24),
    half_width=st.sampled_from([0.8, 1.5, 3.0]),  # 0.8: a packed crowd, overlaps and infeasible steps
    max_neighbours=st.sampled_from([0, 1, 4, 16]),
    sensing_range=st.sampled_from([np.inf, 1.5]),
    obstacles=st.booleans(),
    margin=st.sampled_from([0.0, 0.03, 0.1]),
    obstacle_margin=st.sampled_from([None, 0.08]),
    lags=st.sampled_from([(0.12, 0.6), (0.0, 0.0), (0.3, 0.0)]),
    keep_forward=st.booleans(),
)
def test_random_crowds_give_the_numpy_velocities(
    seed: int,
    n: int,
    half_width: float,
    max_neighbours: int,
    sensing_range: float,
    obstacles: bool,
    margin: float,
    obstacle_margin: float | None,
    lags: tuple[float, float],
    keep_forward: bool,
) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-half_width, half_width, (n, 2))
    if n > 1 and rng.random() < 0.3:
        pos[1] = pos[0]  # a coincident pair: no direction between them
    vel = rng.uniform(-1.0, 1.0, (n, 2))
    cmd = rng.uniform(-1.5, 1.5, (n, 2))
    config = SafetyConfig(
        margin=margin,
        horizon=float(rng.choice([0.5, 1.0, 2.0])),
        obstacle_margin=obstacle_margin,
        forward_lag=lags[0],
        turn_lag=lags[1],
        keep_forward=keep_forward,
    )
    a, b = both(
        pos,
        vel,
        cmd,
        radius=R,
        max_speed=VMAX,
        active=rng.random(n) < 0.8,
        contours=static_contours(OBSTACLES, R) if obstacles else None,
        config=config,
        max_neighbours=max_neighbours,
        sensing_range=sensing_range,
        headings=rng.uniform(-np.pi, np.pi, n),
    )
    assert_same(a, b, cmd)


def test_the_kernel_is_chosen_by_name_and_numba_is_optional(monkeypatch: pytest.MonkeyPatch) -> None:
    pos, vel, cmd = np.array([[0.0, 0.0], [0.5, 0.0]]), np.zeros((2, 2)), np.array([[1.0, 0.0], [-1.0, 0.0]])
    kw: dict[str, Any] = dict(radius=R, max_speed=VMAX, headings=np.array([0.0, np.pi]))
    with pytest.raises(ValueError, match="kernel must be one of auto, numba, numpy, got 'c'"):
        safe_velocities(pos, vel, cmd, kernel="c", **kw)
    monkeypatch.setattr(fast, "KERNEL", None)  # as where the fast extra is not installed
    with pytest.raises(ValueError, match=r"needs numba: pip install 'rvop-dist\[fast\]'"):
        safe_velocities(pos, vel, cmd, kernel="numba", **kw)
    auto = safe_velocities(pos, vel, cmd, **kw)  # falls back to numpy
    numpy = safe_velocities(pos, vel, cmd, kernel="numpy", **kw)
    np.testing.assert_array_equal(auto.velocities, numpy.velocities)
    assert auto.changed.all()
