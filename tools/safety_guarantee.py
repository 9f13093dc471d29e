"""Closed-loop test of the safety filter's guarantee: policies that try to collide run through it
in MuJoCo, and every contact is counted.

Adversaries (``rvop_dist.eval.adversaries``): ``random`` (uniform random commands, held 5 control
steps) and ``chaser`` (every robot drives at its nearest neighbour at full speed). Open scenes
without obstacles: ``circle:N=20,r=4``, ``random:N=10`` and ``random:N=20``. Every robot runs the
filter (robots that happen to reach their goal park and become non-reciprocal obstacles to the
others, as in evaluation). Episodes are ``--seconds`` long, on the layouts of episode k of
``--seed`` (``rvop_dist.protocol.episode_seed``).

For each filter setting, adversary and scene it prints the robots, the contact onsets (a robot
that starts touching another robot or an obstacle), the robots that touched at all, and per onset
its time and whether the filter found every constraint feasible in the second before. The goal
is 0 onsets; each one left is listed with ``--list``.

    python tools/safety_guarantee.py --episodes 200 [--filters lag,holonomic] [--seconds 10]
        [--scenes circle:N=20,r=4,random:N=10,random:N=20] [--json OUT.json] [--episodes-file E.jsonl]

A long run keeps every finished episode in ``--episodes-file`` (one JSON line each, flushed); run
the same command again and the episodes already there are read back instead of run, so a stopped
run goes on where it stopped (a line cut by the stop is ignored and that episode runs again). Each
line records the seed, length, ``--set`` and the filter's settings; lines of other settings (an
earlier default) are not read back.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvop_dist.config import load_config  # noqa: E402
from rvop_dist.env import MultiRobotEnv  # noqa: E402
from rvop_dist.eval.adversaries import ChaserPolicy, RandomPolicy  # noqa: E402
from rvop_dist.io import atomic_write_text  # noqa: E402
from rvop_dist.protocol import episode_seed  # noqa: E402
from rvop_dist.safety import SafetyConfig  # noqa: E402
from rvop_dist.safety_env import filter_env_actions  # noqa: E402

SCENES = "circle:N=20,r=4,random:N=10,random:N=20"


def split_scenes(text: str) -> list[str]:
    """'circle:N=20,r=4,random:N=10' -> ['circle:N=20,r=4', 'random:N=10'] (commas also part
    parameters: a new scene starts at an item with a ':')."""
    scenes: list[str] = []
    for item in text.split(","):
        if ":" in item or not scenes:
            scenes.append(item)
        else:
            scenes[-1] += "," + item
    return scenes


def episode(env: MultiRobotEnv, adversary, settings: SafetyConfig, scene: str, seed: int) -> dict:
    """One filtered episode of ``adversary``: contact onsets (robot, step, with whom, feasible)."""
    env.reset(seed, scene=scene)
    adversary.reset(env)
    n = env.num_robots
    touching = np.zeros(n, bool)
    infeasible_at = np.full(n, -(10**9))
    onsets = []
    second = int(round(env.cfg.control.hz))
    while env.steps < env.cfg.max_steps:
        actions = adversary.act(env, None)
        filtered, out = filter_env_actions(env, actions, settings)
        infeasible_at[~out.feasible] = env.steps
        result = env.step(filtered)
        rr, ro = env.sim.contacts()
        hit = rr.any(axis=1) | ro
        for i in np.flatnonzero(hit & ~touching):
            onsets.append(
                {
                    "robot": int(i),
                    "step": int(env.steps),
                    "robots": [int(j) for j in np.flatnonzero(rr[i])],
                    "obstacle": bool(ro[i]),
                    "feasible_last_second": bool(env.steps - infeasible_at[i] > second),
                    "parked_neighbour": bool(env.reached[rr[i]].any()),
                }
            )
        touching = hit
        if result.info.reached.all():
            break
    return {"robots": n, "onsets": onsets, "touched": len({o["robot"] for o in onsets})}


def read_episodes(path: Path | None, run: dict) -> dict[tuple[str, str, str, int], dict]:
    """The finished episodes of an earlier run with the same ``run`` settings (seed, episode
    length, overrides), by (filter, adversary, scene, k)."""
    done: dict[tuple[str, str, str, int], dict] = {}
    if path is None or not path.is_file():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # the last line of a stopped run, cut mid-write
            continue
        if {key: row.get(key) for key in run} != run:  # another seed, length or --set
            continue
        done[(row["filter"], row["adversary"], row["scene"], int(row["k"]))] = row
    return done


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=200, help="per filter, adversary and scene")
    p.add_argument("--filters", default="lag,holonomic", help="safety.dynamics values to compare")
    p.add_argument("--adversaries", default="random,chaser")
    p.add_argument("--scenes", default=SCENES)
    p.add_argument("--seconds", type=float, default=10.0, help="episode length (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", type=Path, help="write every count and onset here")
    p.add_argument("--list", action="store_true", help="print every contact onset")
    p.add_argument(
        "--episodes-file", type=Path, help="keep each finished episode here; a rerun skips those in it"
    )
    args = p.parse_args(argv)
    cfg = load_config([], [f"env.episode_seconds={args.seconds}", *args.overrides])
    base = SafetyConfig.of(cfg.safety)
    # the filter's settings too (but its dynamics, which is per row): a changed default reruns
    safety = {k: v for k, v in asdict(base).items() if k != "dynamics"}
    run = {"seed": args.seed, "seconds": args.seconds, "set": sorted(args.overrides), "safety": safety}
    done = read_episodes(args.episodes_file, run)
    log = args.episodes_file.open("a") if args.episodes_file else None
    if log is not None and log.tell() and not args.episodes_file.read_bytes().endswith(b"\n"):
        log.write("\n")  # end the cut line, so the next episode gets a line of its own
    env = MultiRobotEnv(cfg.env, observe=False)
    rows = []
    for dynamics in args.filters.split(","):
        settings = replace(base, dynamics=dynamics)
        for name in args.adversaries.split(","):
            for scene in split_scenes(args.scenes):
                started = time.perf_counter()
                robots = touched = 0
                onsets: list[dict] = []
                for k in range(args.episodes):
                    result = done.get((dynamics, name, scene, k))
                    if result is None:
                        seed = episode_seed(args.seed, scene, k)
                        adversary = RandomPolicy(seed) if name == "random" else ChaserPolicy()
                        result = episode(env, adversary, settings, scene, seed)
                        if log is not None:
                            key = {"filter": dynamics, "adversary": name, "scene": scene, "k": k, **run}
                            log.write(json.dumps({**key, **result}) + "\n")
                            log.flush()
                    robots += result["robots"]
                    touched += result["touched"]
                    onsets += [dict(o, episode=k) for o in result["onsets"]]
                row = {
                    "filter": dynamics,
                    "adversary": name,
                    "scene": scene,
                    "episodes": args.episodes,
                    "robots": robots,
                    "onsets": len(onsets),
                    "robot_onsets": sum(1 for o in onsets if o["robots"]),
                    "obstacle_onsets": sum(1 for o in onsets if o["obstacle"]),
                    "robots_touched": touched,
                    "onsets_in_first_second": sum(1 for o in onsets if o["step"] <= cfg.env.control.hz),
                    "onsets_after_infeasible": sum(1 for o in onsets if not o["feasible_last_second"]),
                    "onsets_with_parked": sum(1 for o in onsets if o["parked_neighbour"]),
                    "seconds": round(time.perf_counter() - started, 1),
                    "list": onsets,
                }
                rows.append(row)
                print(
                    f"{dynamics:>9} {name:>6} {scene:<16} {args.episodes} episodes, {robots} robots: "
                    f"{row['onsets']} contact onsets ({row['robot_onsets']} robot, {row['obstacle_onsets']} "
                    f"obstacle; {row['onsets_in_first_second']} in the first second, "
                    f"{row['onsets_after_infeasible']} after an infeasible step, {row['onsets_with_parked']} "
                    f"with a parked robot), {touched} robots touched  [{row['seconds']} s]",
                    flush=True,
                )
                if args.list:
                    for o in onsets:
                        print("   ", o)
    if log is not None:
        log.close()
    if args.json:
        atomic_write_text(args.json, json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
