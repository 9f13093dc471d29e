# One L1 screen run with the test_learning protocol: python docs/learning/screen.py TAG SEED [KEY=VALUE ...]
# (appends to /tmp/lrn/results.jsonl; run dirs under /tmp/lrn/runs)
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np
import torch

torch.set_num_threads(1)
import logging

from rvop_dist.config import load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.checkpoint import load_checkpoint
from rvop_dist.train.driver import run
from rvop_dist.types import PolicyWeights

logging.disable(logging.WARNING)


def success_rate(env, act, episodes=20):
    reached = []
    dists = []
    for episode in range(episodes):
        obs = env.reset(seed=10_000 + episode)
        for _ in range(env.cfg.max_steps):
            result = env.step(act(obs))
            obs = result.obs
            if result.episode_over:
                break
        reached.append(env.reached.mean())
    return float(np.mean(reached))


tag, seed, *ov = sys.argv[1:]
cfgs = ["configs/reach.yaml"]
ov2 = []
for o in ov:
    if o.endswith(".yaml"):
        cfgs.append(o)
    else:
        ov2.append(o)
rd = f"/tmp/lrn/runs/{tag}-s{seed}"
cfg = load_config(
    cfgs, [f"run.run_dir={rd}", "run.progress=false", f"run.seed={seed}", "run.log_every_seconds=1"] + ov2
)
t0 = time.time()
tc0 = time.process_time()
summary = run(cfg, LocalBackend())
wall = time.time() - t0
cpu = time.process_time() - tc0
state, _ = load_checkpoint(summary.run_dir)
policy = InferencePolicy(cfg.env.obs.obs_dim, 2, cfg.sac.network_sizes)
policy.set_weights(PolicyWeights(1, {k: v.numpy() for k, v in state["actor"].items()}))
env = MultiRobotEnv(cfg.env)
rate = success_rate(env, lambda obs: policy.act(obs, deterministic=True))
out = dict(
    tag=tag,
    seed=int(seed),
    overrides=ov,
    success=rate,
    wall_s=wall,
    cpu_s=cpu,
    **summary.counters.as_dict(),
    alpha=summary.last_metrics.get("alpha"),
    entropy=summary.last_metrics.get("entropy"),
    q=summary.last_metrics.get("q/mean"),
)
print(json.dumps(out))
with open("/tmp/lrn/results.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")
