"""Benchmark ORCA evaluation episodes with and without the RVOp observation and reward.

ORCA reads the physical state, so ``rvop-dist eval --policy orca`` builds its env with
``observe=False``. This measures what that saves on a real ORCA episode of scene 6-0 (30 robots),
the two variants interleaved per repeat from the same seed (so the same trajectory):

  (a) ``observe=True``:  the env as before (RVOp observation + reward every control step);
  (b) ``observe=False``: what the evaluation runs now.

Per control step it splits the time into MuJoCo (``Simulator.step``: control + ``mj_step``), ORCA
(``OrcaPolicy.act``) and the rest of ``env.step`` (contacts, goal checks and, in (a), observation
and reward); medians over all timed steps, then the ratio of whole-step medians (a)/(b). It also
checks that both variants produced the same trajectory.

    .venv/bin/python tools/bench_orca.py [--scene 6-0] [--steps 200] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvop_dist.config import EnvConfig  # noqa: E402
from rvop_dist.env import MultiRobotEnv  # noqa: E402
from rvop_dist.eval.policies import OrcaPolicy  # noqa: E402
from rvop_dist.protocol import episode_seed  # noqa: E402


def timed_episode(env: MultiRobotEnv, policy: OrcaPolicy, scene: str, seed: int, steps: int) -> dict:
    """Run up to ``steps`` control steps; per-step seconds of MuJoCo, ORCA and the rest."""
    sim_step = env.sim.step
    sim_seconds: list[float] = []

    def timed_sim_step(commands: np.ndarray, active: np.ndarray) -> None:
        t0 = time.perf_counter()
        sim_step(commands, active)
        sim_seconds.append(time.perf_counter() - t0)

    env.sim.step = timed_sim_step  # instance attribute: this env only
    try:
        obs = env.reset(seed, scene=scene)
        policy.reset(env)
        orca, whole, rest = [], [], []
        for _ in range(steps):
            if env.reached.all():
                break
            t0 = time.perf_counter()
            actions = policy.act(env, obs)
            t1 = time.perf_counter()
            obs = env.step(actions).obs
            t2 = time.perf_counter()
            orca.append(t1 - t0)
            whole.append(t2 - t0)
            rest.append((t2 - t1) - sim_seconds[-1])
    finally:
        del env.sim.step
    return {
        "mujoco": sim_seconds,
        "orca": orca,
        "rest": rest,
        "step": whole,
        "final_positions": env.sim.positions.copy(),
    }


def bench(scene: str, steps: int, repeats: int) -> dict:
    cfg = EnvConfig(scene=scene)
    policy = OrcaPolicy(cfg)
    envs = {"observe": MultiRobotEnv(cfg), "skip": MultiRobotEnv(cfg, observe=False)}
    parts = ("mujoco", "orca", "rest", "step")
    samples: dict[str, dict[str, list[float]]] = {k: {part: [] for part in parts} for k in envs}
    same = True
    for r in range(repeats):
        seed = episode_seed(0, scene, r)
        finals = []
        for name, env in envs.items():
            out = timed_episode(env, policy, scene, seed, steps)
            finals.append(out.pop("final_positions"))
            for part, values in out.items():
                samples[name][part] += values
        same &= bool(np.array_equal(finals[0], finals[1]))
    report: dict = {
        "scene": scene,
        "robots": envs["skip"].num_robots,
        "control_steps": len(samples["skip"]["step"]),
        "same_trajectory": same,
    }
    for name, by_part in samples.items():
        report[name] = {f"{part}_ms": 1e3 * statistics.median(v) for part, v in by_part.items()}
    report["speedup"] = report["observe"]["step_ms"] / report["skip"]["step_ms"]
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scene", default="6-0")
    parser.add_argument("--steps", type=int, default=200, help="control steps per episode (at most)")
    parser.add_argument("--repeats", type=int, default=3, help="episodes (seeds) per variant")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    r = bench(args.scene, args.steps, args.repeats)
    if args.json:
        print(json.dumps(r))
        return
    print(
        f"ORCA on {r['scene']} ({r['robots']} robots), 25 Hz, median ms per control step over "
        f"{r['control_steps']} steps per variant; same trajectory: {r['same_trajectory']}"
    )
    print("| env | MuJoCo | ORCA | rest of env.step | whole step |")
    print("|---|---|---|---|---|")
    for name, title in (("observe", "observe=True (before)"), ("skip", "observe=False (now)")):
        m = r[name]
        cells = " | ".join(f"{m[f'{part}_ms']:.2f}" for part in ("mujoco", "orca", "rest", "step"))
        print(f"| {title} | {cells} |")
    print(f"\nspeed-up of a control step (before / now): {r['speedup']:.2f}x")


if __name__ == "__main__":
    main()
