# The thesis configuration (docs/reference.md#the-thesis-configuration,
# docs/reference.md#network-and-sac): 4 x 1024 networks, batch 1024, lr 5e-4, alpha 1,
# replay 1e6, one gradient step per 4 stored robot-transitions, 3,000 warm-up steps.
# Use with the curriculum:  --config configs/curriculum.yaml --config configs/paper.yaml
sac:
  preset: paper
  batch_size: 1024
  lr: 5.0e-4
  alpha_lr: 5.0e-4
  initial_alpha: 1.0
replay:
  capacity: 1000000
train:
  total_env_steps: 20000000
  warmup_env_steps: 3000
  update_after_env_steps: 600
  updates_per_transition: 0.25
run:
  run_dir: runs/paper
  checkpoint_minutes: 20
