#!/usr/bin/env bash
# Safety-filter settings sweep (issue 25): the shipped policy with the filter at each
# (margin, horizon), 20 episodes on the hard scenes, one results folder per setting under
# docs/safety_sweep/. Layouts from --seed 7, not the results table's (seed 0), so the defaults
# are not tuned to the layouts they are then reported on. Resumable: a rerun keeps the scenes
# each folder already finished.
#   bash tools/sweep_safety.sh            # all settings
#   WORKERS=2 EPISODES=20 bash tools/sweep_safety.sh 0.03:1.0 0.05:1.0
set -euo pipefail
cd "$(dirname "$0")/.."
SCENES="${SCENES:-2-3,2-4,5-3,6-2,6-4,circle:N=20,r=4}"
EPISODES="${EPISODES:-20}"
WORKERS="${WORKERS:-2}"
SEED="${SEED:-7}"
SETTINGS=("$@")
[ ${#SETTINGS[@]} -gt 0 ] || SETTINGS=(0.03:1.0 0.05:1.0 0.03:2.0 0.05:0.5)
for setting in "${SETTINGS[@]}"; do
  margin="${setting%%:*}" horizon="${setting##*:}"
  out="docs/safety_sweep/m${margin}-h${horizon}"
  resume=()
  [ -f "$out/partial.jsonl" ] && resume=(--resume)
  echo "== margin ${margin} m, horizon ${horizon} s -> ${out}"
  .venv/bin/rvop-dist eval --checkpoint models/rvop-sac-cpu --safety-filter \
    --set "safety.margin=${margin}" --set "safety.horizon=${horizon}" \
    --scenes "$SCENES" --episodes "$EPISODES" --workers "$WORKERS" --seed "$SEED" --no-progress \
    --out "$out" "${resume[@]}"
done
