#!/usr/bin/env bash
# A paper-size sweep on a GPU, in time-boxed, resumable calls. Each call runs
# (or resumes) `python experiments/ENV.py --size paper`, keeping its checkpoints
# in runs/ENV-paper (ignored by git, so they stay on a warm device between
# calls), then copies the CSV/summary so far to $OUT. Usage on the device:
#   bash scripts/gpu_sweep.sh octopus [BUDGET_SECONDS] [extra octopus.py flags]
#   bash scripts/gpu_sweep.sh cheetah 520 --replay-impl pallas   # .whl carried
#
# The time box: after BUDGET seconds (default 520) the sweep gets SIGTERM,
# finishes the chunk in flight, saves a checkpoint and the CSV, and exits with
# status 75; only if it has not ended GRACE seconds later (default 60) is it
# killed (SIGKILL; the next call resumes from the last periodic checkpoint,
# every 180 s by default, --checkpoint-every-s). Keep BUDGET + GRACE + ~20 s
# of setup and copying within the device call, and a chunk well under GRACE:
# the half-cheetah runs in chunks of 2500 steps unless --chunk-steps says
# otherwise. The last line says what to do next:
#   status: done            rc 0: the sweep finished; figures and summary in $OUT
#   status: call again      rc 75 (time box ended, checkpoint saved) or 137/143
#                           (killed; resumes from the last checkpoint)
#   status: failed          anything else (2: bad flags or another run's
#                           checkpoints in runs/ENV-paper)
# Rerun the same call to go on; nothing but the chunks since the last save of a
# killed run is computed twice.
#
# The half-cheetah needs MuJoCo/MJX from the carried wheels
# (scripts/device_wheels.sh, scripts/device_setup.sh) and runs MJX's JAX
# backend. With XLA_FLAGS unset it uses runs/best_xla_flags
# (gpu_replay_flags.sh) if present, and falls back to XLA's defaults if the
# run fails under them.
set -u
env=${1:?usage: gpu_sweep.sh octopus|cheetah [BUDGET_SECONDS] [flags]}
shift
budget=${1:-520}
shift || true
grace=${GRACE:-60}
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
args=("$@")
case "$env" in
  octopus) ;;
  # Flags given later win: --chunk-steps in the call overrides this default.
  cheetah) source scripts/device_setup.sh || exit 1
           args=(--backend jax --chunk-steps 2500 "${args[@]}") ;;
  *) echo "gpu_sweep.sh: unknown sweep '$env' (octopus or cheetah)" >&2; exit 2 ;;
esac
run=runs/$env-paper
mkdir -p "$OUT" "$run"
start=$(date +%s)
sweep() {  # sweep SECONDS: run or resume, return the script's exit status
  # --preserve-status: the sweep's own status (75 after a graceful stop), not
  # timeout's 124; -k: SIGKILL if it is still running GRACE s after SIGTERM.
  timeout --preserve-status -k "$grace" "$1" python "experiments/$env.py" \
    --size paper --out "$run" --ckpt-dir "$run/ckpt" --progress "${args[@]}" 2>&1 \
    | tr '\r' '\n' | grep -v "^\s*$" | tail -n 40
  return "${PIPESTATUS[0]}"
}
again() { [ "$1" -eq 75 ] || [ "$1" -eq 124 ] || [ "$1" -eq 137 ] || [ "$1" -eq 143 ]; }
if [ -z "${XLA_FLAGS+x}" ] && [ -s runs/best_xla_flags ]; then
  export XLA_FLAGS="$(cat runs/best_xla_flags)"
fi
echo "XLA_FLAGS='${XLA_FLAGS:-}'  $env.py flags: ${args[*]:-}"
sweep "$budget"; rc=$?
left=$(( budget - ($(date +%s) - start) ))
if [ "$rc" -ne 0 ] && ! again "$rc" && [ -n "${XLA_FLAGS:-}" ] && [ "$left" -gt 60 ]; then
  echo "failed under XLA_FLAGS (rc=$rc); again with XLA's defaults"
  unset XLA_FLAGS; sweep "$left"; rc=$?
fi
echo "rc=$rc wall=$(( $(date +%s) - start ))s"
ls "$run/ckpt" 2>/dev/null | tail -n 3
cp "$run"/*.csv "$run"/*.json "$OUT"/ 2>/dev/null
[ "$rc" -eq 0 ] && [ -d "$run/figures" ] && cp -r "$run/figures" "$OUT"/
ls -la "$OUT"
if [ "$rc" -eq 0 ]; then
  echo "status: done"
elif again "$rc"; then
  echo "status: call again (rc=$rc: time box ended; the same call resumes)"
else
  echo "status: failed (rc=$rc)"
fi
exit "$rc"
