# A long CPU training run on a laptop/2-core box: the CPU-sized network, fast physics settings
# with the same step response as the default (fixed casters, see docs/research/physics.md).
#   rvop-dist launch --workers 1 --config configs/curriculum.yaml --config configs/train_cpu.yaml
env:
  physics:
    caster: fixed
sac:
  preset: cpu
  batch_size: 256
  lr: 5.0e-4
  alpha_lr: 5.0e-4
  initial_alpha: 0.5
replay:
  capacity: 1000000
train:
  total_env_steps: 2000000
  warmup_env_steps: 3000
  update_after_env_steps: 600
  updates_per_transition: 0.25
rollout:
  steps_per_chunk: 50
resources:
  # One node: the shard in the learner's process. tools/bench_dist.py --loop --replay-in-learner
  # (recipe, 1 worker, 2 cores): learner 92-97 -> 137 updates/s under load (1.41-1.49x).
  replay_in_learner: true
run:
  run_dir: runs/train_cpu
  checkpoint_minutes: 10
  log_every_seconds: 30
