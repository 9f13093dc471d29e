"""The shipped policy through ROS 2 against ``rvop-dist eval``, on the same layouts, side by side.

For each scene and episode k (the layout of ``rvop_dist.protocol.episode_seed(--seed, scene, k)``,
the evaluation's), two runs, interleaved so that load drifting over the run hits both alike:

* **eval**: ``rvop-dist eval``'s own episode (``eval.episodes.run_episode``): the checkpoint's
  actor in torch, the safety filter on the whole scene at once;
* **ROS 2**: ``rvop_dist.ros2.sim.closed_loop_episode``: the exported policy in numpy, one
  ROS 2 node per robot with its own filter, odometry and cmd_vel through the middleware, a
  MuJoCo bridge stepping in lockstep.

Per scene it prints robot success and collisions with 95 % intervals for both, and the wall time
per control step of each, whose difference is what ROS 2 adds (the messages, N nodes each
building its own observation; median over episodes). Both use the safety filter at its defaults.

    python tools/bench_ros2.py --scenes circle:N=20,r=4,2-4 --episodes 20 --json docs/ros2/bench.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvop_dist.env import MultiRobotEnv  # noqa: E402
from rvop_dist.eval.episodes import run_episode  # noqa: E402
from rvop_dist.eval.intervals import wilson_interval  # noqa: E402
from rvop_dist.eval.metrics import episode_metrics  # noqa: E402
from rvop_dist.eval.policies import PolicySpec, eval_config  # noqa: E402
from rvop_dist.io import atomic_write_text  # noqa: E402
from rvop_dist.protocol import episode_seed  # noqa: E402
from rvop_dist.safety import SafetyConfig  # noqa: E402

MODEL = "models/rvop-sac-cpu"


def split_scenes(text: str) -> list[str]:
    """'circle:N=20,r=4,2-4' -> ['circle:N=20,r=4', '2-4'] (a new scene starts at an item without '=')."""
    scenes: list[str] = []
    for item in text.split(","):
        if "=" in item and ":" not in item and scenes:
            scenes[-1] += "," + item
        else:
            scenes.append(item)
    return scenes


def export_policy(model: str, folder: Path) -> str:
    from rvop_dist.cli import main

    out = folder / "policy.onnx"
    if main(["export", "--checkpoint", model, "--out", str(out)]) != 0:
        raise SystemExit(f"could not export {model}")
    return str(out.with_suffix(".npz"))


def summarise(rows: list[dict], key: str) -> dict:
    robots = sum(r["robots"] for r in rows)
    out: dict = {"robots": robots}
    for metric in ("success", "collided"):
        hits = sum(r[key][metric] for r in rows)
        lo, hi = wilson_interval(hits, robots)
        out[metric] = {"rate": hits / robots, "lo": lo, "hi": hi}
    out["step_ms_median"] = statistics.median(r[key]["step_ms"] for r in rows)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="circle:N=20,r=4,2-4")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=MODEL)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    from rvop_dist.ros2.sim import closed_loop_episode

    spec = PolicySpec("checkpoint", args.checkpoint, safety=SafetyConfig())
    cfg = eval_config(spec, [], [])
    policy = spec.build(cfg.env)
    env = MultiRobotEnv(cfg.env)
    report: dict = {"checkpoint": args.checkpoint, "seed": args.seed, "episodes": args.episodes, "scenes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        exported = export_policy(args.checkpoint, Path(tmp))
        for scene in split_scenes(args.scenes):
            rows = []
            for k in range(args.episodes):
                seed = episode_seed(args.seed, scene, k)
                start = time.perf_counter()
                record = run_episode(env, policy, scene=scene, seed=seed).record
                eval_s = time.perf_counter() - start
                steps = record.num_steps
                metrics = episode_metrics(record, cfg.env.robot.radius)  # the evaluation's own counting
                arrived, collided = np.asarray(metrics["arrived"]), np.asarray(metrics["collided"])
                ros, logged = closed_loop_episode(exported, cfg.env, scene, seed)
                row = {
                    "k": k,
                    "robots": len(arrived),
                    "eval": {
                        "success": int((arrived & ~collided).sum()),
                        "collided": int(collided.sum()),
                        "step_ms": 1e3 * eval_s / max(steps, 1),
                    },
                    "ros2": {
                        "success": int(ros.outcomes["success"].sum()),
                        "collided": int(ros.outcomes["collided"].sum()),
                        "step_ms": 1e3 * ros.seconds / max(ros.steps, 1),
                        "wait_ms": 1e3 * ros.wait_seconds / max(ros.steps, 1),
                        "obstacles_match": ros.obstacles_match,
                    },
                }
                rows.append(row)
                e, r = row["eval"], row["ros2"]
                print(
                    f"{scene} episode {k}: success eval {e['success']} / ROS 2 {r['success']} of "
                    f"{row['robots']}; {e['step_ms']:.1f} / {r['step_ms']:.1f} ms a step",
                    flush=True,
                )
            both = {key: summarise(rows, key) for key in ("eval", "ros2")}
            both["added_ms_per_step_median"] = statistics.median(
                r["ros2"]["step_ms"] - r["eval"]["step_ms"] for r in rows
            )
            both["episodes"] = rows
            report["scenes"][scene] = both
    header = ["scene", "robots", "success: eval", "success: ROS 2", "collided: eval", "collided: ROS 2"]
    print("\n| " + " | ".join([*header, "ms a step: eval / ROS 2"]) + " |")
    print("|---|---|---|---|---|---|---|")
    for scene, s in report["scenes"].items():
        e, r = s["eval"], s["ros2"]

        def rate(x: dict) -> str:
            return f"{x['rate']:.3f} [{x['lo']:.2f}, {x['hi']:.2f}]"

        cells = [rate(e["success"]), rate(r["success"]), rate(e["collided"]), rate(r["collided"])]
        steps = f"{e['step_ms_median']:.1f} / {r['step_ms_median']:.1f}"
        print(f"| {scene} | {e['robots']} | {' | '.join(cells)} | {steps} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    raise SystemExit(main())
