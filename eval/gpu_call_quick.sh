#!/usr/bin/env bash
# The short GPU call for a session with little device time left (about 4 minutes of command):
# the headline throughput figures only. Every stage is time-boxed and writes under $OUT as it goes,
# so a call cut short still returns what was measured. Run from the repo root:
#   bash eval/gpu_call_quick.sh        (carry .whl and .gl)
. eval/gpu_setup.sh || exit 1
OUT=${OUT:-/tmp/out}; R=/tmp/runs; mkdir -p "$OUT" "$R"
T0=$(date +%s); stamp() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
B=${TRAIN_BUDGET:-45}
# trainings first, in the background: their compiles overlap the benchmarks' on the host CPUs
for spec in "soccer-magic train/soccer-3v2-magic-ppo.toml" "pp-magic train/grid-pp-medium-magic.toml"; do
  set -- $spec
  timeout $((B + 90)) python3 -m magic_mj.cli train --config "$2" --out "$R/$1" --time-budget "$B" --no-progress > "$R/$1.log" 2>&1 &
done
stamp bench
timeout ${BENCH_TIMEOUT:-100} python3 eval/gpu_bench.py --out "$OUT/bench.jsonl" --budget ${BENCH_BUDGET:-40} --steps 30 --cpu-steps 300 --only ${BENCH_ONLY:-0,1,4,5,6} 2>&1 | grep -v "warp"
stamp policies
timeout 50 python3 eval/bench_policies.py --methods magic gacomm --repeats 3 --json "$OUT/policies.json" 2>&1 | tail -6
stamp render
MUJOCO_GL=egl timeout 30 python3 eval/bench_render.py --frames 30 --no-bare --cameras top --json 2>&1 | tail -1 | tee "$OUT/render.json"
stamp wait-train
wait
for n in soccer-magic pp-magic; do tail -2 "$R/$n.log" | cut -c1-400; cp "$R/$n/metrics.csv" "$OUT/train-$n.csv" 2>/dev/null; done
stamp done
