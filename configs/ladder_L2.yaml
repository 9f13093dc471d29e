# Learning ladder L2 (tools/bench_learning.py): curriculum phase 0 only, scenes 0-0..0-4 with the
# original's probabilities, for the whole run. Use after configs/curriculum.yaml and
# configs/train_cpu.yaml (lists replace, so this single phase replaces the four).
train:
  curriculum:
    - until_env_steps: 100000000
      scenes: {"0-0": 0.3, "0-1": 0.3, "0-2": 0.2, "0-3": 0.1, "0-4": 0.1}
run:
  run_dir: runs/ladder_L2
