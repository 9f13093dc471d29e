# Learning ladder L4 (tools/bench_learning.py, issue 28): crossing traffic. Every arm continues the
# shared start point (runs/l4_start/seedS, made once by `--ladder L4 --make-start`: today's shipped
# recipe past curriculum phase 1) on the gate crossings alone, where the shipped policy grazes
# (2-3 and 2-4: 14 gate robots through a corridor around wall triangles / a central triangle; 1-3
# and 1-4: the same with 6). One phase for the whole arm: the start's phase counter (2) is past it,
# so the curriculum stays here and the success gate has nowhere to move.
# Evaluated on held-out layouts of 2-3, 2-4 and 5-3 (not trained on), robot success and collisions.
train:
  curriculum:
    - until_env_steps: 100000000
      scenes: {"2-3": 0.35, "2-4": 0.35, "1-3": 0.15, "1-4": 0.15}
  idle_eval_scenes: ""
# What the shipped run switched to after phase 2 (models/rvop-sac-cpu/TRAINING.md, segments 6-7),
# from the start's 10 Hz / gate ratio 1/3 / lr 5e-4: the evaluation protocol's rate and gates.
env:
  gate_ratio: null
  control:
    hz: 25.0
sac:
  lr: 0.0002
