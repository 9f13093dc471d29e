# A trivial task for the "SAC learns" test: 2 robots, no obstacles, reach the goal.
env:
  scene: "random:N=2,size=4"
  episode_seconds: 10.0
  control:
    hz: 10.0
  physics:
    caster: fixed          # same step response as the default, ~1.4x faster physics
sac:
  preset: custom
  hidden_sizes: [64, 64]
  batch_size: 128
  lr: 1.0e-3
  alpha_lr: 1.0e-3
  initial_alpha: 0.2
train:
  total_env_steps: 8000
  warmup_env_steps: 500
  update_after_env_steps: 300
  updates_per_transition: 0.5
rollout:
  steps_per_chunk: 20
replay:
  capacity: 100000
run:
  run_dir: runs/reach
  log_every_seconds: 5
