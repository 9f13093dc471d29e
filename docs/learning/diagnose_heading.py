# Heading-error diagnosis of a trained reach policy: python docs/learning/diagnose_heading.py RUN_DIR
import sys

import numpy as np

from rvop_dist.config import load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.train.checkpoint import load_checkpoint
from rvop_dist.types import PolicyWeights

rd = sys.argv[1]
cfg = load_config([rd + "/config.yaml"])
state, _ = load_checkpoint(rd)
pol = InferencePolicy(cfg.env.obs.obs_dim, 2, cfg.sac.network_sizes)
pol.set_weights(PolicyWeights(1, {k: v.numpy() for k, v in state["actor"].items()}))
env = MultiRobotEnv(cfg.env)
rows = []
final = []
for ep in range(20):
    obs = env.reset(seed=10000 + ep)
    for t in range(env.cfg.max_steps):
        a = pol.act(obs, deterministic=True)
        for i in range(len(obs)):
            if not env.reached[i]:
                g = obs[i, :2]
                rows.append(
                    (
                        np.linalg.norm(g),
                        np.arctan2(g[1], g[0]),
                        np.arctan2(a[i, 1], a[i, 0]),
                        np.linalg.norm(a[i]),
                        a[i, 0],
                    )
                )
        r = env.step(a)
        obs = r.obs
        if r.episode_over:
            break
    final += list(np.linalg.norm(env.goals - env.sim.positions, axis=1) * (~env.reached))
R = np.array(rows)
err = np.degrees(np.angle(np.exp(1j * (R[:, 2] - R[:, 1]))))
for lo, hi in [(0, 0.3), (0.3, 0.6), (0.6, 1.2), (1.2, 2.5), (2.5, 9)]:
    m = (R[:, 0] >= lo) & (R[:, 0] < hi)
    if m.sum():
        print(
            f"dist {lo}-{hi}: n={m.sum()} |angle err| median {np.median(np.abs(err[m])):.1f} deg, |a| {np.median(R[m, 3]):.2f}, ax {np.median(R[m, 4]):.2f}, bearing|med {np.degrees(np.median(np.abs(R[m, 1]))):.0f}"
        )
print("final dist of failures", np.round(sorted([f for f in final if f > 0]), 2))
