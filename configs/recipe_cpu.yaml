# Recommended recipe for training the shipped policy on 2 CPU cores (issue 10), on top of the
# curriculum and the CPU settings:
#   rvop-dist launch --workers 1 --config configs/curriculum.yaml --config configs/train_cpu.yaml \
#       --config configs/recipe_cpu.yaml
# Evidence: docs/research/learning-speed.md (L1 screen, 5 seeds where given). Only what won there is on;
# the other levers are listed with their measured effect and stay off.
sac:
  goal_features: true        # L1, 5 seeds: held-out success median 0.625 -> 0.95 (fixes orbiting the goal)
  # Issue 26, the L2 screen (README "Learning speed, measured"; 30 min on 2 cores, seeds 1-3, against
  # configs/l2_control.yaml, this recipe before 2026-12-17):
  policy_delay: 2            # L2: median s to 0.9 723 (604-965) against the control's 966 (965-1,568),
                             # final 0.955 (0.910-0.960) against 0.935; to 0.95 no better (1,801 against
                             # 1,690; each arm misses it on one seed). n-step 2, CrossQ-128 and batch
                             # 128 x2 lost on their first seed; LayerNorm critics below; delay 3 (3 seeds):
                             # best final 0.965, 0.95 on all seeds, but 0.9 later (1,085 s): level.
                             # Per sample it is level with the control (success at 400 k transitions
                             # 0.870 / 0.860; this recipe's 3 seeds 0.865, two of them never at 0.9 on
                             # a slow day): it stays for the cheaper updates below, not for learning more.
  # With the delay, 1.53x the old recipe's learner updates/s in the training loop (bench_dist --loop
  # --variant, docs/research/learner.md); the batched twin critics, the reused observation features
  # and fused Adam that it was measured with are now the only update path.
  critic_layer_norm: false   # L1 at UTD 0.5: worse (0.20 / 0.125 vs 0.625 / 0.70, seeds 0-1). L2, 3 seeds:
                             # level per sample (0.895 at 400 k transitions against the control's 0.860),
                             # behind on wall clock (0.9 at 1,452 s against 966 s): an update costs 0.87x
                             # alone and ran at 60-84/s in the loop
  obs_norm: none             # built, not measured (runs cut for CPU time)
  # ORCA demonstrations with behaviour cloning: on L1 0.85 / 0.90 (seeds 0-1) against 0.70 / 0.95
  # for goal features alone, no measured gain; removed (docs/research/ablations.md).
run:
  run_dir: runs/recipe_cpu
