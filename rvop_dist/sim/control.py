"""Body-frame velocity command -> wheel servo targets (docs/method.md "Control"). Pure numpy, no MuJoCo.

For each robot, with command a = (a_x, a_y) in its body frame (x forward), m/s:

0. clip the norm of a to v_max;
1.-2. linear part v_l = a_x (the projection of the world command on the heading) and heading
   error e = atan2(a_y, a_x) ∈ (−π, π]; commanded turn rate ω_c = e / τ.
   (Rotating a into the world frame and projecting back on the heading, as the original's steps 1-2
   do, gives exactly these body-frame quantities, so the heading is not needed.)
3. wheel half-difference Ω = clip(f(ω_c), −W, W) with W = v_max / R_w, and the common part
   S = clip(v_l / R_w, −(W − |Ω|), W − |Ω|): turning has priority under the wheel limit;
4. servo targets = G · [S − Ω, S + Ω] (left, right); G = (kv + damping)/kv cancels the
   servo's steady-state loss, so the wheels settle near S ∓ Ω rad/s.

Wheel formulas f (``ControlConfig.wheel_formula``):

* ``"thesis"`` (default): Ω = ω_c · L / (2 R_w), the differential-drive inverse kinematics of
  the thesis (eqs. 4-4/4-5, w = (2v ± ωL)/(2R)): the body turns at ω_c if the wheels do not slip.
* ``"original_code"``: Ω = ω_c / (2 L R_w), what the original ctrlConverter.cpp computed and the published
  policy was trained with. It is 1/L² ≈ 12.8 times larger than the thesis value, so any heading
  error above τ·W·2·L·R_w ≈ 0.28 rad saturates Ω at W and the robot spins in place (S = 0),
  while small errors already turn hard.

With either formula a backwards command (a_x < 0) turns the robot toward it (|e| > π/2 gives a
large Ω) rather than reversing, because the turn has priority over the (negative) linear part.
Positive Ω turns the robot counter-clockwise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # only numpy at run time: rvop_dist/deploy runs this on robots without the config stack
    from rvop_dist.config import ControlConfig, RobotConfig

FloatArray = npt.NDArray[np.float64]


def clip_norm(commands: FloatArray, max_norm: float) -> FloatArray:
    """Scale rows of ``commands`` (N, 2) whose Euclidean norm exceeds ``max_norm`` down to it."""
    norm = np.linalg.norm(commands, axis=1, keepdims=True)
    scale = np.minimum(1.0, max_norm / np.maximum(norm, 1e-12))
    return commands * scale


def wheel_speeds(commands: FloatArray, *, robot: RobotConfig, control: ControlConfig) -> FloatArray:
    """Desired wheel speeds [left, right] (N, 2) in rad/s for body-frame commands (N, 2) in m/s.

    Steps 0-3 of the module docstring: left = S − Ω, right = S + Ω, each within ±W.
    """
    return differential_wheel_speeds(
        commands,
        max_speed=robot.max_speed,
        wheel_radius=robot.wheel_radius,
        wheel_separation=robot.wheel_separation,
        heading_tau=control.heading_tau,
        wheel_formula=control.wheel_formula,
    )


def differential_wheel_speeds(
    commands: FloatArray,
    *,
    max_speed: float,
    wheel_radius: float,
    wheel_separation: float,
    heading_tau: float,
    wheel_formula: str = "thesis",
) -> FloatArray:
    """``wheel_speeds`` from plain numbers (m, m/s, s), for callers without config objects
    (the on-robot runtime in ``rvop_dist/deploy``). W = max_speed / wheel_radius."""
    a = clip_norm(np.asarray(commands, dtype=np.float64).reshape(-1, 2), max_speed)
    heading_error = np.arctan2(a[:, 1], a[:, 0])  # atan2(0, 0) = 0: a zero command gives no turn
    turn_rate = heading_error / heading_tau
    if wheel_formula == "thesis":
        half_diff = turn_rate * wheel_separation / (2 * wheel_radius)
    elif wheel_formula == "original_code":
        half_diff = turn_rate / (2 * wheel_separation * wheel_radius)
    else:
        raise ValueError(f"unknown wheel_formula {wheel_formula!r}")
    limit = max_speed / wheel_radius
    half_diff = np.clip(half_diff, -limit, limit)
    headroom = limit - np.abs(half_diff)
    common = np.clip(a[:, 0] / wheel_radius, -headroom, headroom)
    return np.stack([common - half_diff, common + half_diff], axis=1)


def wheel_targets(commands: FloatArray, *, robot: RobotConfig, control: ControlConfig) -> FloatArray:
    """Velocity-servo targets [left, right] (N, 2): ``servo_gain`` × ``wheel_speeds`` (step 4)."""
    return robot.servo_gain * wheel_speeds(commands, robot=robot, control=control)
