#!/usr/bin/env bash
# Replay-step builds side by side on one card, in one device call (DEADLINE
# seconds, default 570):
# the builds, then the fastest one with its replay scan unrolled, then the
# sweep breakdown (environment / replay / host per env step) with whatever
# won. Builds (bench_replay.py --variants): the learner's flat/sample and the
# explicit perceptron backward with matmul or reduction layers. Writes the
# bench JSONs and the optimized HLO of each build (100 learners) to $OUT, and
# the winner's octopus.py flags (replay µs at 50 learners) to runs/best_build
# and $OUT/best_build, which gpu_octopus_sweep.sh reads. At most 8 files come
# back from a call: bench_replay.json, unroll.json, best_build,
# sweep_breakdown.json and hlo/ (floor + one per build). Usage on the device:
#   bash scripts/gpu_replay_builds.sh [extra bench_replay.py flags]
set -u
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" runs
start=$(date +%s)
left() { echo $(( ${DEADLINE:-570} - ($(date +%s) - start) )); }
variants=${VARIANTS:-flat/sample,flat/explicit/reduce,flat/explicit}
unroll=${UNROLL:-4}
echo "=== bench_replay ($(date -u +%H:%M:%S))"
timeout $(( $(left) > 420 ? 300 : $(left) - 120 )) python experiments/bench_replay.py --variants "$variants" \
  --learners "${LEARNERS:-1,50,100}" --steps 100 --repeats 3 --json "$OUT/bench_replay.json" \
  --dump-hlo "$OUT/hlo" "$@" 2>&1 | grep -v "^\s*$" | tail -n 20
pick() {  # pick JSON [UNROLLED_JSON]: print the winner's flags, write them
  python - "$OUT" "$@" <<'PY'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
def at(path, n=None):
    rows = json.loads(pathlib.Path(path).read_text())["rows"]
    sizes = {r["learners"] for r in rows}
    n = n or max((k for k in sizes if k <= 50), default=min(sizes))  # sweep: 50
    return n, {r["variant"]: r["replay_s"] for r in rows if r["learners"] == n}
n, times = at(sys.argv[2])
name = min(times, key=times.get)
flags = {
    "flat/sample": "--gradient-from sample",
    "flat/explicit": "--gradient-from explicit --contraction dot",
    "flat/explicit/reduce": "--gradient-from explicit --contraction reduce",
}.get(name, "--gradient-from sample")
line = f"fastest at {n} learners: {name} ({1e6 * times[name]:.1f} µs)"
if len(sys.argv) > 3 and pathlib.Path(sys.argv[3]).exists():
    meta = json.loads(pathlib.Path(sys.argv[3]).read_text())["meta"]
    _, unrolled = at(sys.argv[3], n)
    if name in unrolled:
        line += f"; unroll {meta['unroll']}: {1e6 * unrolled[name]:.1f} µs"
        if unrolled[name] < times[name]:
            flags += f" --replay-unroll {meta['unroll']}"
print(f"{line} -> {flags}")
pathlib.Path("runs/best_build").write_text(flags)
(out / "best_build").write_text(flags)
PY
}
pick "$OUT/bench_replay.json"
best=$(python -c "import json;r=json.load(open('$OUT/bench_replay.json'))['rows'];\
n=[x for x in r if x['learners']==50] or r;print(min(n,key=lambda x:x['replay_s'])['variant'])")
echo "=== bench_replay $best --unroll $unroll ($(date -u +%H:%M:%S), $(left) s left)"
timeout $(( $(left) > 200 ? 150 : $(left) / 2 )) python experiments/bench_replay.py \
  --variants "$best" --learners 50,100 --steps 100 --repeats 3 --unroll "$unroll" \
  --json "$OUT/unroll.json" "$@" 2>&1 | grep -v "^\s*$" | tail -n 6
pick "$OUT/bench_replay.json" "$OUT/unroll.json"
echo "=== bench_sweep_breakdown $(cat runs/best_build) ($(date -u +%H:%M:%S), $(left) s left)"
[ "$(left)" -gt 90 ] || { echo "=== no time left for the breakdown"; exit 0; }
# shellcheck disable=SC2046
timeout $(( $(left) - 10 )) python experiments/bench_sweep_breakdown.py $(cat runs/best_build) \
  --json "$OUT/sweep_breakdown.json" 2>&1 | grep -v "^\s*$" | tail -n 12
echo "=== done ($(date -u +%H:%M:%S))"
