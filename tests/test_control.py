"""Command -> wheel targets (rvop_dist/sim/control.py), hand-derived with the default robot.

Defaults: L = 0.28 m, R_w = 0.04 m, W = 25 rad/s, G = 7, tau = 0.5 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvop_dist.config import ControlConfig, RobotConfig
from rvop_dist.sim.control import clip_norm, wheel_speeds, wheel_targets

ROBOT = RobotConfig()
THESIS = ControlConfig(wheel_formula="thesis")
ORIGINAL = ControlConfig(wheel_formula="original_code")


def speeds(command, control):
    return wheel_speeds(np.array([command], float), robot=ROBOT, control=control)[0]


@pytest.mark.parametrize("control", [THESIS, ORIGINAL])
def test_straight_ahead_full_speed_gives_equal_wheels_at_the_limit(control):
    targets = wheel_targets(np.array([[1.0, 0.0], [0.5, 0.0]]), robot=ROBOT, control=control)
    np.testing.assert_allclose(targets, [[175.0, 175.0], [87.5, 87.5]])


@pytest.mark.parametrize("control", [THESIS, ORIGINAL])
def test_zero_command_gives_zero_targets(control):
    np.testing.assert_array_equal(speeds([0.0, 0.0], control), [0.0, 0.0])


def test_pure_left_turn_thesis_formula():
    # e = pi/2, omega_c = pi, Omega = pi * 0.28 / 0.08 = 3.5 pi; S = 0.
    left, right = speeds([0.0, 0.5], THESIS)
    assert right == pytest.approx(3.5 * math.pi)
    assert left == pytest.approx(-3.5 * math.pi)


def test_pure_right_turn_original_formula_saturates():
    # Omega = -pi / (2 * 0.28 * 0.04) = -140 -> clipped to -25; S = 0.
    np.testing.assert_allclose(speeds([0.0, -0.5], ORIGINAL), [25.0, -25.0])


def test_small_heading_error_under_the_wheel_limit_thesis():
    # a = (1, 0.1) is clipped to norm 1; e = atan(0.1), Omega = 3.5 e / 0.5; S limited to 25 - Omega.
    e = math.atan(0.1)
    omega = 7.0 * e
    left, right = speeds([1.0, 0.1], THESIS)
    assert right == pytest.approx(25.0)
    assert left == pytest.approx(25.0 - 2 * omega)


def test_small_heading_error_original_formula_matches_spec_example():
    # docs/reference.md#command-to-wheels: a = (1, 0.1) gives wheels 7.2 / 25 rad/s with the original formula.
    omega = (math.atan(0.1) / 0.5) / (2 * 0.28 * 0.04)
    left, right = speeds([1.0, 0.1], ORIGINAL)
    assert right == pytest.approx(25.0)
    assert left == pytest.approx(25.0 - 2 * omega)
    assert left == pytest.approx(7.2, abs=0.01)


def test_original_formula_spins_in_place_above_16_degrees():
    angle = 0.29  # rad, just above tau * W * 2 L R_w = 0.28
    left, right = speeds([math.cos(angle), math.sin(angle)], ORIGINAL)
    assert (left, right) == pytest.approx((-25.0, 25.0))


@pytest.mark.parametrize("control", [THESIS, ORIGINAL])
@pytest.mark.parametrize("lateral", [1e-3, -1e-3, 0.3, -0.3])
def test_backwards_command_turns_rather_than_reverses(control, lateral):
    left, right = speeds([-1.0, lateral], control)
    turn, common = (right - left) / 2, (right + left) / 2
    assert abs(turn) > 2 * abs(common)
    assert np.sign(turn) == np.sign(lateral)  # toward the side the command points to


def test_clip_norm_only_shrinks_long_commands():
    out = clip_norm(np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]]), 1.0)
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.3, 0.4], [0.0, 0.0]])


def test_unknown_formula_raises():
    bad = ControlConfig(wheel_formula="nope")  # type: ignore[arg-type]  # Literal is not checked here
    with pytest.raises(ValueError, match="wheel_formula"):
        wheel_speeds(np.zeros((1, 2)), robot=ROBOT, control=bad)


commands = st.tuples(
    st.floats(-3, 3, allow_nan=False, allow_subnormal=False),
    st.floats(-3, 3, allow_nan=False, allow_subnormal=False),
)


@settings(max_examples=50, deadline=None)
@given(command=commands, formula=st.sampled_from(["thesis", "original_code"]))
def test_wheels_stay_within_limit_and_mirror_swaps_sides(command, formula):
    control = ControlConfig(wheel_formula=formula)
    x, y = command
    left, right = speeds([x, y], control)
    assert abs(left) <= 25.0 + 1e-9 and abs(right) <= 25.0 + 1e-9
    if y != 0.0:  # mirrored command (y -> -y) mirrors the motion: wheels swap
        m_left, m_right = speeds([x, -y], control)
        assert m_left == pytest.approx(right, abs=1e-9) and m_right == pytest.approx(left, abs=1e-9)
        if abs(y) > 1e-6:  # below that the turn is lost in rounding next to 25 rad/s
            assert np.sign(right - left) == np.sign(y)  # turn toward the commanded side


@settings(max_examples=50, deadline=None)
@given(command=commands, scale=st.floats(1.0, 10.0))
def test_commands_beyond_vmax_act_like_their_clipped_version(command, scale):
    a = np.array([command], float)
    norm = np.linalg.norm(a)
    if norm < 1e-6:
        return
    unit = a / norm  # exactly v_max = 1
    np.testing.assert_allclose(
        wheel_speeds(unit * scale, robot=ROBOT, control=THESIS),
        wheel_speeds(unit, robot=ROBOT, control=THESIS),
        atol=1e-9,
    )
