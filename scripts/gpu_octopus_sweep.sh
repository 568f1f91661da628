#!/usr/bin/env bash
# The paper-size octopus sweep on a GPU, in time-boxed, resumable calls.
# Each call runs (or resumes) the sweep for at most BUDGET seconds, keeping
# its checkpoints in runs/octopus-paper (ignored by git, so they stay on a warm
# device between calls), then copies the CSV/summary so far to $OUT. Rerun
# the same call to go on. Usage on the device (no brax needed):
#   bash scripts/gpu_octopus_sweep.sh [BUDGET_SECONDS] [extra octopus.py flags]
# With XLA_FLAGS unset it uses runs/best_xla_flags (gpu_replay_flags.sh) if
# present, and falls back to XLA's defaults if the run fails under them; it
# passes the flags in runs/best_build (gpu_replay_builds.sh) if present.
set -u
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
budget=${1:-540}
shift || true
run=runs/octopus-paper
mkdir -p "$OUT" "$run"
start=$(date +%s)
sweep() {  # sweep SECONDS: run or resume, return the script's exit status
  timeout "$1" python experiments/octopus.py --size paper --out "$run" \
    --ckpt-dir "$run/ckpt" --progress "${args[@]}" 2>&1 | tr '\r' '\n' | grep -v "^\s*$" | tail -n 40
  return "${PIPESTATUS[0]}"
}
args=("$@")
if [ -s runs/best_build ]; then  # gpu_replay_builds.sh: the fastest replay build
  read -r -a build < runs/best_build
  args=("${build[@]}" "${args[@]}")
fi
if [ -z "${XLA_FLAGS+x}" ] && [ -s runs/best_xla_flags ]; then
  export XLA_FLAGS="$(cat runs/best_xla_flags)"
fi
echo "XLA_FLAGS='${XLA_FLAGS:-}'  octopus.py flags: ${args[*]:-}"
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
