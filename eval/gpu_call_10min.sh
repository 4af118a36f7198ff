#!/usr/bin/env bash
# One device call: the 10-minute soccer recipe from scratch, seeds side by side in one process,
# then 1,000 greedy test episodes of each seed's selected policy. Run from the repo root with .whl
# and .gl carried:  SEEDS=0,1,2 BUDGET=600 bash eval/gpu_call_10min.sh
# EVAL=0 skips the evaluations (a call of 600 s then holds a longer budget; evaluate the policies in
# run.tgz in the next call with eval/gpu_call_eval.sh).
# $OUT gets device.txt, train.log, run.tgz (every seed's metrics.csv, best/, selection, summary,
# curves; not the checkpoints) and eval-seed<S>.json, each written as its stage ends.
. eval/gpu_setup.sh > /tmp/gpu_setup.log 2>&1 || { tail -5 /tmp/gpu_setup.log; exit 1; }; tail -1 /tmp/gpu_setup.log
OUT=${OUT:-/tmp/out}; R=/tmp/runs; mkdir -p "$OUT" "$R"
T0=$(date +%s); stamp() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
SEEDS=${SEEDS:-0,1,2}; BUDGET=${BUDGET:-600}
stamp "train seeds $SEEDS budget $BUDGET s"
timeout $((BUDGET + 90)) python3 -m magic_mj.cli train --config ${CONFIG:-train/soccer-3v2-gpu-10min.toml} \
  --out $R/gpu10 --seeds "$SEEDS" --time-budget "$BUDGET" --no-progress ${TRAIN_ARGS:-} > "$OUT/train.log" 2>&1
echo "rc=$?"; grep -v warp "$OUT/train.log" | tail -8 | cut -c1-600
tar czf "$OUT/run.tgz" --exclude=checkpoints --exclude=candidates -C $R gpu10
[ "${EVAL:-1}" = 0 ] && { stamp done; exit 0; }
stamp eval
for s in ${SEEDS//,/ }; do
  timeout ${EVAL_TIMEOUT:-60} python3 -m magic_mj.cli eval --run $R/gpu10/seed$s/best --episodes 1000 --batch 1000 \
    --mode deterministic --json --out "$OUT/eval-seed$s.json" 2>&1 | grep -v warp | tail -3 | cut -c1-300
  stamp "eval seed $s"
done
stamp done
