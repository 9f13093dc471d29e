#!/bin/bash
# The issue-29 run for a GPU machine (16 cores, one GPU): one script, about 10 minutes.
#   bash experiments/gpu_scaling.sh [OUT]        # default OUT: $OUT (the device runner's) or runs/gpu_scaling
# Needs the project installed with a CUDA build of torch (bash tools/setup.sh on a machine whose
# pip reaches the registry). Writes every figure under OUT: the learner alone on GPU and CPU at
# batch 256 / 1,024 / 4,096, a CPU learner group of 1-8 processes and one learner of 2-8 threads,
# the pipeline model's components, and the training loop for
# W = 1, 2, 4, 8, 14 rollout actors with the GPU learner at batch 1,024, then batch 256 and 4,096
# at W = 14. Then, on any machine:
#   python tools/pipeline_model.py check --components OUT/components.json --measured OUT/w/scaling.json \
#       --gpu-update-ms 256=... 1024=... 4096=...    # the GPU update times from OUT/learner_gpu.txt
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-${OUT:-runs/gpu_scaling}}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/gpu.txt" 2>&1 || true
nproc > "$OUT/cores.txt"
$PY tools/bench_learner.py --presets 2x128 --batches 256 1024 4096 --threads 1 --device cuda \
    --repeats 5 --updates 20 > "$OUT/learner_gpu.txt" 2>&1
$PY tools/bench_learner.py --presets 2x128 --batches 256 1024 4096 --threads 1 --device cpu \
    --repeats 3 --updates 5 > "$OUT/learner_cpu.txt" 2>&1
# the learner group on the CPU cores (issue 46): 1, 2, 4 and 8 learner processes of one thread,
# then one learner with 2, 4 and 8 threads; the pipeline model's `learner` command reads both
$PY tools/bench_learner.py --presets 2x128 --batches 256 1024 4096 --threads 1 --learners 1 2 4 8 \
    --repeats 5 --updates 5 --json "$OUT/learner_group.json" > "$OUT/learner_group.txt" 2>&1 || true
$PY tools/bench_learner.py --presets 2x128 --batches 256 1024 4096 --threads 2 4 8 --learners 1 \
    --repeats 5 --updates 5 --json "$OUT/learner_threads.json" > "$OUT/learner_threads.txt" 2>&1 || true
$PY tools/pipeline_model.py measure --seconds 3 --out "$OUT/components.json" > "$OUT/components.txt" 2>&1
$PY tools/bench_scaling.py --workers 1 2 4 8 14 --batches 1024 --learner-device cuda --seconds 30 \
    --out "$OUT/w" > "$OUT/scaling_w.txt" 2>&1 || true
$PY tools/bench_scaling.py --workers 14 --batches 256 4096 --learner-device cuda --seconds 30 \
    --out "$OUT/b" > "$OUT/scaling_b.txt" 2>&1 || true
find "$OUT" -name metrics.csv -size +2M -delete  # keep what comes back small
tail -n 12 "$OUT"/scaling_*.txt
