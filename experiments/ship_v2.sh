#!/bin/bash
# The retrain of issue 28, item 5 (configs/ship_v2.yaml), finished: models/rvop-sac-v2 (2026-12-24).
# It was started once and continued segment by segment over sessions.
#   bash experiments/ship_v2.sh start margin|recipe  # fork that objective's L4 start point, train a segment
#   bash experiments/ship_v2.sh resume               # train the next segment of runs/ship_v2
#   bash experiments/ship_v2.sh keep                 # after a stop: its latest checkpoint into $KEPT
#   bash experiments/ship_v2.sh finish               # after the budget: ship, 16-scene table, L3 times
# A segment trains until SIGTERM (a final checkpoint is written, so nothing is lost) or until the
# 4 h budget (train.max_training_hours) is spent.
# "keep" copies the latest checkpoint and every kept learner state (run.keep_weights) with the
# replay trimmed to its newest KEPT_ROWS rows (experiments/keep_run.py) to $KEPT (default
# runs/ship-v2-kept); "resume" restores that copy only when runs/ship_v2 is gone. A resume from the
# kept copy continues the counters, streams and learner exactly, with the oldest replay rows
# missing: the segment log (docs/research/contact-trade.md section 4) says which segments did. The
# copy the retrain used was committed then and is in the history:
# `git restore --source=0afd4a3 -- models/ship-v2-kept` (work tree only), then KEPT=models/ship-v2-kept.
set -eu
HERE=$(cd "$(dirname "$0")/.." && pwd)
cd "$HERE"
PY=${PY:-$HERE/.venv/bin/python}
RUN=runs/ship_v2
KEPT=${KEPT:-runs/ship-v2-kept}  # the kept copy: outside the tree (no file over 5 MB enters it)
KEPT_ROWS=${KEPT_ROWS:-200000}  # 25 Hz rows of phase 3 take ~0.65 MB per 1,000 (zstd)
MODEL=models/rvop-sac-v2
launch() { "$PY" -m rvop_dist.cli launch --workers 1 --resume "$RUN" "$@"; }

case "${1:-}" in
  start)
    case "${2:-}" in
      margin) start=l4_start_margin; objective=(--config configs/objective_margin.yaml) ;;
      recipe) start=l4_start; objective=() ;;
      *) echo "usage: $0 start margin|recipe (the objective the L4 rule picked)" >&2; exit 2 ;;
    esac
    if [ -e "$RUN" ]; then echo "$RUN exists: continue it with '$0 resume'" >&2; exit 2; fi
    if [ ! -e "runs/$start/seed1" ]; then
      echo "no start point runs/$start/seed1: make it with experiments/l4_screen.sh, or restore the copy" \
        "the retrain forked (experiments/README.md)" >&2; exit 2
    fi
    "$PY" -c "from rvop_dist.train.run_dir import fork_run; fork_run('runs/$start/seed1', '$RUN')"
    launch --config configs/ship_v2.yaml "${objective[@]}"
    ;;
  resume)
    if [ ! -e "$RUN" ]; then
      [ -e "$KEPT/KEPT.json" ] || { echo "no $RUN and no kept copy $KEPT ('git restore --source=0afd4a3 --" \
        "models/ship-v2-kept' and KEPT=models/ship-v2-kept, or '$0 start ...')" >&2; exit 2; }
      "$PY" experiments/keep_run.py --restore "$KEPT" "$RUN"
    fi
    launch
    ;;
  keep)
    rm -rf "$KEPT.new"
    "$PY" experiments/keep_run.py "$RUN" --out "$KEPT.new" --replay-rows $KEPT_ROWS
    rm -rf "$KEPT"
    mv "$KEPT.new" "$KEPT"  # the previous copy stays until the new one is complete
    ;;
  finish)
    # each step can be rerun after a stop: ship replaces only the checkpoint, eval --resume skips the
    # scenes it has, and the L3 pass over kept/ (about 3.5 min per checkpoint) skips the checkpoints
    # already in its points.jsonl
    [ -e "$RUN" ] || "$PY" experiments/keep_run.py --restore "$KEPT" "$RUN"
    # the budget is the run's own train.max_training_hours; its latest checkpoint says what is spent
    "$PY" - "$RUN" <<'CHECK' || [ -n "${FORCE:-}" ]
import json, sys
from pathlib import Path
from rvop_dist.config import load_config
from rvop_dist.train.checkpoint import latest_checkpoint
run = Path(sys.argv[1])
budget = load_config([run / "config.yaml"]).train.max_training_hours * 3600
trained = json.loads((latest_checkpoint(run) / "counters.json").read_text())["counters"]["wall_seconds"]
if trained < budget - 60:
    sys.exit(f"{run} has trained {trained:.0f} s of its {budget:.0f} s budget: "
             "'experiments/ship_v2.sh resume' first (FORCE=1 ships it anyway)")
CHECK
    "$PY" tools/ship_model.py "$RUN" --out "$MODEL"
    "$PY" -m rvop_dist.cli eval --checkpoint "$MODEL" --scenes all,circle:N=20,r=4 --episodes 100 \
      --workers 2 --out docs/rvop_sac_v2 --resume
    "$PY" tools/bench_learning.py --ladder L3 --checkpoints "$RUN"/kept/ckpt-* --tag ship_v2 --eval-workers 2
    cp runs/bench_learning/L3-ship_v2/result.json docs/learning/L3-ship_v2.json
    cp runs/bench_learning/L3-ship_v2/curves.png docs/learning/L3-ship_v2.png
    cp runs/bench_learning/L3-ship_v2/points.jsonl docs/learning/L3-ship_v2-points.jsonl
    "$PY" tools/compare_results.py "RVOp-SAC v2 ($MODEL)=docs/rvop_sac_v2/results.json" \
      "RVOp-SAC (models/rvop-sac-cpu)=docs/rvop_sac_cpu/results.json" \
      "ORCA 0.1 m=docs/orca_baseline_tuned/results.json" --thesis \
      --metrics robot_success,collisions,episode_success --out docs/rvop_sac_v2/compare.md
    ;;
  *) echo "usage: $0 start margin|recipe | resume | keep | finish" >&2; exit 2 ;;
esac
