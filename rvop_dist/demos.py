"""ORCA demonstrations: recorded in the same MuJoCo scenes, stored as an Arrow replay snapshot.

    python -m rvop_dist.demos --config configs/reach.yaml --scenes "random:N=2,size=3" \\
        --episodes 100 --margin 0.1 --out runs/demos/reach.arrow

The ORCA planner (``eval.policies.OrcaPolicy``) drives every robot through the same env, reward and
controller as training, so each step gives exactly the rows a rollout worker would store: obs,
the ORCA command as the action, the env's reward, next obs and done. A larger safety margin than
the spec's 0.03 m makes a better teacher (0.1 m: robot success 1.0 on 2-2, 0.885 on 6-1).
The file is a ``ReplayBuffer`` snapshot (same format, checksums and checks as replay snapshots);
``SACConfig.demo_path`` points the learner at it (``train/learner_loop.py``): behaviour-cloning
pretraining of the actor and a share of every batch from the demonstrations (RLPD-style).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from rvop_dist.config import EnvConfig, load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval.policies import OrcaPolicy
from rvop_dist.protocol import episode_seed
from rvop_dist.sac.learner import DEMO_VERSION  # -2; -1 marks random warm-up actions
from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.types import Batch

DEMO_SEED = 77_000_001  # layout seeds of demonstrations: apart from training and evaluation seeds


def record_demos(
    env_cfg: EnvConfig,
    scenes: Sequence[str],
    *,
    episodes: int,
    margin: float,
    seed: int = DEMO_SEED,
) -> tuple[ReplayBuffer, dict[str, float]]:
    """ORCA rollouts of ``episodes`` episodes (scenes in turn) -> (buffer of their rows, teacher stats).

    Stats: robot success (reached, never collided), arrival and collision rates of the teacher.
    """
    env = MultiRobotEnv(env_cfg)
    teacher = OrcaPolicy(env_cfg, margin=margin)
    rows: list[Batch] = []
    reached = collided = robots = 0
    for k in range(episodes):
        scene = scenes[k % len(scenes)]
        obs = env.reset(episode_seed(seed, scene, k), scene=scene)
        teacher.reset(env)
        hit = np.zeros(env.num_robots, dtype=bool)
        while True:
            actions = teacher.act(env, obs)
            result = env.step(actions)
            active = ~result.info.was_done
            rows.append(
                Batch(
                    obs[active],
                    actions[active],
                    result.reward[active],
                    result.obs[active],
                    result.terminated[active].astype(np.float32),
                    np.full(int(active.sum()), DEMO_VERSION, np.int64),
                )
            )
            hit |= result.info.collided & active
            obs = result.obs
            if result.episode_over:
                break
        reached += int((env.reached & ~hit).sum())
        collided += int(hit.sum())
        robots += env.num_robots
    batch = Batch.concat(rows)
    buffer = ReplayBuffer(len(batch), env_cfg.obs.obs_dim, 2, seed=seed)
    buffer.add(batch)
    stats = {
        "episodes": episodes,
        "transitions": len(batch),
        "robot_success": reached / robots,
        "robot_collision_rate": collided / robots,
    }
    return buffer, stats


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", action="append", default=[], help="YAML config (the training run's env)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--scenes", required=True, help="comma-separated scene names (parametric families too)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--margin", type=float, default=0.1, help="ORCA safety margin added to the radius, m")
    p.add_argument("--seed", type=int, default=DEMO_SEED)
    p.add_argument("--out", required=True, help="Arrow file to write")
    args = p.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    scenes = [s for s in _split_scenes(args.scenes) if s]
    buffer, stats = record_demos(cfg.env, scenes, episodes=args.episodes, margin=args.margin, seed=args.seed)
    buffer.save_snapshot(args.out)
    print(
        f"{args.out}: {stats['transitions']} transitions from {args.episodes} ORCA episodes "
        f"(margin {args.margin} m): teacher robot success {stats['robot_success']:.3f}, "
        f"collision rate {stats['robot_collision_rate']:.3f}"
    )
    return 0


def _split_scenes(text: str) -> list[str]:
    """Split on commas that separate scenes, not those inside a family's parameters ("random:N=2,size=3")."""
    scenes: list[str] = []
    for part in text.split(","):
        if scenes and "=" in part and ":" not in part and ":" in scenes[-1]:
            scenes[-1] += "," + part  # a parameter of the previous family
        else:
            scenes.append(part.strip())
    return scenes


if __name__ == "__main__":
    sys.exit(main())
