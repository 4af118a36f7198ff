#!/usr/bin/env bash
# GPU call 2: the training runs of docs/results, launched together on one GPU (their XLA compiles
# overlap on the host's CPUs), each stopped after TRAIN_BUDGET seconds with a final checkpoint;
# then evaluation, export of the demo policy and videos. Results come back as $OUT/runs.tgz.
. eval/gpu_setup.sh || exit 1
OUT=${OUT:-/tmp/out}; R=/tmp/runs; mkdir -p "$OUT" "$R"
B=${TRAIN_BUDGET:-300}
ONLY=${ONLY:-}   # e.g. ONLY="soccer-magic pp-magic-s0" for a smoke test; EXTRA adds train flags
launch() {
  name=$1; shift
  if [ -n "$ONLY" ] && [[ " $ONLY " != *" $name "* ]]; then return; fi
  python3 -m magic_mj.cli train --out "$R/$name" --time-budget "$B" --no-progress "$@" $EXTRA > "$R/$name.log" 2>&1 &
}
launch soccer-magic --config train/soccer-3v2-magic-ppo.toml
launch pursuit-magic --config train/pursuit-5-magic-ppo.toml
launch pursuit-nocomm --config train/pursuit-5-nocomm-ppo.toml
for s in 0 1 2; do launch pp-magic-s$s --config train/grid-pp-medium-magic.toml --seed $s; done
launch pp-tarmac-s0 --config train/grid-pp-medium-tarmac.toml
launch pp-gacomm-s0 --config train/grid-pp-medium-gacomm.toml
launch pph-magic-s0 --config train/grid-pp-hard-magic.toml
wait
for f in "$R"/*.log; do echo "== $f"; tail -3 "$f"; done
python3 eval/gpu_post_train.py --runs "$R" --out "$OUT" --episodes ${EVAL_EPISODES:-1000} --videos 2>&1 | grep -v "import warp\|mujoco_warp"
tar czf "$OUT/runs.tgz" -C /tmp --exclude='tb' --exclude='*/checkpoints/*' runs
(cd "$R" && tar czf "$OUT/policies.tgz" export-* 2>/dev/null) || true
for n in soccer-magic pursuit-magic; do [ -f "$R/$n.mp4" ] && cp "$R/$n.mp4" "$OUT/"; done
ls -la "$OUT"
