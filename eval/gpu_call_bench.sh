#!/usr/bin/env bash
# GPU call 1: every benchmark the docs quote (physics, task steps, policies, grid worlds, render).
# Run from the repo root on the device machine:  bash eval/gpu_call_bench.sh
. eval/gpu_setup.sh || exit 1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/device.txt"
python3 eval/gpu_bench.py --out "$OUT/bench.jsonl" --budget ${BENCH_BUDGET:-300} 2>&1 | grep -v "import warp\|import mujoco_warp" | tee "$OUT/bench.log"
python3 eval/bench_policies.py --json "$OUT/policies.json" 2>&1 | tail -20
python3 eval/bench_grid.py --envs 8000 --json 2>&1 | tail -8 | tee "$OUT/grid.jsonl"
MUJOCO_GL=egl python3 eval/bench_render.py --json 2>&1 | tail -6 | tee "$OUT/render.json"
