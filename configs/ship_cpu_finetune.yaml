# Segment 8 of the shipped policy's training (models/rvop-sac-cpu/TRAINING.md), applied on resume:
#   rvop-dist launch --workers 1 --resume runs/ship_cpu --config configs/ship_cpu_finetune.yaml
# After 5.6 h, the 100-episode evaluation is furthest from 0.95 on the two long 14-robot
# crossings: 2-3 0.895 and 2-4 0.851 robot success, all by collisions (2-0 0.942, 2-1 0.956,
# 2-2 0.995). The last phase therefore gives 2-3 and 2-4 35 % of the episodes (16 % before), keeps
# the other 2-x scenes in, and keeps the obstacle scenes 3-x at 45 % (60 % before). The phase
# boundaries are unchanged (the success gate already holds phase 3).
train:
  curriculum:
    - until_env_steps: 150000
      scenes: {"0-0": 0.3, "0-1": 0.3, "0-2": 0.2, "0-3": 0.1, "0-4": 0.1}
    - until_env_steps: 450000
      scenes: {"1-0": 0.2, "1-1": 0.2, "1-2": 0.2, "1-3": 0.2, "1-4": 0.2}
    - until_env_steps: 1350000
      scenes: {"2-0": 0.2, "2-1": 0.2, "2-2": 0.2, "2-3": 0.2, "2-4": 0.2}
    - until_env_steps: 100000000
      scenes: {"3-0": 0.07, "3-1": 0.07, "3-2": 0.03, "3-3": 0.07, "3-4": 0.07, "3-5": 0.07, "3-6": 0.07,
               "2-0": 0.08, "2-1": 0.08, "2-2": 0.04, "2-3": 0.175, "2-4": 0.175}
