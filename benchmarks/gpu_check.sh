#!/bin/bash
# The paper preset on one GPU, as a short check: run it on a machine with CUDA.
#
#   bash benchmarks/gpu_check.sh [OUT]          (OUT: where the run and the logs go; default /tmp)
#
# 1. one full Dreamer update timed in float32 and in bf16 autocast, at the small preset's sizes
#    and a widely used port's (benchmarks/update.py: it computes on the GPU when PyTorch sees one);
# 2. a short run of the paper preset's full agent (DreamerV3's size S, batch 16 x 64, train ratio
#    1024) on Catch, on CUDA: 3000 env steps, its metrics.csv saying updates and minutes;
# 3. the same run data-parallel on every GPU of the machine (torchrun, nccl), if it has two.
set -eu
OUT=${1:-/tmp}
PY=${PY:-python}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
$PY benchmarks/update.py --updates 5 2>&1 | tee "$OUT/update.txt"
for precision in float32 bfloat16; do
  MINIDREAMER_PRECISION=$precision $PY -m minidreamer train --env minidreamer/Catch-v0 \
    --preset paper --steps 3000 --out "$OUT/paper_catch_$precision" 2>&1 | tail -1 \
    | tee "$OUT/paper_catch_$precision.json"
done
GPUS=$(nvidia-smi -L | wc -l)
if [ "$GPUS" -ge 2 ]; then
  torchrun --nproc-per-node "$GPUS" -m minidreamer train --env minidreamer/Catch-v0 \
    --preset paper --steps $((3000 * GPUS)) --out "$OUT/paper_catch_ranks$GPUS" 2>&1 | tail -1 \
    | tee "$OUT/paper_catch_ranks$GPUS.json"
fi
