#!/usr/bin/env bash
# The replay step under XLA:GPU flag sets, side by side on one card, in one
# device call. The workload is launch-latency bound, so the question is whether
# XLA's CUDA-graph command buffers (on by default for fusions) pay off when they
# also capture the scan loops (WHILE/CONDITIONAL).
# Writes one JSON per flag set to $OUT and the fastest set's flags (replay µs
# at 50 learners) to runs/best_xla_flags and $OUT/best_xla_flags, which
# gpu_sweep.sh reads when XLA_FLAGS is unset. Usage on the device:
#   bash scripts/gpu_replay_flags.sh [extra bench_replay.py flags]
set -u
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" runs
graphs="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
bench=(python experiments/bench_replay.py
       --learners 1,50,100 --steps 100 --repeats 3 "$@")
one() {  # one NAME FLAGS [bench flags...]
  local name=$1 flags=$2; shift 2
  echo "=== $name  XLA_FLAGS='$flags'  ($(date -u +%H:%M:%S))"
  XLA_FLAGS="$flags" timeout 150 "${bench[@]}" --json "$OUT/replay_$name.json" "$@" \
    2>&1 | grep -v "^\s*$" | tail -n 12
  echo "$flags" > "runs/flags_$name"
}
one default ""
one graphs_while "$graphs"

python - "$OUT" <<'EOF'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
best = None
for name in ("default", "graphs_while"):
    f = out / f"replay_{name}.json"
    if not f.exists():
        continue
    rows = json.loads(f.read_text())["rows"]
    t = next(r["replay_s"] for r in rows if r["learners"] == 50)
    print(f"{name}: replay {1e6 * t:.1f} µs/step at 50 learners")
    if best is None or t < 0.9 * best[1]:  # switch only for a clear (>10%) win
        best = (name, t)
flags = pathlib.Path(f"runs/flags_{best[0]}").read_text() if best else ""
print(f"chosen: {best[0] if best else 'default'}")
pathlib.Path("runs/best_xla_flags").write_text(flags)
(out / "best_xla_flags").write_text(flags)
EOF
