# A short real training job with Ray:  rvop-dist launch --workers 2 --config configs/quickstart.yaml
# Two rollout actors, one learner, one replay shard on an embedded local Ray. The task is the
# simplest one that shows learning within minutes on 2 cores: 2 robots, random starts and goals in
# a 3 m square, no obstacles (success typically climbs from 0 to about 50-70 %). It ends by
# printing the run directory and a summary of its metrics. For the real curriculum see
# configs/curriculum.yaml and configs/train_cpu.yaml.
env:
  scene: "random:N=2,size=3"
  episode_seconds: 8.0
  control:
    hz: 10.0
  physics:
    caster: fixed
  reward:
    reach_distance: 0.15
sac:
  preset: cpu
  batch_size: 128
  lr: 1.0e-3
  alpha_lr: 1.0e-3
  initial_alpha: 0.5
  gamma: 0.97
train:
  total_env_steps: 9000
  warmup_env_steps: 600
  update_after_env_steps: 300
  updates_per_transition: 0.5
replay:
  capacity: 200000
  num_shards: 1
rollout:
  num_workers: 2
  steps_per_chunk: 20
  max_chunks_in_flight: 2
run:
  run_dir: runs/quickstart
  checkpoint_minutes: 1.0
  log_every_seconds: 5.0
