#!/usr/bin/env bash
# Long trainings on the device machine, spread over several calls of the 10-minute limit: each call
# trains every run for TB more seconds (resuming it if it exists), then packs each run (metrics,
# curves, summary, newest checkpoint) into $OUT/run-NAME.tgz.
#
#   device run: . eval/gpu_call_long.sh          (carry .whl .gl, and .device/resume after a restart)
#
# A warm machine keeps /tmp/runs between calls; on a fresh machine the runs are unpacked from
# .device/resume/run-*.tgz (the previous call's $OUT, copied there and carried). Runs (RUNS, names
# below): Table 3.1 (issue 19: MAGIC, 5 predators 10x10, the reference's learner, 200 envs x 40
# steps = the recipe's 8,000 env steps an update, 40M env steps) for seeds 0-2, and soccer-3v2
# MAGIC / no-comm with the feasibility penalties, and the same kickstarted from the scripted
# attackers (issue 20). EVAL=1: after training, evaluate the
# soccer runs on 1,000 episodes each.
#   DRY_RUN=1 PY=.venv/bin/python OUT=/tmp/o RUNS_DIR=/tmp/r bash eval/gpu_call_long.sh   CPU dry run,
#       tiny sizes, twice for a resume (tests/test_device_call.py)
set -u
DRY=${DRY_RUN:-}; PY=${PY:-python3}
if [ -z "$DRY" ]; then . eval/gpu_setup.sh || exit 1; fi
TB=${TB:-420}
RUNS=${RUNS:-t31-s0 t31-s1 t31-s2 soc-magic-feas-s0 soc-nocomm-feas-s0 soc-magic-teacher-s0 soc-nocomm-teacher-s0}
R=${RUNS_DIR:-/tmp/runs}; mkdir -p $R $OUT
RESUME_DIR=${RESUME_DIR:-.device/resume}
if [ -z "$(ls $R)" ] && ls $RESUME_DIR/run-*.tgz > /dev/null 2>&1; then
  for f in $RESUME_DIR/run-*.tgz; do tar xzf "$f" -C $R; done; echo "unpacked: $(ls $R | tr '\n' ' ')"
fi
[ -n "$DRY" ] || nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/device.txt
T0=$(date +%s); st() { echo "[$(( $(date +%s) - T0 ))s] $*"; }

SIZE=""; [ -n "$DRY" ] && SIZE="--num-envs 2 --rollout-len 4 --train-override updates_per_chunk=1 checkpoint_every=1 --task-override max_steps=6"
# Kickstarting on the GPU: 2,048 envs x 32 steps an update, so the teacher decays over 30M env steps
# (460 updates, as the CPU recipe's 1M is 490 updates of 64 envs).
# (A dry run keeps the recipe's own: a second --train-override would replace SIZE's.)
TEACH="--train-override teacher_steps=30000000"; [ -n "$DRY" ] && TEACH=""
recipe() {  # run name -> recipe args, total steps
  case $1 in
    t31-s*) [ -n "$DRY" ] && { echo "--config train/grid-pp-medium-magic.toml --seed ${1#t31-s} --num-envs 2 --rollout-len 4 --total-steps 64"; return; }
            echo "--config train/grid-pp-medium-magic.toml --seed ${1#t31-s} --num-envs 200 --rollout-len 40 --total-steps 40000000" ;;
    soc-magic-feas-s*) echo "--config train/soccer-3v2-magic-ppo-feas.toml --seed ${1##*-s} $SIZE" ;;
    soc-nocomm-feas-s*) echo "--config train/soccer-3v2-nocomm-ppo-feas.toml --seed ${1##*-s} $SIZE" ;;
    soc-magic-teacher-s*) echo "--config train/soccer-3v2-magic-ppo-teacher.toml --seed ${1##*-s} $SIZE $TEACH" ;;
    soc-nocomm-teacher-s*) echo "--config train/soccer-3v2-nocomm-ppo-teacher.toml --seed ${1##*-s} $SIZE $TEACH" ;;
    soc-magic-s*) echo "--config train/soccer-3v2-magic-ppo.toml --seed ${1##*-s} $SIZE" ;;
    *) echo "unknown run $1" >&2; return 1 ;;
  esac
}
train() {  # name: new, or resumed with TB more seconds (time_s counts across resumes)
  local name=$1 d=$R/$1 args
  if [ -f $d/metrics.csv ]; then
    local prev; prev=$(tail -1 $d/metrics.csv | cut -d, -f3)
    args="--out $d --resume --time-budget $($PY -c "print(int(float('${prev:-0}')) + $TB)")"
    [[ $name == t31-* ]] && args="$args --total-steps $([ -n "$DRY" ] && echo 128 || echo 40000000)"
  else
    args="--out $d --time-budget $TB $(recipe $name)" || return 1
  fi
  # shellcheck disable=SC2086
  timeout $((TB + 90)) $PY -m magic_mj.cli train --no-progress $args >> $R/$name.log 2>&1
  local rc=$?; echo "exit $rc ($name)" >> $R/$name.log
  [ $rc = 0 ] || echo "!!! FAILED: train $name (exit $rc)"
}
st "train ${RUNS} for ${TB}s each"
for n in $RUNS; do train $n & done
while [ -n "$(jobs -r)" ]; do
  sleep $([ -n "$DRY" ] && echo 5 || echo 60)
  for n in $RUNS; do
    echo "  $n: $(tail -1 $R/$n/metrics.csv 2>/dev/null | cut -d, -f1-4) | $(tail -1 $R/$n.log 2>/dev/null | cut -c1-160)"
  done
done
st "trained"
if [ -n "${EVAL:-}" ]; then
  for n in $RUNS; do
    [[ $n == soc-* ]] || continue
    st "eval $n"
    E=1000; [ -n "$DRY" ] && E=2
    timeout 150 $PY -m magic_mj.cli eval --run $R/$n --episodes $E --mode stochastic --batch $E \
      --out $R/$n/eval-1000.json > $R/$n.eval.log 2>&1 || echo "EVAL FAILED: $n (exit $?)"
    tail -3 $R/$n.eval.log
  done
fi
for n in $RUNS; do
  [ -d $R/$n ] || { echo "RUN MISSING: $n"; continue; }
  last=$(ls $R/$n/checkpoints 2>/dev/null | sort -n | tail -1)
  ex=(); for c in $(ls $R/$n/checkpoints 2>/dev/null); do [ "$c" = "$last" ] || ex+=(--exclude="$n/checkpoints/$c"); done
  tar czf $OUT/run-$n.tgz -C $R "${ex[@]}" --exclude=tb $n $n.log $(cd $R && ls $n.eval.log 2>/dev/null)
done
st "packed"; ls -la $OUT
