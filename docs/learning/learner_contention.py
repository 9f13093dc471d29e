import os, sys, time, subprocess
sys.path.insert(0, "tools"); sys.path.insert(0, ".")
import torch; torch.set_num_threads(1)
from bench_learner import filled_replay
from rvop_dist.config import SACConfig
from rvop_dist.sac.learner import SACLearner
rb = filled_replay(20000)
def rate(L, sec=6):
    n=0; t=time.perf_counter()
    while time.perf_counter()-t < sec:
        L.update(rb.sample(256)); n+=1
    return n/(time.perf_counter()-t)
burn = "import torch;torch.set_num_threads(1);m=torch.nn.Linear(256,256);x=torch.ones(256,256)\nwhile True: m(x).sum().backward()"
for gf in (False, True):
    cfg = SACConfig(preset="cpu", batch_size=256, goal_features=gf)
    L = SACLearner(cfg, obs_dim=180, act_dim=2); rate(L, 2)
    for pin in (True, False):
        os.sched_setaffinity(0, {0} if pin else {0, 1})
        for b in (False, True):
            p = subprocess.Popen([sys.executable, "-c", ("import os;os.sched_setaffinity(0,{1})\n" if pin else "") + burn]) if b else None
            time.sleep(1); r = rate(L)
            if p: p.kill(); p.wait()
            print(f"goal_features={gf} pinned={pin} burner={b}: {r:6.1f}", flush=True)
