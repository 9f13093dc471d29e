# The quickstart: a short real training job with Ray that ends with a policy that reaches its goals.
#   rvop-dist launch --workers 2 --config configs/quickstart.yaml
# Two rollout actors and one learner (holding the replay shard) on an embedded local Ray. The task
# is learning ladder L1 (configs/reach.yaml, docs/research/learning-speed.md): 2 robots, random starts and
# goals in a 3 m square, no obstacles, reach within 0.15 m in 8 s. The recipe that makes it fast is
# goal features (sac.goal_features): without them the policy orbits its goal and training success
# ends near 0.4; with them L1 reaches held-out success 0.95 in about 60 s of training (5 seeds).
# It ends by printing the run directory and a summary of its metrics (charts/success_rate: the
# mean robot success of the last 20 training episodes, exploration noise included). For the real
# curriculum see configs/curriculum.yaml, configs/train_cpu.yaml and configs/recipe_cpu.yaml.
env:
  scene: "random:N=2,size=3"
  episode_seconds: 8.0
  control:
    hz: 10.0
  physics:
    caster: fixed          # same step response as the default, ~1.4x faster physics
  reward:
    reach_distance: 0.15
sac:
  preset: cpu
  goal_features: true      # the L1 recipe: median held-out success 0.625 -> 0.95
  batch_size: 128
  lr: 1.0e-3
  alpha_lr: 1.0e-3
  initial_alpha: 0.5
  gamma: 0.97
train:
  total_env_steps: 10000
  warmup_env_steps: 500
  update_after_env_steps: 300
  updates_per_transition: 0.5
replay:
  capacity: 100000
  num_shards: 1
resources:
  replay_in_learner: true  # the shard in the learner's process: 1.4-1.5x the updates/s on 2 cores
rollout:
  num_workers: 2
  steps_per_chunk: 20
  max_chunks_in_flight: 2
run:
  run_dir: runs/quickstart
  checkpoint_minutes: 1.0
  log_every_seconds: 5.0
