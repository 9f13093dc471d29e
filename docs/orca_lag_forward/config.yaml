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
  lr: 0.0005
  alpha_lr: 0.0005
  initial_alpha: 1.0
  target_entropy: null
  batch_size: 256
  grad_clip: null
  lr_schedule: constant
  lr_final_fraction: 0.01
  max_nonfinite_in_a_row: 10
  critic_layer_norm: false
  obs_norm: none
  goal_features: false
  reward_scale: 1.0
  policy_delay: 1
replay:
  capacity: 1000000
  num_shards: 1
  snapshot: true
train:
  total_env_steps: 200000
  max_training_hours: null
  warmup_env_steps: 3000
  update_after_env_steps: 600
  updates_per_transition: 0.25
  n_step: 1
  curriculum: []
  curriculum_gate: 0.0
  curriculum_gate_episodes: 50
  idle_eval_scenes: ''
  idle_eval_layouts: 10
  idle_eval_local: false
rollout:
  num_workers: 0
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
  replay_in_learner: false
run:
  seed: 0
  run_dir: runs/default
  checkpoint_minutes: 10.0
  keep_weights: false
  log_every_seconds: 10.0
  progress: true
safety:
  margin: 0.03
  horizon: 2.0
  obstacle_horizon: null
  obstacle_margin: null
  dynamics: lag
  forward_lag: 0.12
  turn_lag: 0.6
  keep_forward: true
  in_training: false
