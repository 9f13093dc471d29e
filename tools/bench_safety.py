"""Benchmark the safety filter's cost per robot-step beside the observation's, in one run.

States come from a real episode of a scene (default 6-2: 30 robots, 35 small obstacles) stepped in
``MultiRobotEnv``: every robot is commanded towards its goal at v_max plus uniform noise of
``--noise`` v_max (random actions that still cross the crowded centre), and the env executes the
filtered commands, so the states are the ones a filtered evaluation sees. Then, on each recorded
control step, interleaved so that machine noise hits all alike:

* observation: ``compute_rvop`` + ``build_observation`` for all robots at O_max = 16 (what
  ``MultiRobotEnv`` builds per step), per robot-step = time / N;
* filter, scene form: ``filter_actions`` for all active robots (evaluation), time / active robots,
  with the compiled lines (``rvop_dist.safety.fast``, where numba is installed: what eval and
  training run) and with the numpy ones (``kernel="numpy"``); then the numpy call with
  ``safety.dynamics=holonomic`` (the lines of a robot that takes the velocity at once, the filter
  before the lag lines);
* filter, one robot: ``filter_action`` per active robot with the others as its neighbours (the
  deploy call), per call;
* observation, one robot: what ``RobotPolicy.observe`` computes for one robot (``compute_rvop``
  over it and the others, then ``assemble_observation``), per call, for ``--deploy-robots``
  robots per step.

Prints medians over the steps (microseconds per robot-step), the ratios to the observation, and
how often the filter acted.

Then the evaluation-time ratio filtered / raw on the same scene: ``--eval-episodes`` episodes of
the shipped policy (``--checkpoint``, default models/rvop-sac-cpu, under the evaluation protocol,
as ``rvop-dist eval``) run by the workers ``evaluate`` uses (``EpisodeWorker``, in this process),
raw, with the filter (compiled lines where numba is installed, then numpy lines) and with its
holonomic lines, interleaved episode by episode on the same
seeds (episode k of ``rvop-dist eval --seed 0``). It prints the compute seconds summed over the
episodes, their ratio, and the median over episodes of the per-control-step ratio (a filtered
episode may take another number of steps than the raw one: the first ratio counts that, the
second only the filter's cost).
``--eval-episodes 0`` skips it. Both figures are ratios of runs side by side, so a loaded machine
shifts them less than the absolute times.

    .venv/bin/python tools/bench_safety.py [--scene 6-2] [--steps 400] [--noise 0.5] [--seed 0]
        [--eval-episodes 4] [--checkpoint models/rvop-sac-cpu]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rvop_dist.safety.fast as fast  # noqa: E402
from rvop_dist.config import EnvConfig  # noqa: E402
from rvop_dist.env import MultiRobotEnv  # noqa: E402
from rvop_dist.obs.observation import assemble_observation, build_observation  # noqa: E402
from rvop_dist.obs.rvop import compute_rvop  # noqa: E402
from rvop_dist.safety import Neighbours, SafetyConfig, command_velocity, filter_action, filter_actions  # noqa: E402

KERNEL_NAME = "compiled (numba)" if fast.KERNEL is not None else "numpy (numba not installed)"


def record(
    scene: str, steps: int, noise: float, seed: int, config: SafetyConfig
) -> tuple[MultiRobotEnv, list]:
    """Step a filtered noisy goal-seeking episode; per step (positions, velocities, headings,
    yaw rates, actions, active)."""
    env = MultiRobotEnv(EnvConfig(scene=scene))
    env.reset(seed)
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(steps):
        sim = env.sim
        pos, vel, head = sim.positions.copy(), sim.velocities.copy(), sim.headings.copy()
        to_goal = env.goals - pos
        world = to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-9)
        c, s = np.cos(head), np.sin(head)
        body = np.stack([c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1]], axis=1)
        actions = np.clip(body + rng.uniform(-noise, noise, body.shape), -1.0, 1.0)
        active = ~env.reached
        states.append((pos, vel, head, sim.yaw_rates.copy(), actions, active))
        filtered, _ = filter_actions(actions, head, pos, vel, **filter_kwargs(env, config, active))
        if env.step(np.where(active[:, None], filtered, 0.0)).episode_over:
            break
    return env, states


def filter_kwargs(env: MultiRobotEnv, config: SafetyConfig, active: np.ndarray) -> dict:
    return dict(
        radius=env.cfg.robot.radius,
        max_speed=env.cfg.robot.max_speed,
        active=active,
        contours=env.contours,
        config=config,
        max_neighbours=env.cfg.obs.max_entities,
        sensing_range=env.cfg.obs.sensing_range,
    )


def observe_one(env: MultiRobotEnv, i: int, pos: np.ndarray, vel: np.ndarray, head: np.ndarray) -> None:
    """Robot i's observation as ``RobotPolicy.observe`` builds it (every listed robot observes)."""
    cfg = env.cfg
    order = np.concatenate([[i], np.flatnonzero(np.arange(len(pos)) != i)])
    rvop = compute_rvop(
        pos[order],
        vel[order],
        env.contours,
        robot_radius=cfg.robot.radius + cfg.obs.safety_margin,
        sensing_range=cfg.obs.sensing_range,
        apex=cfg.obs.apex,
    )
    headings = np.zeros(len(pos))
    headings[0] = head[i]
    assemble_observation(
        rvop,
        positions=pos[order],
        headings=headings,
        velocities=vel[order],
        yaw_rates=np.zeros(len(pos)),
        goals=env.goals[order],
        max_entities=cfg.obs.max_entities,
    )


def bench(scene: str, steps: int, noise: float, seed: int, config: SafetyConfig, deploy_robots: int) -> dict:
    env, states = record(scene, steps, noise, seed, config)
    cfg, n = env.cfg, env.num_robots
    obs_us: list[float] = []
    batch_us: list[float] = []
    holonomic_us: list[float] = []  # the same call with the lines of a robot that takes v at once
    holonomic = replace(config, dynamics="holonomic")
    numpy_us: list[float] = []  # the lag lines without numba
    pos, vel, head, _, actions, active = states[0]
    filter_actions(actions, head, pos, vel, **filter_kwargs(env, config, active))  # compiled (or loaded) once
    single_us: list[float] = []
    one_obs_us: list[float] = []
    acted: list[float] = []
    change: list[float] = []
    for pos, vel, head, yaw_rates, actions, active in states:
        t0 = time.perf_counter()
        rvop = compute_rvop(
            pos,
            vel,
            env.contours,
            robot_radius=cfg.robot.radius + cfg.obs.safety_margin,
            sensing_range=cfg.obs.sensing_range,
            apex=cfg.obs.apex,
        )
        build_observation(
            rvop,
            positions=pos,
            headings=head,
            velocities=vel,
            yaw_rates=yaw_rates,
            goals=env.goals,
            cfg=cfg.obs,
        )
        t1 = time.perf_counter()
        kw = filter_kwargs(env, config, active)
        _, out = filter_actions(actions, head, pos, vel, **kw)
        t2 = time.perf_counter()
        filter_actions(actions, head, pos, vel, **kw, kernel="numpy")
        t2n = time.perf_counter()
        filter_actions(actions, head, pos, vel, **{**kw, "config": holonomic})
        t2h = time.perf_counter()
        rows = np.flatnonzero(active)
        del kw["active"]
        for i in rows:
            others = np.arange(n) != i
            nb = Neighbours(pos[others], vel[others], cfg.robot.radius, reciprocal=active[others])
            filter_action(actions[i], head[i], pos[i], vel[i], neighbours=nb, **kw)
        t3 = time.perf_counter()
        numpy_us.append(1e6 * (t2n - t2) / len(rows))
        holonomic_us.append(1e6 * (t2h - t2n) / len(rows))
        picked = rows[(len(one_obs_us) + np.arange(deploy_robots)) % len(rows)]
        for i in picked:
            observe_one(env, i, pos, vel, head)
        t4 = time.perf_counter()
        one_obs_us.append(1e6 * (t4 - t3) / len(picked))
        obs_us.append(1e6 * (t1 - t0) / n)
        batch_us.append(1e6 * (t2 - t1) / len(rows))
        single_us.append(1e6 * (t3 - t2h) / len(rows))
        acted.append(out.changed[rows].mean())
        moved = rows[out.changed[rows]]
        if moved.size:
            delta = out.velocities[moved] - command_velocity(actions[moved], head[moved], cfg.robot.max_speed)
            change.append(float(np.linalg.norm(delta, axis=1).mean()))
    samples = (
        ("obs", obs_us),
        ("batch", batch_us),
        ("numpy", numpy_us),
        ("holonomic", holonomic_us),
        ("single", single_us),
        ("one_obs", one_obs_us),
    )
    med = {k: statistics.median(v) for k, v in samples}
    mean_change = float(np.mean(change)) if change else 0.0
    return {
        "scene": scene,
        "robots": n,
        "steps": len(states),
        "acted": float(np.mean(acted)),
        "change": mean_change,
        **med,
    }


def bench_eval(scene: str, episodes: int, checkpoint: str) -> dict:
    """Raw and filtered evaluation episodes of ``scene``, interleaved: compute seconds and steps."""
    from rvop_dist.eval.episodes import EpisodeWorker
    from rvop_dist.eval.policies import PolicySpec, eval_config
    from rvop_dist.protocol import episode_seed

    raw = PolicySpec("checkpoint", checkpoint)
    cfg = eval_config(raw, [], [])
    lag = SafetyConfig.of(cfg.safety)
    specs = {
        "raw": raw,
        "filtered": PolicySpec("checkpoint", checkpoint, safety=lag),
        "numpy": PolicySpec("checkpoint", checkpoint, safety=lag),  # run with the compiled kernel off
        "holonomic": PolicySpec("checkpoint", checkpoint, safety=replace(lag, dynamics="holonomic")),
    }
    workers = {name: EpisodeWorker(cfg.env, spec) for name, spec in specs.items()}
    seconds: dict[str, list[float]] = {name: [] for name in specs}
    steps: dict[str, list[int]] = {name: [] for name in specs}
    names = list(specs)
    compiled = fast.KERNEL
    for k in range(episodes):
        for name in names[k % 4 :] + names[: k % 4]:  # rotate who goes first
            fast.KERNEL = None if name == "numpy" else compiled  # "auto" falls back to numpy
            try:
                _, _, record, sec = workers[name].run((scene, k, episode_seed(0, scene, k)))
            finally:
                fast.KERNEL = compiled
            seconds[name].append(sec)
            steps[name].append(len(record.collided))

    def per_step(name: str) -> float:
        pairs = zip(seconds[name], steps[name], seconds["raw"], steps["raw"], strict=True)
        return statistics.median((fs / fn) / (rs / rn) for fs, fn, rs, rn in pairs)

    out: dict = {"episodes": episodes}
    for name in specs:
        out[f"{name}_s"], out[f"{name}_steps"] = sum(seconds[name]), sum(steps[name])
    return out | {
        "per_step": per_step("filtered"),
        "numpy_per_step": per_step("numpy"),
        "holonomic_per_step": per_step("holonomic"),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scene", default="6-2")
    parser.add_argument("--steps", type=int, default=400, help="control steps recorded (at most)")
    parser.add_argument("--noise", type=float, default=0.5, help="uniform action noise, fraction of v_max")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--deploy-robots", type=int, default=5, help="one-robot observations timed per step")
    parser.add_argument("--margin", type=float, default=SafetyConfig.margin)
    parser.add_argument("--horizon", type=float, default=SafetyConfig.horizon)
    parser.add_argument(
        "--eval-episodes", type=int, default=4, help="raw + filtered episodes timed (0: none)"
    )
    parser.add_argument(
        "--checkpoint", default="models/rvop-sac-cpu", help="the policy of the timed evaluation"
    )
    args = parser.parse_args(argv)
    config = SafetyConfig(margin=args.margin, horizon=args.horizon)  # the default dynamics: lag
    r = bench(args.scene, args.steps, args.noise, args.seed, config, args.deploy_robots)
    print(
        f"scene {r['scene']} ({r['robots']} robots), {r['steps']} control steps, O_max 16; "
        f"the filter acted on {100 * r['acted']:.1f} % of robot-steps, mean change {r['change']:.3f} m/s"
    )
    rows = (
        ("observation, scene form (compute_rvop + build_observation)", "obs"),
        (f"filter, scene form (filter_actions; lines {KERNEL_NAME})", "batch"),
        ("filter, scene form, numpy lines (kernel=numpy)", "numpy"),
        ("filter, scene form, holonomic lines (safety.dynamics=holonomic)", "holonomic"),
        ("observation, one robot (as RobotPolicy.observe)", "one_obs"),
        ("filter, one robot (filter_action, deploy)", "single"),
    )
    print("| median us per robot-step | us | / scene observation |")
    print("|---|---|---|")
    for title, key in rows:
        print(f"| {title} | {r[key]:.1f} | {r[key] / r['obs']:.2f} |")
    print(f"\ndeploy, per call: filter / observation = {r['single'] / r['one_obs']:.2f}")
    if args.eval_episodes > 0:
        e = bench_eval(args.scene, args.eval_episodes, args.checkpoint)
        print(
            f"\nevaluation of {args.checkpoint} on {args.scene}, {e['episodes']} episodes each, interleaved: "
            f"raw {e['raw_s']:.1f} s ({e['raw_steps']} steps), filtered {e['filtered_s']:.1f} s "
            f"({e['filtered_steps']} steps, lines {KERNEL_NAME}); filtered / raw = "
            f"{e['filtered_s'] / e['raw_s']:.2f} in time, {e['per_step']:.2f} per control step (median over "
            f"episodes); numpy lines {e['numpy_s']:.1f} s ({e['numpy_steps']} steps), "
            f"{e['numpy_s'] / e['raw_s']:.2f} in time, {e['numpy_per_step']:.2f} per control step; "
            "holonomic lines "
            f"{e['holonomic_s']:.1f} s ({e['holonomic_steps']} steps), "
            f"{e['holonomic_s'] / e['raw_s']:.2f} in time, {e['holonomic_per_step']:.2f} per control step"
        )


if __name__ == "__main__":
    main()
