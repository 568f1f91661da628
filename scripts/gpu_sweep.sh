#!/usr/bin/env bash
# A paper-size sweep on a GPU, in time-boxed, resumable calls. Each call runs
# (or resumes) `python experiments/ENV.py --size paper` for at most BUDGET
# seconds, keeping its checkpoints in runs/ENV-paper (ignored by git, so they
# stay on a warm device between calls), then copies the CSV/summary so far to
# $OUT. Rerun the same call to go on. Usage on the device:
#   bash scripts/gpu_sweep.sh octopus [BUDGET_SECONDS] [extra octopus.py flags]
#   bash scripts/gpu_sweep.sh cheetah 540 --replay-impl pallas   # .whl carried
# The half-cheetah needs MuJoCo/MJX from the carried wheels
# (scripts/device_wheels.sh, scripts/device_setup.sh) and runs MJX's JAX
# backend. With XLA_FLAGS unset it uses runs/best_xla_flags
# (gpu_replay_flags.sh) if present, and falls back to XLA's defaults if the
# run fails under them.
set -u
env=${1:?usage: gpu_sweep.sh octopus|cheetah [BUDGET_SECONDS] [flags]}
shift
budget=${1:-540}
shift || true
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
args=("$@")
case "$env" in
  octopus) ;;
  cheetah) source scripts/device_setup.sh || exit 1; args=(--backend jax "${args[@]}") ;;
  *) echo "gpu_sweep.sh: unknown sweep '$env' (octopus or cheetah)" >&2; exit 2 ;;
esac
run=runs/$env-paper
mkdir -p "$OUT" "$run"
start=$(date +%s)
sweep() {  # sweep SECONDS: run or resume, return the script's exit status
  timeout "$1" python "experiments/$env.py" --size paper --out "$run" \
    --ckpt-dir "$run/ckpt" --progress "${args[@]}" 2>&1 | tr '\r' '\n' | grep -v "^\s*$" | tail -n 40
  return "${PIPESTATUS[0]}"
}
if [ -z "${XLA_FLAGS+x}" ] && [ -s runs/best_xla_flags ]; then
  export XLA_FLAGS="$(cat runs/best_xla_flags)"
fi
echo "XLA_FLAGS='${XLA_FLAGS:-}'  $env.py flags: ${args[*]:-}"
sweep "$budget"; rc=$?
left=$(( budget - ($(date +%s) - start) ))
if [ "$rc" -ne 0 ] && [ "$rc" -ne 124 ] && [ -n "${XLA_FLAGS:-}" ] && [ "$left" -gt 60 ]; then
  echo "failed under XLA_FLAGS (rc=$rc); again with XLA's defaults"
  unset XLA_FLAGS; sweep "$left"; rc=$?
fi
echo "rc=$rc wall=$(( $(date +%s) - start ))s"
ls "$run/ckpt" 2>/dev/null | tail -n 3
cp "$run"/*.csv "$run"/*.json "$OUT"/ 2>/dev/null
ls -la "$OUT"
