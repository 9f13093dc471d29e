"""Wheel step test of the robot dynamics (thesis Fig. 5-5; docs/research/physics.md).

One robot at rest; both wheel servos get a constant target from t = 0. ``wheel_step`` returns
the body's linear speed (forward step) or yaw rate (spin step) at every physics step and the
overshoot peak, its time and the 2 % settle time. With the default settings a forward step to
25 rad/s peaks at ≈1.19-1.20 m/s at ≈0.42-0.45 s and settles to 1.00 m/s by ≈1 s; a spin at
±25 rad/s settles near 5.3 rad/s (the wheels slip).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from rvop_dist.config import PhysicsConfig, RobotConfig
from rvop_dist.layout import Obstacles
from rvop_dist.sim.model import build_model

FloatArray = npt.NDArray[np.float64]
SETTLE_BAND = 0.02  # relative band around the final value
FINAL_WINDOW_S = 0.5  # the final value is the mean over the last this many seconds


@dataclass(frozen=True)
class StepResponse:
    """times (T,) s; values (T,) m/s (linear speed) or rad/s (yaw rate); summary numbers."""

    times: FloatArray
    values: FloatArray
    peak: float  # value of largest magnitude (signed)
    peak_time: float  # s
    final: float  # mean over the last FINAL_WINDOW_S
    settle_time: float  # s, first time after which values stay within ±2 % of final

    @property
    def overshoot(self) -> float:
        """Relative overshoot (peak − final)/final."""
        return (self.peak - self.final) / self.final


def wheel_step(
    wheel_speed_left: float = 25.0,
    wheel_speed_right: float = 25.0,
    *,
    robot: RobotConfig | None = None,
    physics: PhysicsConfig | None = None,
    duration: float = 3.0,
) -> StepResponse:
    """Command wheel speeds (rad/s; servo targets = speed × ``servo_gain``) from rest.

    Equal speeds: records the linear speed |v_xy|. Opposite speeds: records the yaw rate
    (positive counter-clockwise, i.e. for right > left).
    """
    robot = robot or RobotConfig()
    physics = physics or PhysicsConfig()
    scene = build_model(1, Obstacles(), robot=robot, physics=physics)
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    data.ctrl[scene.robots.ctrl[0]] = robot.servo_gain * np.array([wheel_speed_left, wheel_speed_right])
    adr = int(scene.robots.qvel_adr[0])
    spin = np.sign(wheel_speed_left) != np.sign(wheel_speed_right)
    steps = int(round(duration / physics.timestep))
    values = np.empty(steps)
    for k in range(steps):  # one robot, one value per step: a loop over time, not over robots
        mujoco.mj_step(model, data)
        values[k] = data.qvel[adr + 5] if spin else np.hypot(data.qvel[adr], data.qvel[adr + 1])
    times = physics.timestep * np.arange(1, steps + 1, dtype=np.float64)
    return summarize(times, values)


def summarize(times: FloatArray, values: FloatArray) -> StepResponse:
    """Peak, peak time, final value and 2 % settle time of a trace (values may be negative)."""
    window = times >= times[-1] - FINAL_WINDOW_S
    final = float(values[window].mean())
    peak_i = int(np.argmax(np.abs(values)))
    outside = np.abs(values - final) > SETTLE_BAND * abs(final)
    last_out = np.flatnonzero(outside)
    if len(last_out) == 0:
        settle = float(times[0])
    elif last_out[-1] + 1 < len(times):
        settle = float(times[last_out[-1] + 1])
    else:
        settle = float("inf")  # still outside the band at the end
    return StepResponse(
        times=times,
        values=values,
        peak=float(values[peak_i]),
        peak_time=float(times[peak_i]),
        final=final,
        settle_time=settle,
    )
