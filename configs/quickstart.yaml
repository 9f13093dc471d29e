# A short real training job with Ray: `rvop-dist launch --workers 2 --config configs/quickstart.yaml`
# About 3-4 minutes on 2 cores (scene 2-2: 4 robots on a circle; small nets). Ends by printing the
# run directory and a summary of its metrics. Defaults live in rvop_dist/config.py.
env:
  scene: "2-2"
sac:
  preset: custom
  hidden_sizes: [64, 64]
  batch_size: 128
train:
  total_env_steps: 12000
  warmup_env_steps: 2000
  update_after_env_steps: 1000
  updates_per_transition: 0.25
replay:
  capacity: 200000
  num_shards: 1
  samples_per_insert: 32  # = batch 128 x 0.25 updates per transition
rollout:
  num_workers: 2
  steps_per_chunk: 50
  max_chunks_in_flight: 2
run:
  run_dir: runs/quickstart
  checkpoint_minutes: 1.0
  log_every_seconds: 5.0
