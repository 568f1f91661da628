#!/usr/bin/env bash
# GPU benchmark batch for one device call: every bench of the repo, side by
# side on one card, results under $OUT (JSON + logs). Usage on the device:
#   source scripts/device_setup.sh && bash scripts/gpu_bench.sh [part]
set -u
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
part=${1:-all}
run() {  # run NAME SECONDS CMD...: one bench, its log under $OUT, time-boxed
  local name=$1 secs=$2; shift 2
  echo "=== $name ($(date -u +%H:%M:%S))"
  timeout "$secs" "$@" > "$OUT/$name.log" 2>&1; echo "rc=$?"
  tail -n 25 "$OUT/$name.log"
}
nvidia-smi -L
python -c "import jax; print(jax.__version__, jax.devices())"
if [ "$part" = all ] || [ "$part" = learner ]; then
  run replay_octopus 200 python experiments/bench_replay.py --preset octopus --json "$OUT/replay_octopus.json"
  run replay_cheetah 150 python experiments/bench_replay.py --preset cheetah --json "$OUT/replay_cheetah.json"
  run fixed_point 100 python experiments/bench_fixed_point.py 2000
fi
if [ "$part" = all ] || [ "$part" = envs ]; then
  run octopus_env 200 python experiments/bench_octopus.py --batches 1 64 4096 --json "$OUT/octopus_env.json"
  run cheetah_solver 240 python experiments/bench_cheetah_solver.py --episodes 0 --settings default 4,8 1,4 --json "$OUT/cheetah_solver.json"
fi
if [ "$part" = all ] || [ "$part" = envs ] || [ "$part" = paper_cheetah ]; then
  # The paper's half-cheetah (float64, no MuJoCo): batches 1, 50, 4096, the
  # fused kernel and the XLA physics side by side, in < 8 min.
  run paper_cheetah 480 python experiments/bench_paper_cheetah.py --batches 1 50 4096 --deadline 330 --json "$OUT/paper_cheetah.json"
fi
