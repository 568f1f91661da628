#!/usr/bin/env bash
# The replay benchmark in one device call (< 8 min): the chunked kernels
# (launch settings CxW: hidden units per program x warps), XLA's replay
# loop, the resident fused kernel (octopus) and the two-gradient floor at 50
# learners for both presets, with the precision check (one environment step
# from the same state against XLA), then 1, 100 and 10 learners until the
# time box (part "50": the 50-learner rows only, < 5 min). JSON per part
# under $OUT. Usage on the device:
#   bash scripts/gpu_replay_bench.sh [all|50]
set -u
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi -L
bench() {  # bench SECONDS NAME ARGS...: one part, its rows in $OUT/NAME.json
  local secs=$1 name=$2; shift 2
  echo "=== $name ($(date -u +%H:%M:%S))"
  timeout "$secs" python experiments/bench_fused_replay.py --env-steps 3 \
    --repeats 3 --deadline $((secs - 50)) --json "$OUT/$name.json" "$@" 2>&1 \
    | grep "^#\|diff"
}
part=${1:-all}
bench 130 replay_cheetah_50 --presets cheetah --learners 50 \
  --programs chunked,xla,floor --chunked 32x4,16x4
bench 150 replay_octopus_50 --presets octopus --learners 50 \
  --programs chunked,xla,fused,fused_convert,floor --chunked 32x4
[ "$part" = all ] || exit 0
bench 140 replay_scaling --presets cheetah,octopus --learners 1,100,10 \
  --programs chunked,xla,floor --chunked 32x4
