#!/usr/bin/env bash
# One GPU call that does everything this session needs from the device machine, in order:
#  1. throughput benchmarks (physics / task steps, policies, rendering), each alone on the GPU;
#  2. the training runs of docs/results, launched together (their XLA compiles overlap on the
#     host's CPUs), each stopped after TRAIN_BUDGET seconds with a final checkpoint;
#  3. evaluations, baselines, exports and videos, again in parallel.
# Results come back under $OUT: bench.jsonl, policies.json, render.json, runs.tgz, policies.tgz,
# videos. Run from the repo root:  bash eval/gpu_call_all.sh
. eval/gpu_setup.sh || exit 1
OUT=${OUT:-/tmp/out}; R=/tmp/runs; mkdir -p "$OUT" "$R"
T0=$(date +%s); stamp() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
stamp bench
python3 eval/gpu_bench.py --out "$OUT/bench.jsonl" --budget ${BENCH_BUDGET:-100} --steps 30 --cpu-steps 500 2>&1 | grep -v "import warp\|mujoco_warp" | tail -25
stamp policies
python3 eval/bench_policies.py --methods ${POLICY_METHODS:-magic gacomm tarmac commnet} --repeats 5 --json "$OUT/policies.json" 2>&1 | tail -12
stamp render
MUJOCO_GL=egl python3 eval/bench_render.py --frames 60 --no-bare --json 2>&1 | tail -3 | tee "$OUT/render.json"
stamp train
B=${TRAIN_BUDGET:-210}
ONLY=${ONLY:-}   # a space-separated subset of the run names below (default: all)
want() { [ -z "$ONLY" ] || [[ " $ONLY " == *" $1 "* ]]; }
launch() { name=$1; shift; want "$name" || return 0; python3 -m magic_mj.cli train --out "$R/$name" --time-budget "$B" --no-progress "$@" > "$R/$name.log" 2>&1 & }
launch soccer-magic --config train/soccer-3v2-magic-ppo.toml
launch soccer-magic-dr --config train/soccer-3v2-magic-ppo-dr.toml
launch pursuit-magic --config train/pursuit-5-magic-ppo.toml
launch pursuit-nocomm --config train/pursuit-5-nocomm-ppo.toml
for s in 0 1 2; do launch pp-magic-s$s --config train/grid-pp-medium-magic.toml --seed $s; done
launch pp-tarmac-s0 --config train/grid-pp-medium-tarmac.toml
launch pp-gacomm-s0 --config train/grid-pp-medium-gacomm.toml
launch pph-magic-s0 --config train/grid-pp-hard-magic.toml
launch soccer-nocomm --config train/soccer-3v2-nocomm-ppo.toml
# Opt-in runs (name them in ONLY; too many for one call beside the defaults): the remaining
# Table 3.1 seeds and methods, and Table 3.2 (traffic junction), e.g.
#   ONLY="tj-easy-magic-s0 tj-easy-magic-s1 tj-easy-magic-s2" bash eval/gpu_call_all.sh
optin() { case "$1" in pp-tarmac-s0|pp-gacomm-s0) return 0;; esac; [ -n "$ONLY" ] && want "$1" && launch "$@"; return 0; }
for s in 0 1 2; do
  for m in commnet ic3net tarmac gacomm; do optin pp-$m-s$s --config train/grid-pp-medium-$m.toml --seed $s; done
  for lv in easy medium hard; do for m in magic commnet ic3net tarmac gacomm; do
    optin tj-$lv-$m-s$s --config train/grid-tj-$lv-$m.toml --seed $s
  done; done
done
wait
for f in "$R"/*.log; do echo "== $f: $(tail -1 "$f" | cut -c1-300)"; done
stamp post
E=${EVAL_EPISODES:-1000}
ev() { name=$1; shift; [ -d "$R/${name}" ] || [[ "$name" == *-random || "$name" == *-scripted ]] || return 0; [ -z "$ONLY" ] || [[ "$name" != *-random && "$name" != *-scripted ]] || [ -n "$BASELINES" ] || return 0; python3 -m magic_mj.cli eval --episodes "$E" --batch "$E" --json "$@" > "$R/eval-$name.json" 2> "$R/eval-$name.err" & }
ev soccer-magic --run "$R/soccer-magic" --out "$R/soccer-magic/eval.json"
ev soccer-nocomm --run "$R/soccer-nocomm" --out "$R/soccer-nocomm/eval.json"
ev soccer-magic-dr --run "$R/soccer-magic-dr" --out "$R/soccer-magic-dr/eval.json"
ev pursuit-magic --run "$R/pursuit-magic" --mode stochastic --out "$R/pursuit-magic/eval.json"
ev pursuit-nocomm --run "$R/pursuit-nocomm" --mode stochastic --out "$R/pursuit-nocomm/eval.json"
for t in soccer-3v2 pursuit-5 pursuit-10; do for p in random scripted; do ev "$t-$p" --policy $p --task $t; done; done
for n in soccer-magic pursuit-magic; do
  [ -d "$R/$n/checkpoints" ] || continue
  MUJOCO_GL=egl python3 -m magic_mj.cli render --run "$R/$n" --episodes 4 --width 480 --height 360 --out "$OUT/$n.mp4" > "$R/render-$n.log" 2>&1 &
done
for n in $(ls "$R"); do [ -d "$R/$n/checkpoints" ] && python3 -c "from magic_mj import runs; runs.export_policy('$R/$n', '$R/export-$n')" 2>> "$R/export.err" & done
wait
stamp pack
tar czf "$OUT/runs.tgz" -C /tmp --exclude='tb' --exclude='checkpoints' --exclude='export-*' runs
(cd "$R" && tar czf "$OUT/policies.tgz" export-*) || true
ls -la "$OUT"; stamp done
