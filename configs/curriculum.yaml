# The training curriculum of the original (docs/reference.md#data-flow-and-curriculum): four
# phases by environment steps after warm-up, 10 Hz control, gate ratio 1/3 in training. Include it
# from another config:
#   rvop-dist launch --config configs/curriculum.yaml --config configs/train_cpu.yaml
# Success-gated instead (a phase also ends once its last 50 episodes reach 80% robot success;
# until_env_steps stays the latest end): --set train.curriculum_gate=0.8
env:
  gate_ratio: 0.3333333333
  control:
    hz: 10.0
train:
  curriculum:
    - until_env_steps: 150000
      scenes: {"0-0": 0.3, "0-1": 0.3, "0-2": 0.2, "0-3": 0.1, "0-4": 0.1}
    - until_env_steps: 450000
      scenes: {"1-0": 0.2, "1-1": 0.2, "1-2": 0.2, "1-3": 0.2, "1-4": 0.2}
    - until_env_steps: 1350000
      scenes: {"2-0": 0.2, "2-1": 0.2, "2-2": 0.2, "2-3": 0.2, "2-4": 0.2}
    - until_env_steps: 100000000
      scenes: {"3-0": 0.15, "3-1": 0.15, "3-2": 0.10, "3-3": 0.15, "3-4": 0.15, "3-5": 0.15, "3-6": 0.15}
