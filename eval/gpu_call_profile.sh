#!/usr/bin/env bash
# One device call: where a soccer training step's time goes, before and after the rollout
# speed-ups (eval/gpu_profile.py, rows appended to $OUT/profile.jsonl as measured), then a short
# kickstart probe at the new settings (its metrics.csv comes back). Run from the repo root with
# .whl and .gl carried:  bash eval/gpu_call_profile.sh   (PROFILE_ARGS="--variants after": the default solver only)
. eval/gpu_setup.sh > /tmp/gpu_setup.log 2>&1 || { tail -5 /tmp/gpu_setup.log; exit 1; }; tail -1 /tmp/gpu_setup.log
OUT=${OUT:-/tmp/out}; R=/tmp/runs; mkdir -p "$OUT" "$R"
T0=$(date +%s); stamp() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
stamp profile
timeout ${PROFILE_TIMEOUT:-380} python3 eval/gpu_profile.py --out "$OUT/profile.jsonl" --budget ${PROFILE_BUDGET:-300} ${PROFILE_ARGS:-} 2>&1 | grep -v warp
stamp probe
if [ -n "${PROBE_CONFIG:-}" ]; then
  timeout $((${PROBE_S:-120} + 80)) python3 -m magic_mj.cli train --config "$PROBE_CONFIG" --time-budget ${PROBE_S:-120} \
    --no-progress --out $R/probe ${PROBE_ARGS:-} > $R/probe.log 2>&1
  echo "rc=$?"; tail -2 $R/probe.log | cut -c1-400; cp $R/probe/metrics.csv $OUT/probe.csv 2>/dev/null
fi
stamp done
