# Learning ladder L3 (tools/bench_learning.py): the five training scenes 2-0..2-4, equally likely,
# for the whole run. Use after configs/curriculum.yaml and configs/train_cpu.yaml.
train:
  curriculum:
    - until_env_steps: 100000000
      scenes: {"2-0": 0.2, "2-1": 0.2, "2-2": 0.2, "2-3": 0.2, "2-4": 0.2}
run:
  run_dir: runs/ladder_L3
