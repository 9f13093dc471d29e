# A trivial task for the "SAC learns" test (tests/test_learning.py) and learning ladder L1
# (tools/bench_learning.py): 2 robots, no obstacles, random starts and goals in a 3 m square, reach
# within 0.15 m in 8 s. A scripted go-to-goal policy succeeds always; random actions almost never.
# Goal features (sac.goal_features, docs/research/learning-speed.md) are what make it reliable: without them
# the policy orbits its goal (seeds 0-3 at 6,000 env steps: 0.30-0.70 held-out success).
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
  goal_features: true
  batch_size: 128
  lr: 1.0e-3
  alpha_lr: 1.0e-3
  initial_alpha: 0.5
  gamma: 0.97
train:
  total_env_steps: 9000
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
