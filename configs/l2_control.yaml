# The L2 lever screen's control (issue 26): the CPU recipe as it was for the control runs of
# 2026-12-15 (commit 10d0433) and for every arm of the screen. Frozen here so that
# configs/recipe_cpu.yaml can take the screen's winner while the remaining arms run against the
# same control (experiments/l2_screen.sh). Settings only; do not edit.
sac:
  goal_features: true
  critic_layer_norm: false
  obs_norm: none
run:
  run_dir: runs/recipe_cpu
