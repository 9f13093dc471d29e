"""Why robots time out through the safety filter: each timed-out robot of an evaluation, replayed.

For every episode of ``--results`` (an ``rvop-dist eval`` folder's ``partial.jsonl``) in which a
robot neither arrived nor collided, the episode is run again on its layout (the protocol's seed,
so it is the same episode) with the policy and filter settings of ``--set``, and each robot
that times out is described over the whole episode and its last 10 s:

* ``slow_s``: seconds below 0.3 m/s, split by who asked for it: the policy (its command below
  0.3 m/s), the filter (the policy's command at or above 0.3, the filtered one below), or neither
  (both at or above 0.3 m/s while the robot stays slow);
* ``backward_share``: the share of its last 10 s in which the command points more than 90° from
  the robot's heading, so a differential drive must turn before it can follow: a robot whose
  command flips side to side behind it turns back and forth on the spot;
* its distance to the goal, its speed over the last 10 s, its path against the straight line.

A robot is **late** when it drives at 0.5 m/s or more over its last 10 s (on its way, it lost the
time earlier), otherwise **stuck**; a stuck robot is **dithering** when its command points
backwards in at least a third of its last 10 s while policy and filter both ask for speed.

    python experiments/filter_timeouts.py --results docs/rvop_sac_cpu_lag/partial.jsonl \\
        --scenes 2-1,2-3,5-1,5-2 --out docs/research/filter_dynamics/timeouts.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvop_dist.env import MultiRobotEnv  # noqa: E402
from rvop_dist.eval.policies import PolicySpec, eval_config  # noqa: E402
from rvop_dist.io import atomic_write_text  # noqa: E402
from rvop_dist.protocol import episode_seed  # noqa: E402
from rvop_dist.safety import SafetyConfig, command_velocity  # noqa: E402
from rvop_dist.safety_env import filter_env_actions  # noqa: E402

SLOW, MOVING = 0.3, 0.5  # m/s
LAST_S = 10.0


def timed_out_episodes(results: Path, scenes: list[str]) -> dict[str, list[int]]:
    """Episode indices with a robot that neither arrived nor collided, per scene."""
    out: dict[str, list[int]] = {}
    for line in results.read_text().splitlines():
        entry = json.loads(line)
        scene = entry["row"]["scene"]
        if scene in scenes:
            out[scene] = [e["k"] for e in entry["episodes"] if e["arrived"] + e["collided"] < 1 - 1e-9]
    return out


def replay(
    env: MultiRobotEnv, policy, settings: SafetyConfig, scene: str, seed: int
) -> dict[str, np.ndarray]:
    """One filtered episode, per control step: positions and velocities after it, headings
    before it, and the policy's and the filter's world-frame commands; ``start``: the positions
    at the reset."""
    obs = env.reset(seed, scene=scene)
    policy.reset(env)
    sim, vmax = env.sim, env.cfg.robot.max_speed
    start = sim.positions.copy()
    rec: dict[str, list] = {k: [] for k in ("pos", "vel", "heading", "policy", "filtered")}
    while env.steps < env.cfg.max_steps and not env.reached.all():
        actions = policy.act(env, obs)
        filtered, _ = filter_env_actions(env, actions, settings)
        rec["heading"].append(sim.headings.copy())
        rec["policy"].append(command_velocity(actions, sim.headings, vmax))
        rec["filtered"].append(command_velocity(filtered, sim.headings, vmax))
        obs = env.step(filtered).obs
        rec["pos"].append(sim.positions.copy())
        rec["vel"].append(sim.velocities.copy())
    return {"start": start, **{k: np.asarray(v) for k, v in rec.items()}}


def describe(rec: dict[str, np.ndarray], i: int, start: np.ndarray, goal: np.ndarray, dt: float) -> dict:
    speed = np.linalg.norm(rec["vel"][:, i], axis=1)
    asked = np.linalg.norm(rec["policy"][:, i], axis=1)
    passed = np.linalg.norm(rec["filtered"][:, i], axis=1)
    slow = speed < SLOW
    last = slice(-int(round(LAST_S / dt)), None)
    heading = rec["heading"][last, i]
    forward = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    command = rec["filtered"][last, i]
    backward = (np.einsum("ij,ij->i", forward, command) < 0) & (np.linalg.norm(command, axis=1) >= SLOW)
    pos = rec["pos"][:, i]
    last_speed = float(speed[last].mean())
    backward_share = float(backward.mean())
    wants_speed = float(((asked[last] >= SLOW) & (passed[last] >= SLOW)).mean())
    if last_speed >= MOVING:
        kind = "late"
    elif backward_share >= 1 / 3 and wants_speed >= 0.5:
        kind = "stuck, dithering"
    else:
        kind = "stuck"
    return {
        "kind": kind,
        "goal_distance": round(float(np.linalg.norm(goal - pos[-1])), 2),
        "straight": round(float(np.linalg.norm(goal - start)), 2),
        "path": round(float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()), 2),
        "speed_last_10s": round(last_speed, 2),
        "slow_s": round(float(slow.sum() * dt), 1),
        "slow_asked_by_policy_s": round(float((slow & (asked < SLOW)).sum() * dt), 1),
        "slow_asked_by_filter_s": round(float((slow & (asked >= SLOW) & (passed < SLOW)).sum() * dt), 1),
        "slow_asked_by_neither_s": round(float((slow & (asked >= SLOW) & (passed >= SLOW)).sum() * dt), 1),
        "backward_share": round(backward_share, 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, required=True, help="an eval folder's partial.jsonl")
    parser.add_argument("--scenes", required=True, help="comma-separated scene names")
    parser.add_argument("--checkpoint", default="models/rvop-sac-cpu")
    parser.add_argument("--seed", type=int, default=0, help="the evaluation's --seed")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    spec = PolicySpec("checkpoint", args.checkpoint)
    cfg = eval_config(spec, [], args.overrides)
    settings = SafetyConfig.of(cfg.safety)
    policy = spec.build(cfg.env)
    env = MultiRobotEnv(cfg.env)
    dt = 1.0 / cfg.env.control.hz
    robots: list[dict] = []
    started = time.monotonic()
    for scene, episodes in timed_out_episodes(args.results, args.scenes.split(",")).items():
        for k in episodes:
            rec = replay(env, policy, settings, scene, episode_seed(args.seed, scene, k))
            for i in np.flatnonzero(~env.reached & ~env.crashed):
                robots.append({"scene": scene, "episode": k, "robot": int(i)})
                robots[-1].update(describe(rec, i, rec["start"][i], env.goals[i], dt))
            print(
                f"{scene} episode {k}: {int((~env.reached & ~env.crashed).sum())} timed out "
                f"({time.monotonic() - started:.0f} s)",
                flush=True,
            )
    kinds = sorted({r["kind"] for r in robots})
    summary = {
        "results": str(args.results),
        "checkpoint": args.checkpoint,
        "overrides": args.overrides,
        "robots": len(robots),
        "by_kind": {kind: sum(r["kind"] == kind for r in robots) for kind in kinds},
        "slow_s_by_whom": {
            who: round(sum(r[f"slow_asked_by_{who}_s"] for r in robots), 1)
            for who in ("policy", "filter", "neither")
        },
        "timed_out": robots,
    }
    atomic_write_text(args.out, json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "timed_out"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
