"""What the contacts left in the guarantee benchmark have in common: replays every episode of a
``tools/safety_guarantee.py --episodes-file`` that has a contact onset (same seed, settings and
adversary) and describes each touching pair over the second before the onset.

    python experiments/guarantee_contacts.py docs/research/filter_dynamics/guarantee-forward-chaser.jsonl \
        [--scenes random:N=10] [--out contacts.json]

Each pair gets one of three kinds, in this order:
- ``infeasible``: one of the two had a step whose lines could not all be met (it braked along its
  heading, the least-violating speed);
- ``packed``: both were slower than 0.3 m/s through the whole second and at most 0.1 m apart at its
  start (a jam of robots pressing on each other at contact distance);
- ``other``.
It also gives the commanded (filtered) and achieved closing speeds over the last 0.5 s, and how many
other robots were within 0.15 m of either.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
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

SLOW, PACKED_GAP, NEAR = 0.3, 0.1, 0.15  # m/s, m, m


def replay(row: dict) -> list[dict]:
    """The pairs of one episode line, described over the second before each onset."""
    cfg = load_config([], [f"env.episode_seconds={row['seconds']}", *row["set"]])
    settings = replace(SafetyConfig.of(cfg.safety), dynamics=row["filter"])
    env = MultiRobotEnv(cfg.env, observe=False)
    seed = episode_seed(row["seed"], row["scene"], row["k"])
    env.reset(seed, scene=row["scene"])
    adversary = RandomPolicy(seed) if row["adversary"] == "random" else ChaserPolicy()
    adversary.reset(env)
    pairs: dict[tuple[int, int], int] = {}
    for o in row["onsets"]:
        for j in o["robots"]:
            pairs.setdefault((min(o["robot"], j), max(o["robot"], j)), o["step"])
    steps = []
    while env.steps < max(pairs.values(), default=0):
        filtered, out = filter_env_actions(env, adversary.act(env, None), settings)
        sim = env.sim
        steps.append((sim.positions.copy(), sim.velocities.copy(), out.velocities.copy(), out.feasible))
        env.step(filtered)
    second, radius = int(round(cfg.env.control.hz)), cfg.env.robot.radius
    described = []
    for (i, j), step in sorted(pairs.items(), key=lambda item: item[1]):
        window = steps[max(step - second, 0) : step]
        pos0 = window[0][0]
        gap0 = float(np.linalg.norm(pos0[i] - pos0[j]) - 2 * radius)
        slow = all(max(np.linalg.norm(v[i]), np.linalg.norm(v[j])) < SLOW for _, v, _, _ in window)
        infeasible = not all(f[i] and f[j] for *_, f in window)
        closing = []
        for p, v, c, _ in window[-second // 2 :]:
            u = (p[j] - p[i]) / max(np.linalg.norm(p[j] - p[i]), 1e-9)
            closing.append(((v[i] - v[j]) @ u, (c[i] - c[j]) @ u))
        p = window[-1][0]
        near = [
            int(((np.linalg.norm(p - p[x], axis=1) - 2 * radius) < NEAR).sum() - 2) for x in (i, j)
        ]  # minus itself and its partner
        kind = "infeasible" if infeasible else "packed" if slow and gap0 <= PACKED_GAP else "other"
        described.append(
            {
                "scene": row["scene"],
                "k": row["k"],
                "robots": [i, j],
                "step": step,
                "kind": kind,
                "gap_1s_before": round(gap0, 3),
                "achieved_closing": round(float(np.mean([a for a, _ in closing])), 3),
                "commanded_closing": round(float(np.mean([c for _, c in closing])), 3),
                "others_within_0.15m": near,
            }
        )
    return described


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes_file", type=Path)
    p.add_argument("--scenes", help="comma-free list separated by ';' (default: all)")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    scenes = None if args.scenes is None else set(args.scenes.split(";"))
    pairs = []
    for line in args.episodes_file.read_text().splitlines():
        row = json.loads(line)
        if row["onsets"] and (scenes is None or row["scene"] in scenes):
            pairs += replay(row)
    for pair in pairs:
        print(json.dumps(pair))
    kinds = {k: sum(1 for x in pairs if x["kind"] == k) for k in ("infeasible", "packed", "other")}
    print(f"{len(pairs)} touching pairs: {kinds}")
    if args.out:
        atomic_write_text(args.out, json.dumps({"kinds": kinds, "pairs": pairs}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
