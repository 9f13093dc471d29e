"""Benchmark the full env step against raw MuJoCo physics for the same physics steps.

For scenes 2-2, 2-0, 6-0 and 6-2 (4-30 robots), measured side by side in one run, interleaved:

  (a) raw physics: ``mj_step`` for the same number of physics steps per control step
      (same model, same robots driving), no control, observation or reward;
  (b) the full ``MultiRobotEnv.step``: control + physics + contacts + RVOp observation + reward;
  b/a: robot-steps/s of (b) over (a). Target: >= 0.85 (observation and reward cost <= 15 % of physics).

Also the split of (b)'s time per part (median ms per control step). Alternative physics settings
(c) are measured by ``tools/bench_physics.py`` (speed-up and step-response error); run it with
``--physics`` here to append its table.

    .venv/bin/python tools/bench_env.py [--steps 60] [--repeats 5] [--json] [--physics]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvop_dist.config import EnvConfig  # noqa: E402
from rvop_dist.env import MultiRobotEnv  # noqa: E402

SCENES = ("2-2", "2-0", "6-0", "6-2")


def goal_actions(env: MultiRobotEnv) -> np.ndarray:
    """Body-frame unit commands toward the goals: realistic contacts and observation load."""
    to_goal = env.goals - env.sim.positions
    heading = env.sim.headings
    c, s = np.cos(heading), np.sin(heading)
    body = np.stack([c * to_goal[:, 0] + s * to_goal[:, 1], -s * to_goal[:, 0] + c * to_goal[:, 1]], axis=1)
    return body / np.maximum(np.linalg.norm(body, axis=1, keepdims=True), 1e-9)


def time_env(env: MultiRobotEnv, steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        env.step(goal_actions(env))
    return time.perf_counter() - start


def time_physics(env: MultiRobotEnv, steps: int) -> float:
    """mj_step only, with the robots driving (servo targets of the go-to-goal command held)."""
    from rvop_dist.sim.control import wheel_targets

    model, data, k = env.sim.model, env.sim.data, env.sim.physics_steps_per_control
    commands = goal_actions(env) * env.cfg.robot.max_speed
    data.ctrl[env.sim.ctrl_index] = wheel_targets(commands, robot=env.cfg.robot, control=env.cfg.control)
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=k)
    return time.perf_counter() - start


def time_parts(env: MultiRobotEnv, steps: int) -> dict[str, float]:
    """Median ms per control step of observation geometry, observation vector and reward."""
    from rvop_dist.reward import compute_reward

    geo, vec, rew = [], [], []
    for _ in range(steps):
        env.step(goal_actions(env))
        t0 = time.perf_counter()
        rvop = env.observe_geometry()
        t1 = time.perf_counter()
        env.observation()
        t2 = time.perf_counter()
        compute_reward(
            env.cfg.reward,
            distance=rvop.distance,
            nearest=rvop.rvop[..., 6:8],
            is_robot=rvop.is_robot,
            positions=env.sim.positions,
            velocities=env.sim.velocities,
            goals=env.goals,
            was_done=env.reached,
            just_reached=np.zeros_like(env.reached),
            robot_radius=env.cfg.robot.radius,
            max_speed=1.0,
            sensing_range=env.cfg.obs.sensing_range,
        )
        t3 = time.perf_counter()
        geo.append(t1 - t0)
        vec.append(t2 - t1)
        rew.append(t3 - t2)
    return {k: 1e3 * statistics.median(v) for k, v in (("rvop_ms", geo), ("obs_ms", vec), ("reward_ms", rew))}


def bench(steps: int, repeats: int) -> dict:
    report = {}
    for scene in SCENES:
        env = MultiRobotEnv(EnvConfig(scene=scene))
        full, phys = [], []
        for r in range(repeats):
            # Interleaved and from the same state distribution: reset, then time a window.
            env.reset(seed=r)
            env.step(goal_actions(env))  # warm
            phys_state = (env.sim.data.qpos.copy(), env.sim.data.qvel.copy())
            full.append(time_env(env, steps))
            env.reset(seed=r)
            env.sim.data.qpos[:], env.sim.data.qvel[:] = phys_state
            phys.append(time_physics(env, steps))
        env.reset(seed=0)
        n = env.num_robots
        t_full, t_phys = statistics.median(full), statistics.median(phys)
        report[scene] = {
            "robots": n,
            "physics_steps_per_control": env.sim.physics_steps_per_control,
            "physics_robot_steps_per_s": n * steps / t_phys,
            "env_robot_steps_per_s": n * steps / t_full,
            "ratio_env_over_physics": t_phys / t_full,
            "physics_ms_per_step": 1e3 * t_phys / steps,
            "env_ms_per_step": 1e3 * t_full / steps,
            **time_parts(env, steps),
        }
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=60, help="control steps per timed window")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--physics", action="store_true", help="also run tools/bench_physics.py")
    args = parser.parse_args(argv)
    report = bench(args.steps, args.repeats)
    if args.json:
        print(json.dumps(report))
        return
    print(f"25 Hz control, median of {args.repeats} windows of {args.steps} control steps")
    print(
        "| scene | robots | physics robot-steps/s (a) | env robot-steps/s (b) | b/a "
        "| physics ms | env ms | rvop ms | obs ms | reward ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, r in report.items():
        print(
            f"| {scene} | {r['robots']} | {r['physics_robot_steps_per_s']:.0f} "
            f"| {r['env_robot_steps_per_s']:.0f} | {r['ratio_env_over_physics']:.2f} "
            f"| {r['physics_ms_per_step']:.2f} | {r['env_ms_per_step']:.2f} "
            f"| {r['rvop_ms']:.2f} | {r['obs_ms']:.2f} | {r['reward_ms']:.2f} |"
        )
    if args.physics:
        import bench_physics

        bench_physics.main([])


if __name__ == "__main__":
    main()
