# The retrain of issue 28 (item 5): today's recipe from scratch, at most 4 h of training on 2 cores.
# Its first 58 min (3,485 s; (d)'s: 37 min) are L4's start point, a from-scratch run of the shipped
# recipe (configs curriculum + train_cpu + recipe_cpu + ship_cpu at 10 Hz, its replay trimmed to
# the newest 200 k rows when it was kept) stopped once the curriculum is past phase 1; the retrain
# forks it (replay, counters and training clock included) and goes on with
# what the shipped run switched to only after 3.7 h (models/rvop-sac-cpu/TRAINING.md, segments 6-7)
# and every L4 arm trains with: 25 Hz control, each scene's own gate ratio, lr 2e-4.
#   bash experiments/ship_v2.sh start recipe|margin   # the fork, then its first segment
#   bash experiments/ship_v2.sh resume                 # every later segment (keep: between sessions)
# which is, for the recipe (for (d), the margin: runs/l4_start_margin/seed1, trained with the 2 cm
# margin from step 0, and --config configs/objective_margin.yaml as well):
#   python -c "from rvop_dist.train.run_dir import fork_run; fork_run('runs/l4_start/seed1', 'runs/ship_v2')"
#   rvop-dist launch --workers 1 --resume runs/ship_v2 --config configs/ship_v2.yaml
env:
  gate_ratio: null
  control:
    hz: 25.0
sac:
  lr: 0.0002
train:
  # the budget counts the start point's training too: wall_seconds carries over in the fork
  max_training_hours: 4.0
  # held-out rounds in the rollout actor's held-back time (no learner slowdown): progress to watch
  idle_eval_scenes: training,6-0,6-1
replay:
  snapshot: true             # every checkpoint resumes exactly, replay included
run:
  run_dir: runs/ship_v2
  checkpoint_minutes: 10
  keep_weights: true         # kept/ckpt-*: the L3 times (0.8, 0.9, 0.95 on 2-0...2-4) after the run
