env:
  scene: 2-2
  episode_seconds: 30.0
  gate_ratio: null
  contact_ends_robot: false
  robot:
    radius: 0.2
    wheel_radius: 0.04
    wheel_separation: 0.28
    max_speed: 1.0
    servo_kv: 0.05
    wheel_damping: 0.3
    added_mass: 0.0
  physics:
    timestep: 0.002
    integrator: euler
    caster: ball
  control:
    hz: 25.0
    heading_tau: 0.5
    wheel_formula: thesis
    action_delay_steps: 0
  obs:
    max_entities: 16
    sensing_range: 3.0
    apex: rvo
    safety_margin: 0.0
    position_noise: 0.0
    velocity_noise: 0.0
  reward:
    time: -1.0
    goal: 2.0
    obstacle_collision_velocity: 1.0
    obstacle_collision: 10.0
    robot_collision_velocity: 1.0
    robot_collision: 20.0
    obstacle_proximity: 1.0
    obstacle_proximity_decay: 0.5
    robot_proximity: 0.5
    robot_proximity_decay: 0.75
    reach_bonus: 30.0
    reach_distance: 0.075
    collision_tolerance: 0.04
    per_second: false
    contact_penalty: null
    mixing: false
    mixing_self_weight: 15.0
    mixing_max_neighbours: 5
    mixing_distance_weight: 5.0
sac:
  preset: cpu
  hidden_sizes: []
  gamma: 0.99
  tau: 0.005
  lr: 0.0002
  alpha_lr: 0.0005
  initial_alpha: 0.5
  target_entropy: null
  batch_size: 256
  grad_clip: null
  lr_schedule: constant
  lr_final_fraction: 0.01
  max_nonfinite_in_a_row: 10
  critic_layer_norm: false
  obs_norm: none
  goal_features: true
  reward_scale: 1.0
  policy_delay: 2
replay:
  capacity: 1000000
  num_shards: 1
  snapshot: true
train:
  total_env_steps: 100000000
  max_training_hours: 4.0
  warmup_env_steps: 3000
  update_after_env_steps: 600
  updates_per_transition: 0.25
  n_step: 1
  curriculum:
  - until_env_steps: 150000
    scenes:
      0-0: 0.3
      0-1: 0.3
      0-2: 0.2
      0-3: 0.1
      0-4: 0.1
  - until_env_steps: 450000
    scenes:
      1-0: 0.2
      1-1: 0.2
      1-2: 0.2
      1-3: 0.2
      1-4: 0.2
  - until_env_steps: 1350000
    scenes:
      2-0: 0.2
      2-1: 0.2
      2-2: 0.2
      2-3: 0.2
      2-4: 0.2
  - until_env_steps: 100000000
    scenes:
      3-0: 0.09
      3-1: 0.09
      3-2: 0.06
      3-3: 0.09
      3-4: 0.09
      3-5: 0.09
      3-6: 0.09
      2-0: 0.08
      2-1: 0.08
      2-2: 0.08
      2-3: 0.08
      2-4: 0.08
  curriculum_gate: 0.8
  curriculum_gate_episodes: 50
  idle_eval_scenes: training,6-0,6-1
  idle_eval_layouts: 10
  idle_eval_local: false
rollout:
  num_workers: 1
  steps_per_chunk: 50
  envs_per_worker: 1
  max_chunks_in_flight: 2
resources:
  learner_device: cpu
  learner_resources: {}
  torch_threads: 1
  learners: 1
  placement_timeout_s: 60.0
  placement_wait: false
  rollout_cpus: 1.0
  replay_cpus: 0.0
  replay_in_learner: true
run:
  seed: 1
  run_dir: runs/ship_v2
  checkpoint_minutes: 10.0
  keep_weights: true
  log_every_seconds: 30.0
  progress: false
safety:
  margin: 0.03
  horizon: 1.0
  obstacle_horizon: null
  obstacle_margin: null
  dynamics: holonomic
  forward_lag: 0.12
  turn_lag: 0.6
  keep_forward: true
  in_training: false
