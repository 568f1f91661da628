#!/usr/bin/env bash
# The half-cheetah physics candidates on one GPU, side by side, in one device
# call (< 9 minutes): ms per MuJoCo step at batch 1/10/50/100 for the solver
# settings default (4, 50), (4, 8) and (1, 4) at the paper's time scale
# (frame_skip 2), then the return of 16 random-action episodes of 250 steps
# per setting (blown-up episodes counted), under XLA's default command
# buffers and again with WHILE and CONDITIONAL added (the solver's loops).
# MJX's impl="warp" runs where warp-lang is installed (not from .whl/: too
# big to carry; the JSON lists it as skipped).
#
# Run from the repo root on the GPU machine, with .whl/ carried
# (scripts/device_wheels.sh fills it):
#
#   bash scripts/gpu_cheetah_bench.sh
#
# Writes $OUT/cheetah_bench_default.json, $OUT/cheetah_bench_cmdbuf.json and
# their logs. DEADLINE (s, default 480) bounds the whole script: each stage
# gets the time left, and rows that would start after it are skipped.
set -uo pipefail
OUT=${OUT:-/tmp/cheetah_bench}
DEADLINE=${DEADLINE:-480}
mkdir -p "$OUT"
source scripts/device_setup.sh || exit 1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt" 2>&1
start=$SECONDS

# Default XLA flags first, then WHILE/CONDITIONAL in command buffers. Each
# stage runs as its own process (XLA_FLAGS is read once per process); the
# first gets 55% of the budget (it also measures the random-action returns).
run_stage() {
  local name=$1 share=$2 flags=$3
  shift 3
  local left=$((DEADLINE - (SECONDS - start)))
  local budget=$((left * share / 100))
  if [ "$budget" -lt 20 ]; then
    echo "== $name: skipped, ${left} s left"
    return
  fi
  echo "== $name: XLA_FLAGS='$flags', ${budget} s of ${left} s left"
  XLA_FLAGS="$flags" timeout $((budget + 60)) python experiments/bench_cheetah_solver.py \
    --time-scale paper --backends jax warp --settings default 4,8 1,4 \
    --batches 1 10 50 100 --steps 100 --repeats 2 --deadline-s "$budget" \
    --label "XLA_FLAGS=$flags" --json "$OUT/cheetah_bench_$name.json" "$@" \
    2>&1 | grep -v "^WARNING: compiler attribute" | tee "$OUT/cheetah_bench_$name.log"
}

run_stage default 55 "" --episodes 16
run_stage cmdbuf 95 \
  "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL" \
  --episodes 0
echo "total $((SECONDS - start)) s"
