"""What a graze costs in the training reward, against the contact-free detour (issue 28, item 1).

    .venv/bin/python experiments/measure_contact_trade.py                  # ~10 min on one core
    .venv/bin/python experiments/measure_contact_trade.py --episodes 2 --out /tmp/trade   # a smoke run
    .venv/bin/python experiments/measure_contact_trade.py --summarise docs/contact_trade/trade.json

The shipped policy (``--checkpoint``, default models/rvop-sac-cpu) drives the same layouts (episode
seeds ``protocol.episode_seed(--seed, scene, k)``, as ``rvop-dist eval`` draws them) three ways,
under the evaluation protocol (25 Hz, the rate it trained at, 30 s, gate 1/4):

* ``raw``: the policy alone;
* ``filtered``: through the safety filter (``rvop-dist eval --safety-filter``), which turns most
  grazes into small detours;
* ``raw_10hz``: the policy alone at 10 Hz (``--control-hz 10``), for the return per second there.

Every step's per-robot reward terms (``rvop_dist/reward.py``: time, goal, obstacle/robot
collision and proximity, contact, reach; the run's reward settings) are summed into each robot's
return. The table then gives

* grazing vs clean robots (touched anything / not) in each run: return, its terms and time to goal;
* the pairs: robots that touched in ``raw`` and not in ``filtered`` (same layout, same robot), both
  arrived: what the detour changed in return, per term, and in time to goal;
* the rate: per second of driving, the time and goal terms at 25 and 10 Hz, the cost of one step
  in contact, measured, next to the analytic numbers.

Writes OUT/trade.json (default docs/contact_trade/) with the summary and every robot's row.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvop_dist.config import RewardConfig  # noqa: E402
from rvop_dist.env import MultiRobotEnv  # noqa: E402
from rvop_dist.eval.policies import Policy, PolicySpec, eval_config  # noqa: E402
from rvop_dist.protocol import episode_seed  # noqa: E402
from rvop_dist.reward import TERMS  # noqa: E402
from rvop_dist.safety import SafetyConfig  # noqa: E402

RUNS = {"raw": (False, None), "filtered": (True, None), "raw_10hz": (False, 10.0)}  # (filter, hz)


def robot_rows(env: MultiRobotEnv, policy: Policy, *, scene: str, k: int, seed: int) -> list[dict[str, Any]]:
    """One episode; a row per robot: its return, summed terms, contact steps and events, arrival."""
    obs = env.reset(seed, scene=scene)
    policy.reset(env)
    n, hz = env.num_robots, env.cfg.control.hz
    sums = {name: np.zeros(n) for name in TERMS}
    total = np.zeros(n)
    contact_steps = np.zeros(n, int)
    events = np.zeros(n, int)
    touching = np.zeros(n, bool)
    reached_step = np.full(n, -1)
    t = 0
    while t < env.cfg.max_steps and not env.reached.all():
        result = env.step(policy.act(env, obs))
        obs, t = result.obs, t + 1
        info = result.info
        for name in TERMS:
            sums[name] += info.reward_terms[name]
        total += result.reward
        active = ~info.was_done
        contact_steps += info.collided & active
        events += info.collided & ~touching & active
        touching = info.collided
        reached_step[info.just_reached] = t
    return [
        {
            "scene": scene,
            "k": k,
            "seed": seed,
            "robot": i,
            "hz": hz,
            "touched": bool(contact_steps[i] > 0),
            "contact_steps": int(contact_steps[i]),
            "contact_events": int(events[i]),
            "arrived": bool(reached_step[i] >= 0),
            "time_s": float(reached_step[i] if reached_step[i] >= 0 else t) / hz,
            "return": float(total[i]),
            "terms": {name: float(sums[name][i]) for name in TERMS},
        }
        for i in range(n)
    ]


def mean(values: list[float]) -> float | None:
    return round(statistics.fmean(values), 3) if values else None


def group(rows: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "robots": len(rows),
        "return": mean([r["return"] for r in rows]),
        "time_s": mean([r["time_s"] for r in rows]),
        "contact_steps": mean([r["contact_steps"] for r in rows]),
        "terms": {name: mean([r["terms"][name] for r in rows]) for name in TERMS},
    }


def per_second(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Time and goal terms per second of driving (arrived robots), and one contact step's cost."""
    arrived = [r for r in rows if r["arrived"]]
    seconds = sum(r["time_s"] for r in arrived)
    touched = [r for r in rows if r["contact_steps"]]
    collision = sum(r["terms"]["robot_collision"] + r["terms"]["obstacle_collision"] for r in touched)
    steps = sum(r["contact_steps"] for r in touched)
    return {
        "hz": rows[0]["hz"],
        "time_per_s": round(sum(r["terms"]["time"] for r in arrived) / seconds, 3),
        "goal_per_s": round(sum(r["terms"]["goal"] for r in arrived) / seconds, 3),
        "return_per_s_before_reach": round(
            sum(r["return"] - r["terms"]["reach"] for r in arrived) / seconds, 3
        ),
        "collision_per_contact_step": round(collision / steps, 3) if steps else None,
        "contact_steps_per_touching_robot": round(steps / len(touched), 2) if touched else None,
    }


def pairs(raw: list[dict[str, Any]], filtered: list[dict[str, Any]]) -> dict[str, Any]:
    """Robots that touched raw and not filtered, arrived both times: filtered minus raw."""
    other = {(r["scene"], r["k"], r["robot"]): r for r in filtered}
    found = []
    for r in raw:
        f = other.get((r["scene"], r["k"], r["robot"]))
        if f and r["touched"] and not f["touched"] and r["arrived"] and f["arrived"]:
            found.append((r, f))
    if not found:
        return {"robots": 0}
    return {
        "robots": len(found),
        "graze_return": mean([r["return"] for r, _ in found]),
        "detour_return": mean([f["return"] for _, f in found]),
        "detour_minus_graze_return": mean([f["return"] - r["return"] for r, f in found]),
        "detour_minus_graze_time_s": mean([f["time_s"] - r["time_s"] for r, f in found]),
        "graze_contact_steps": mean([r["contact_steps"] for r, _ in found]),
        "detour_minus_graze_terms": {
            name: mean([f["terms"][name] - r["terms"][name] for r, f in found]) for name in TERMS
        },
        "detour_wins": sum(f["return"] > r["return"] for r, f in found),
    }


def analytic(reward: Any) -> dict[str, Any]:
    out = {}
    for hz in (10.0, 25.0):
        out[f"{hz:g}hz"] = {
            "time_per_s": reward.time * hz,
            "robot_contact_step_s_of_driving": round(reward.robot_collision / (-reward.time * hz), 3),
            "obstacle_contact_step_s_of_driving": round(reward.obstacle_collision / (-reward.time * hz), 3),
        }
    return out


def run_all(args: argparse.Namespace) -> tuple[dict[str, list[dict[str, Any]]], RewardConfig, dict[str, Any]]:
    """The episodes of every run in ``args.runs``: (rows by run, the reward settings, the record)."""
    from rvop_dist.train.checkpoint import latest_checkpoint

    folder = Path(args.checkpoint)
    if (folder / "checkpoints").is_dir():  # a run folder: its latest checkpoint
        folder = latest_checkpoint(folder) or folder
    base = PolicySpec("checkpoint", path=args.checkpoint, folder=str(folder))
    rows: dict[str, list[dict[str, Any]]] = {}
    seconds: dict[str, float] = {}
    for name in args.runs:
        use_filter, hz = RUNS[name]
        cfg = eval_config(base, [], [] if hz is None else [f"env.control.hz={hz}"])
        spec = dataclasses.replace(base, safety=SafetyConfig.of(cfg.safety) if use_filter else None)
        policy = spec.build(cfg.env)
        env = MultiRobotEnv(cfg.env)
        start = time.perf_counter()
        rows[name] = [
            row
            for scene in args.scenes
            for k in range(args.episodes)
            for row in robot_rows(env, policy, scene=scene, k=k, seed=episode_seed(args.seed, scene, k))
        ]
        seconds[name] = round(time.perf_counter() - start, 1)
        print(f"{name}: {len(rows[name])} robots in {seconds[name]} s", file=sys.stderr, flush=True)
    reward = cfg.env.reward
    record = {
        "checkpoint": str(folder),
        "scenes": args.scenes,
        "episodes": args.episodes,
        "seed": args.seed,
        "reward": dataclasses.asdict(reward),
        "compute_s": seconds,
    }
    return rows, reward, record


def summarise(rows: dict[str, list[dict[str, Any]]], reward: Any, scenes: list[str]) -> dict[str, Any]:
    summary: dict[str, Any] = {"analytic": analytic(reward), "runs": {}}
    for name, rs in rows.items():
        summary["runs"][name] = {
            "touched_fraction": round(sum(r["touched"] for r in rs) / len(rs), 4),
            "grazing": group([r for r in rs if r["touched"] and r["arrived"]]),
            "clean": group([r for r in rs if not r["touched"] and r["arrived"]]),
            "not_arrived": sum(not r["arrived"] for r in rs),
            "rate": per_second(rs),
            "per_scene_touched": {
                s: round(statistics.fmean(r["touched"] for r in rs if r["scene"] == s), 4) for s in scenes
            },
            "contact_steps_quartiles": quartiles([r["contact_steps"] for r in rs if r["touched"]]),
        }
    if "raw" in rows and "filtered" in rows:
        raw, filtered = rows["raw"], rows["filtered"]
        summary["pairs"] = pairs(raw, filtered)
        summary["pairs_per_scene"] = {s: pairs([r for r in raw if r["scene"] == s], filtered) for s in scenes}
        # the shortest grazes, closest to the "1-step graze": do they pay?
        summary["pairs_by_graze_steps"] = {
            "1-2": pairs([r for r in raw if r["contact_steps"] <= 2], filtered),
            "3+": pairs([r for r in raw if r["contact_steps"] >= 3], filtered),
        }
    return summary


def quartiles(values: list[int]) -> list[float] | None:
    return [float(q) for q in np.percentile(values, [25, 50, 75])] if values else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(ROOT / "models" / "rvop-sac-cpu"))
    p.add_argument("--scenes", nargs="+", default=["2-3", "2-4"])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0, help="as rvop-dist eval --seed")
    p.add_argument("--runs", nargs="+", choices=sorted(RUNS), default=list(RUNS))
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "contact_trade")
    p.add_argument(
        "--summarise", type=Path, default=None, help="no episodes: summarise this trade.json again"
    )
    args = p.parse_args(argv)

    if args.summarise is not None:  # the episodes of an earlier run, summarised again
        record = json.loads(args.summarise.read_text())
        rows, reward = record["robots"], RewardConfig(**record["reward"])
    else:
        rows, reward, record = run_all(args)
    record["summary"] = summary = summarise(rows, reward, record["scenes"])
    print_table(summary)
    args.out.mkdir(parents=True, exist_ok=True)
    record["robots"] = rows  # last: the summary reads first
    (args.out / "trade.json").write_text(json.dumps(record, indent=None, separators=(",", ":")))
    print(f"\nwritten: {args.out / 'trade.json'}")
    return 0


def print_table(summary: dict[str, Any]) -> None:
    short = (
        "time",
        "goal",
        "robot_collision",
        "obstacle_collision",
        "robot_proximity",
        "obstacle_proximity",
        "reach",
    )
    print(
        f"{'run':9} {'group':8} {'robots':>6} {'return':>8} {'time s':>7} {'contact':>7}  "
        + " ".join(f"{t[:10]:>10}" for t in short)
    )
    for name, run in summary["runs"].items():
        for label in ("grazing", "clean"):
            g = run[label]
            if not g["robots"]:
                continue
            cells = " ".join(f"{g['terms'][t]:10.2f}" for t in short)
            print(
                f"{name:9} {label:8} {g['robots']:6d} {g['return']:8.2f} {g['time_s']:7.2f} "
                f"{g['contact_steps']:7.2f}  {cells}"
            )
    if "pairs" in summary:
        pr = summary["pairs"]
        print(f"\npairs (touched raw, clean filtered, arrived both): {pr['robots']} robots")
        if pr["robots"]:
            print(
                f"  graze return {pr['graze_return']}  detour return {pr['detour_return']}  "
                f"detour - graze: return {pr['detour_minus_graze_return']}, "
                f"time {pr['detour_minus_graze_time_s']} s, "
                f"detour better for {pr['detour_wins']}/{pr['robots']}; "
                f"graze contact steps {pr['graze_contact_steps']}"
            )
            print(
                "  per term (detour - graze): "
                + ", ".join(f"{k} {v}" for k, v in pr["detour_minus_graze_terms"].items())
            )
    print("\nrate (arrived robots; per second of driving):")
    for name, run in summary["runs"].items():
        print(f"  {name}: {run['rate']}")
    print(f"  analytic: {summary['analytic']}")


if __name__ == "__main__":
    sys.exit(main())
