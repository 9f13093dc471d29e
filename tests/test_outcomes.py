"""The per-robot outcome definitions shared by training statistics and evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from rvop_dist.outcomes import outcome_rates, robot_outcomes


def test_flags_and_rates_of_four_robots():
    # robot 0 clean arrival, 1 arrived after a collision, 2 collided and never arrived, 3 timed out
    outcomes = robot_outcomes([True, True, False, False], [False, True, True, False])
    assert outcomes["success"].tolist() == [True, False, False, False]
    assert outcomes["timeout"].tolist() == [False, False, False, True]
    assert outcome_rates(outcomes) == pytest.approx(
        {"robot_success_rate": 0.25, "arrival_rate": 0.5, "robot_collision_rate": 0.5, "timeout_rate": 0.25}
    )


def test_every_robot_has_exactly_one_of_success_collision_timeout():
    rng = np.random.default_rng(0)
    outcomes = robot_outcomes(rng.random(100) < 0.5, rng.random(100) < 0.3)
    total = outcomes["success"].astype(int) + outcomes["collided"] + outcomes["timeout"]
    assert (total == 1).all()
