# Seconds-long smoke run: 2 robots, tiny networks. Used by tests and for pdb sessions:
#   rvop-dist launch --local --config configs/debug.yaml
env:
  scene: "circle:N=2,r=1.5"
  episode_seconds: 4.0
  control:
    hz: 10.0
sac:
  preset: custom
  hidden_sizes: [32, 32]
  batch_size: 32
train:
  total_env_steps: 200
  warmup_env_steps: 60
  update_after_env_steps: 40
  updates_per_transition: 0.25
rollout:
  steps_per_chunk: 20
replay:
  capacity: 20000
run:
  run_dir: runs/debug
  log_every_seconds: 0.0
  progress: false
