#!/usr/bin/env bash
# Replay-step builds side by side on one card, in one device call, then the
# sweep breakdown (environment / replay / host per env step) of the fastest.
# Builds (bench_replay.py --variants): the learner's flat/sample, with the
# fixed-point scalars unpacked as before session 3, and the explicit
# perceptron backward with matmul or reduction layers. Writes the bench JSON
# and the optimized HLO of each build (100 learners) to $OUT, the fastest
# build's octopus.py flags (replay µs at 50 learners) to runs/best_build and
# $OUT/best_build, which gpu_octopus_sweep.sh reads. Usage on the device:
#   bash scripts/gpu_replay_builds.sh [extra bench_replay.py flags]
set -u
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" runs
variants=${VARIANTS:-flat/sample/unpacked,flat/sample,flat/explicit,flat/explicit/reduce}
echo "=== bench_replay ($(date -u +%H:%M:%S))"
timeout 330 python experiments/bench_replay.py --variants "$variants" \
  --learners 1,50,100 --steps 100 --repeats 3 --json "$OUT/bench_replay.json" \
  --dump-hlo "$OUT/hlo" "$@" 2>&1 | grep -v "^\s*$" | tail -n 20
python - "$OUT" <<'PY'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
rows = json.loads((out / "bench_replay.json").read_text())["rows"]
sizes = {r["learners"] for r in rows}
n = max((k for k in sizes if k <= 50), default=min(sizes))  # the sweep: 50
at50 = {r["variant"]: r["replay_s"] for r in rows if r["learners"] == n}
name = min(at50, key=at50.get)
flags = {
    "flat/sample": "--gradient-from sample",
    "flat/explicit": "--gradient-from explicit --contraction dot",
    "flat/explicit/reduce": "--gradient-from explicit --contraction reduce",
}.get(name, "--gradient-from sample")
print(f"fastest at {n} learners: {name} ({1e6 * at50[name]:.1f} µs) -> {flags}")
pathlib.Path("runs/best_build").write_text(flags)
(out / "best_build").write_text(flags)
PY
echo "=== bench_sweep_breakdown $(cat runs/best_build) ($(date -u +%H:%M:%S))"
# shellcheck disable=SC2046
timeout 200 python experiments/bench_sweep_breakdown.py $(cat runs/best_build) \
  --json "$OUT/sweep_breakdown.json" 2>&1 | grep -v "^\s*$" | tail -n 12
echo "=== done ($(date -u +%H:%M:%S))"
