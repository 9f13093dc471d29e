#!/bin/bash
# The L4 objective screen of issue 28 as a queue: the shared start point (resumable), then one arm at
# a time (45 min of training plus evaluation each), skipping arms whose result.json exists, so it
# can be restarted after a stop. The commands and what each arm changes: docs/research/contact-trade.md.
#   bash experiments/l4_screen.sh [TREE]      # TREE: a git worktree to run from (default: this checkout)
# Before each step it waits while runs/bench_learning/HOLD exists (touch it to keep the machine quiet
# for something else after the step in progress; remove it to go on).
set -u
HERE=$(cd "$(dirname "$0")/.." && pwd)
TREE=${1:-$HERE}
OUT=$HERE/runs/bench_learning
PY=${PY:-$HERE/.venv/bin/python}
mkdir -p "$OUT/logs"
hold() { while [ -e "$OUT/HOLD" ]; do sleep 10; done; }
bench() {  # log name, then bench_learning arguments
  local name=$1; shift
  echo "$(date +%T) $name: $*"
  (cd "$TREE" && PYTHONPATH=$TREE "$PY" experiments/ladders.py --ladder L4 "$@") > "$OUT/logs/L4-$name.log" 2>&1
  echo "$(date +%T) $name: exit $?"
}
# The start point lives in runs/ only (it is 1 GB with its replay): a session without it remakes it,
# resumably. The copies the screen used (replay trimmed to 200,000 rows) are in the history:
# `git checkout fcb69f7 -- models/l4-start models/l4-start-margin`, then
# `python experiments/keep_run.py --restore models/l4-start/seed1 runs/l4_start/seed1`.
start() {  # start folder, then extra arguments
  local dir=$1; shift
  hold
  if [ ! -e "$HERE/$dir/seed1-start.json" ]; then
    bench "start-$(basename "$dir")" --make-start --first-seed 1 --seeds 1 --start-dir "$HERE/$dir" "$@"
    [ -e "$HERE/$dir/seed1-start.json" ] || return  # cut short: the same command resumes it
  fi
  echo "start $dir: ready"
}
arm() {  # tag, then bench_learning arguments
  local tag=$1; shift
  hold
  # done before: in this session's runs/, or reported (copied to docs/learning) by an earlier one
  if [ -e "$OUT/L4-$tag/result.json" ] || [ -e "$HERE/docs/learning/L4-$tag-2700s.json" ]; then
    echo "$tag: done before, skipped"; return
  fi
  bench "$tag" --first-seed 1 --seeds 1 --tag "$tag" --out "$OUT/L4-$tag" "$@"
}
start runs/l4_start || exit 1  # an arm must not fork a start cut short
arm recipe
# does L4 rank like the long run: the shipped model's own collision rate on the same layouts
arm shipped --checkpoints "$HERE/models/rvop-sac-cpu"
arm contact_ends --config configs/objective_contact_ends.yaml
arm per_second --config configs/objective_per_second.yaml
# (a) alone taught the policy to crash (collisions 0.11 -> 0.80 in 45 min): a crash priced above the
# continuation it cuts off, (a) with (c) at 300
arm contact_ends_priced --config configs/objective_contact_ends_priced.yaml
# (d) changes the observation from step 1: its own start point, trained with the margin from step 0.
# It runs before (c) because the measured trade points at it (docs/research/contact-trade.md, section
# 1), and because a start point is resumable mid-way, so it can fill the end of a session.
start runs/l4_start_margin --config configs/objective_margin.yaml || exit 1
arm margin --config configs/objective_margin.yaml --start-dir "$HERE/runs/l4_start_margin"
# Every arm but (d) fine-tunes on the start's replay, rewarded under the original objective. The
# control (docs/research/contact-trade.md, (a+c)): the same arm refilling its replay from empty.
arm recipe_fresh --fresh-replay
# (d) halved the collisions per sample on seed 1, but the refilled recipe did nearly as well
# (docs/research/contact-trade.md): seeds 2 and 3 of (d) and of the recipe, each forking its start
# with streams of their own (--start-seed 1), so that one run's spread is measured
for seed in 2 3; do
  arm margin-seed$seed --first-seed $seed --start-seed 1 --config configs/objective_margin.yaml \
    --start-dir "$HERE/runs/l4_start_margin"
  arm recipe-seed$seed --first-seed $seed --start-seed 1
done
arm contact_ends_priced_fresh --fresh-replay --config configs/objective_contact_ends_priced.yaml
arm contact_event300 --config configs/objective_contact_event.yaml --set env.reward.contact_penalty=300
arm contact_event --config configs/objective_contact_event.yaml
# (b) scales the per-step terms but not the discount: gamma 0.99 per 25 Hz step is a 4 s horizon,
# the original's was 10 s (0.99 per 10 Hz step). The other half of rate invariance: 0.99^(0.04/0.1)
arm per_second_gamma --config configs/objective_per_second.yaml --set sac.gamma=0.996
