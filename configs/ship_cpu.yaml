# Training of the shipped policy models/rvop-sac-cpu (issue 14) on 2 CPU cores, on top of the
# curriculum, the CPU settings and the issue-10 recipe:
#   rvop-dist launch --workers 1 --config configs/curriculum.yaml --config configs/train_cpu.yaml \
#       --config configs/recipe_cpu.yaml --config configs/ship_cpu.yaml
# continued after every stop with `rvop-dist launch --resume runs/ship_cpu`; segments are logged
# in models/rvop-sac-cpu/TRAINING.md.
train:
  # The curriculum's phase lengths are step counts sized for the original's 232 h: at the ~80
  # updates/s this loop sustains, the 14-robot phase 2 alone would take ~9 h by steps. The success
  # gate moves on once a phase's last 50 training episodes reach 80 % robot success;
  # until_env_steps stays the latest end of each phase.
  curriculum_gate: 0.8
  # Held-out rounds in the rollout actor's held-back time, at the evaluation protocol, on the scenes
  # of issue 14's goals (tools/bench_dist.py --loop --idle-eval: no learner slowdown). From segment 5.
  idle_eval_scenes: training,6-0,6-1
  total_env_steps: 100000000  # stopped by hand within the ~10 h budget
  curriculum:
    - until_env_steps: 150000
      scenes: {"0-0": 0.3, "0-1": 0.3, "0-2": 0.2, "0-3": 0.1, "0-4": 0.1}
    - until_env_steps: 450000
      scenes: {"1-0": 0.2, "1-1": 0.2, "1-2": 0.2, "1-3": 0.2, "1-4": 0.2}
    - until_env_steps: 1350000
      scenes: {"2-0": 0.2, "2-1": 0.2, "2-2": 0.2, "2-3": 0.2, "2-4": 0.2}
    # The original's last phase is 3-x only; the training scenes 2-x stay in (40 %) because they
    # are five of the fifteen evaluation scenes and a policy forgets what it stops seeing.
    - until_env_steps: 100000000
      scenes: {"3-0": 0.09, "3-1": 0.09, "3-2": 0.06, "3-3": 0.09, "3-4": 0.09, "3-5": 0.09, "3-6": 0.09,
               "2-0": 0.08, "2-1": 0.08, "2-2": 0.08, "2-3": 0.08, "2-4": 0.08}
run:
  run_dir: runs/ship_cpu
  checkpoint_minutes: 10
