#!/bin/bash
# The L2 lever screen of issue 26 as a queue: one arm and seed at a time (each ~30 min of training
# plus ~8 min of evaluation), skipping those whose result.json exists here or which an earlier
# session reported in docs/learning (L2-TAG-1800s.json), so it can be restarted in a new checkout.
#   bash experiments/l2_screen.sh [TREE]      # TREE: a git worktree to run from (default: this checkout)
# Running from a separate worktree keeps code edits in this checkout out of a run in progress:
#   git worktree add /work/evaltree HEAD && ln -s "$PWD/runs" /work/evaltree/runs
# Before each arm it waits while runs/bench_learning/HOLD exists (touch it to keep the machine
# quiet for something else after the arm in progress; remove it to go on).
# Results: runs/bench_learning/L2-TAG/{result.json,curves.png}; the table: docs/research/learning-speed.md.
set -u
HERE=$(cd "$(dirname "$0")/.." && pwd)
TREE=${1:-$HERE}
OUT=$HERE/runs/bench_learning
PY=${PY:-$HERE/.venv/bin/python}
mkdir -p "$OUT/logs"
arm() {  # tag, config, then bench_learning arguments
  local tag=$1 config=$2; shift 2
  while [ -e "$OUT/HOLD" ]; do sleep 10; done
  # done before: in this session's runs/, or reported (copied to docs/learning) by an earlier one
  if [ -e "$OUT/L2-$tag/result.json" ] || [ -e "$HERE/docs/learning/L2-$tag-1800s.json" ]; then
    echo "$tag: done before, skipped"; return
  fi
  echo "$(date +%T) $tag: $*"
  (cd "$TREE" && PYTHONPATH=$TREE "$PY" experiments/ladders.py --ladder L2 --config "$config" \
      --tag "$tag" --out "$OUT/L2-$tag" "$@") > "$OUT/logs/$tag.log" 2>&1
  echo "$(date +%T) $tag: exit $?"
}
arm delay2-seed1 configs/l2_control.yaml --first-seed 1 --seeds 1 --set sac.policy_delay=2
arm delay2-seed2 configs/l2_control.yaml --first-seed 2 --seeds 1 --set sac.policy_delay=2
arm delay3-seed1 configs/l2_control.yaml --first-seed 1 --seeds 1 --set sac.policy_delay=3
# n-step 2 lost on seed 1 (0.9 at 1,693 s, never 0.95): stops at one seed
arm nstep2-seed1 configs/l2_control.yaml --first-seed 1 --seeds 1 --set train.n_step=2
# Every screen arm runs on top of the control (configs/l2_control.yaml, the recipe before 2026-12-17).
# delay 2 led on seed 1 and tied on seed 2: its third seed decides first
arm delay2-seed3 configs/l2_control.yaml --first-seed 3 --seeds 1 --set sac.policy_delay=2
# The new recipe (configs/recipe_cpu.yaml since 2026-12-17: delay 2 with the same-maths fast path)
arm recipe2-seed1 configs/recipe_cpu.yaml --first-seed 1 --seeds 1
arm recipe2-seed2 configs/recipe_cpu.yaml --first-seed 2 --seeds 1
arm recipe2-seed3 configs/recipe_cpu.yaml --first-seed 3 --seeds 1
arm layernorm-seed1 configs/l2_control.yaml --first-seed 1 --seeds 1 --set sac.critic_layer_norm=true
arm batch128x2-seed1 configs/l2_control.yaml --first-seed 1 --seeds 1 --set sac.batch_size=128 --set train.updates_per_transition=0.5
# LayerNorm critics led per sample on seed 1 (0.925 at 400 k transitions) but not on seeds 2-3
# (0.895, 0.715) and lost on wall time at 60-84 updates/s: not adopted
arm layernorm-seed2 configs/l2_control.yaml --first-seed 2 --seeds 1 --set sac.critic_layer_norm=true
arm layernorm-seed3 configs/l2_control.yaml --first-seed 3 --seeds 1 --set sac.critic_layer_norm=true
# delay 3: best final (0.965) and 0.95 on all three seeds, level per sample, 0.9 later than delay 2
arm delay3-seed2 configs/l2_control.yaml --first-seed 2 --seeds 1 --set sac.policy_delay=3
arm delay3-seed3 configs/l2_control.yaml --first-seed 3 --seeds 1 --set sac.policy_delay=3
# ---- The batch screen (issue 46 item 1): does a larger batch learn as well per sample?
# Every arm keeps the recipe's 64 sampled rows per inserted row (batch x updates per transition)
# and the per-sample time constants of the recipe at batch 256:
#   * learning rates by the square-root rule for Adam (Malladi et al., NeurIPS 2022: lr ~ sqrt(B)
#     keeps the SDE of adaptive methods; the linear rule is SGD's), 5e-4 x sqrt(B / 256);
#   * the target critics' Polyak step so that they move as far per inserted row:
#     tau_B = 1 - (1 - 0.005)^(B / 256).
# Interleaved seed by seed (control, 256, 1,024, 4,096, then the next seed) so that every batch
# runs on the same days, and the control beside the recipe (the slow-day confound of its L2 row).
for s in 1 2 3; do
  arm "batch-control-seed$s" configs/l2_control.yaml --first-seed $s --seeds 1
  arm "batch256-seed$s" configs/recipe_cpu.yaml --first-seed $s --seeds 1
  arm "batch1024-seed$s" configs/recipe_cpu.yaml --first-seed $s --seeds 1 --set sac.batch_size=1024 \
      --set train.updates_per_transition=0.0625 --set sac.lr=1.0e-3 --set sac.alpha_lr=1.0e-3 \
      --set sac.tau=0.019850
  arm "batch4096-seed$s" configs/recipe_cpu.yaml --first-seed $s --seeds 1 --set sac.batch_size=4096 \
      --set train.updates_per_transition=0.015625 --set sac.lr=2.0e-3 --set sac.alpha_lr=2.0e-3 \
      --set sac.tau=0.077068
done
