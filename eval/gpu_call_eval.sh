#!/usr/bin/env bash
# One device call: 1,000 greedy test episodes of each seed's selected policy of a pipeline run
# brought back by eval/gpu_call_10min.sh EVAL=0 (run.tgz unpacked into an ignored folder that the
# call carries), then optionally the profile (eval/gpu_profile.py). From the repo root:
#   mkdir -p .runs && tar xzf run.tgz -C .runs     # .runs/gpu10/seed<S>/best
#   RUN=.runs/gpu10 SEEDS=0,1,2 [PROFILE=1 PROFILE_ONLY=physics,task PROFILE_BUDGET=200] bash eval/gpu_call_eval.sh
#   (carry [".whl", ".gl", ".runs"])
# $OUT gets device.txt, eval-seed<S>.json (each as it ends) and profile.jsonl.
. eval/gpu_setup.sh > /tmp/gpu_setup.log 2>&1 || { tail -5 /tmp/gpu_setup.log; exit 1; }; tail -1 /tmp/gpu_setup.log
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
T0=$(date +%s); stamp() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
RUN=${RUN:?RUN=the pipeline run folder}; SEEDS=${SEEDS:-0,1,2}
for s in ${SEEDS//,/ }; do
  timeout ${EVAL_TIMEOUT:-90} python3 -m magic_mj.cli eval --run $RUN/seed$s/best --episodes 1000 --batch 1000 \
    --mode deterministic --json --out "$OUT/eval-seed$s.json" 2>&1 | grep -v warp | tail -3 | cut -c1-300
  stamp "eval seed $s"
done
if [ "${PROFILE:-0}" = 1 ]; then
  timeout ${PROFILE_TIMEOUT:-300} python3 eval/gpu_profile.py --out "$OUT/profile.jsonl" --budget ${PROFILE_BUDGET:-200} \
    ${PROFILE_ONLY:+--only $PROFILE_ONLY} ${PROFILE_VARIANTS:+--variants $PROFILE_VARIANTS} 2>&1 | grep -v warp
  stamp profile
fi
stamp done
