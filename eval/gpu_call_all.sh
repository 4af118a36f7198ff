#!/usr/bin/env bash
# One device call that produces every GPU figure and training of docs/, in stages:
#   bench     physics and task-step throughput, both fidelities, batch 1,024 / 8,192 / 32,768,
#             soccer and pursuit-10, compile times, C MuJoCo beside (eval/gpu_bench.py)
#   policies  policy forward and forward+backward (eval/bench_policies.py)
#   render    rendering frames/s (eval/bench_render.py)
#   train     soccer and pursuit (MAGIC and no-comm), grid predator-prey seeds and levels, traffic
#             junction, launched together (their XLA compiles overlap on the host's CPUs), each
#             stopped after TRAIN_BUDGET seconds with a final checkpoint
#   post      1,000-episode evaluations (and random/scripted baselines), exports, videos
# Each stage packs what it made under $OUT as soon as it ends, so a call cut short returns what it
# measured ($OUT comes back at most 2 folders deep, 8 files, 16 MiB each): log.txt (everything
# printed), status.txt (one line per stage and per run: rc and seconds), bench.tgz (bench.jsonl,
# policies.json, render.json, device.txt, logs), runs.tgz (run dirs without checkpoints, evals,
# logs), policies-robot.tgz and policies-grid.tgz (exported policies), videos.tgz. A failed stage or run is printed as
# "!!! FAILED" at once and again in the summary at the end; the script then exits 1.
#
#   bash eval/gpu_call_all.sh                      on the device (carry .whl and .gl: eval/device_kit.sh)
#   STAGES="bench policies" bash eval/gpu_call_all.sh          a subset of the stages. Stage time
#       limits (not yet measured on a GPU): bench+policies+render at most 200+120+90 s; train is
#       TRAIN_BUDGET=210 s plus compiles, then post: all five may outrun one 10-minute command, so
#       call twice, STAGES="bench policies render" then STAGES="train post"
#   ONLY="tj-easy-magic-s0 tj-easy-magic-s1" bash eval/gpu_call_all.sh   runs by name (opt-ins below)
#   DRY_RUN=1 PY=.venv/bin/python bash eval/gpu_call_all.sh    CPU dry run: tiny sizes, no GPU
#                                                              (tests/test_device_call.py)
set -u
OUT=${OUT:-/tmp/out}; R=${RUNS_DIR:-/tmp/runs}; B_DIR=$R/bench; V_DIR=$R/videos
mkdir -p "$OUT" "$R" "$B_DIR" "$V_DIR"
exec > >(tee -a "$OUT/log.txt") 2>&1
T0=$(date +%s); FAILS=(); : > "$OUT/status.txt"
stamp() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
record() {  # name rc seconds [log]
  echo "$1 rc=$2 ${3}s" >> "$OUT/status.txt"
  if [ "$2" != 0 ]; then
    FAILS+=("$1 (rc $2)"); echo "!!! FAILED: $1 (rc $2, ${3}s)"
    [ -n "${4:-}" ] && [ -f "$4" ] && tail -5 "$4" | cut -c1-300 | sed 's/^/!!!   /'
  fi
  return 0
}
DRY=${DRY_RUN:-}
if [ -n "$DRY" ]; then
  export JAX_PLATFORMS=cpu PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
  PY=${PY:-python3}; VIDEO_EXT=${VIDEO_EXT:-gif}; echo "dry run on $(uname -n): CPU" > "$B_DIR/device.txt"
  TIMEOUT_SCALE=${TIMEOUT_SCALE:-4}  # a CPU shared with other work compiles slowly
else
  PY=python3
  . eval/gpu_setup.sh; rc=$?; record setup $rc 0
  [ $rc = 0 ] || { echo "!!! setup failed: nothing else can run"; exit 1; }
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$B_DIR/device.txt"
fi
STAGES=${STAGES:-bench policies render train post}
has_stage() { [[ " $STAGES " == *" $1 "* ]]; }
pack() {  # archive name, dir, path, tar options...: a tar.gz under $OUT, loud when over the 16 MiB
  local name=$1 dir=$2 path=$3; shift 3  # that one file may bring back
  tar czf "$OUT/$name.tmp" "$@" -C "$dir" "$path" && mv "$OUT/$name.tmp" "$OUT/$name"
  local size; size=$(stat -c %s "$OUT/$name" 2>/dev/null || echo 0)
  [ "$size" -le $((16 * 1024 * 1024)) ] || record "pack-$name-over-16MiB" 1 0
}
pack_bench() { pack bench.tgz "$B_DIR" .; }
pack_runs() { pack runs.tgz "$(dirname "$R")" "$(basename "$R")" --exclude=checkpoints --exclude=tb --exclude=exports --exclude=videos; }
timed() {  # stage name, timeout (s, times TIMEOUT_SCALE), log, command...: in the foreground, rc recorded
  local name=$1 limit=$(( $2 * ${TIMEOUT_SCALE:-1} )) log=$3 t; shift 3; t=$(date +%s); stamp "$name"
  timeout "$limit" "$@" > "$log" 2>&1; local rc=$?
  tail -"${TAIL:-20}" "$log"; record "$name" $rc $(( $(date +%s) - t )) "$log"
}
JOBS=(); JOB_NAMES=(); JOB_LOGS=(); JOB_T=()
bg() {  # name, log, command...: run in the background (collected by reap)
  local name=$1 log=$2; shift 2
  "$@" > "$log" 2>&1 &
  JOBS+=($!); JOB_NAMES+=("$name"); JOB_LOGS+=("$log"); JOB_T+=("$(date +%s)")
}
reap() {
  local i rc
  for i in "${!JOBS[@]}"; do
    wait "${JOBS[$i]}"; rc=$?
    record "${JOB_NAMES[$i]}" $rc $(( $(date +%s) - JOB_T[i] )) "${JOB_LOGS[$i]}"
  done
  JOBS=(); JOB_NAMES=(); JOB_LOGS=(); JOB_T=()
}

# --- benchmarks, each alone on the GPU -----------------------------------------------------------
if [ -n "$DRY" ]; then
  BENCH_ARGS="--only ${BENCH_ONLY:-3} --batch 8 --steps 1 --cpu-steps 10"  # batch 8: the compile, not a run of 1,024
  POLICY_ARGS="--methods magic --envs 8 --warmup 0 --repeats 1"
  RENDER_ARGS="--frames 2 --width 64 --height 48 --cameras top"
else
  BENCH_ARGS="--budget ${BENCH_BUDGET:-100} --steps 30 --cpu-steps 500 ${BENCH_ONLY:+--only $BENCH_ONLY}"
  POLICY_ARGS="--methods ${POLICY_METHODS:-magic gacomm tarmac commnet} --repeats 5"
  RENDER_ARGS="--frames 60"
fi
if has_stage bench; then
  rm -f "$B_DIR/bench.jsonl"
  # shellcheck disable=SC2086
  timed bench "${BENCH_TIMEOUT:-200}" "$B_DIR/bench.log" "$PY" eval/gpu_bench.py --out "$B_DIR/bench.jsonl" $BENCH_ARGS
  # A row that failed is a failed stage, whatever gpu_bench.py's exit code says.
  n_err=$(grep -c '"error"' "$B_DIR/bench.jsonl" 2>/dev/null); n_ok=$(grep -vc '"error"' "$B_DIR/bench.jsonl" 2>/dev/null)
  [ "${n_err:-0}" = 0 ] && [ "${n_ok:-0}" -gt 0 ] || record bench-rows 1 0 "$B_DIR/bench.jsonl"
  pack_bench
fi
if has_stage policies; then
  # shellcheck disable=SC2086
  timed policies 120 "$B_DIR/policies.log" "$PY" eval/bench_policies.py $POLICY_ARGS --json "$B_DIR/policies.json"
  pack_bench
fi
if has_stage render; then
  # shellcheck disable=SC2086
  TAIL=3 timed render 90 "$B_DIR/render.log" env MUJOCO_GL=egl "$PY" eval/bench_render.py --no-bare --json $RENDER_ARGS
  tail -1 "$B_DIR/render.log" > "$B_DIR/render.json"; pack_bench
fi

# --- trainings, launched together ---------------------------------------------------------------
if [ -n "$DRY" ]; then
  # One run of each kind: a robot task (MJX), grid predator-prey, traffic junction.
  ONLY=${ONLY:-soccer-magic pp-magic-s0 tj-easy-magic-s0}
  SIZE=(--num-envs 4 --rollout-len 4 --total-steps 16 --train-override updates_per_chunk=1 checkpoint_every=1 log_every=1)
  ROBOT_SIZE=(--task-override max_steps=6); E=${EVAL_EPISODES:-4}; VIDEO=(--episodes 1 --width 64 --height 48)
  MODE=(--mode stochastic)
else
  ONLY=${ONLY:-}; SIZE=(--time-budget "${TRAIN_BUDGET:-210}"); ROBOT_SIZE=()
  E=${EVAL_EPISODES:-1000}; VIDEO=(--episodes 4 --width 480 --height 360); MODE=(--mode both)
fi
want() { [ -z "$ONLY" ] || [[ " $ONLY " == *" $1 "* ]]; }
launch() {  # name, recipe args...
  local name=$1; shift; want "$name" || return 0
  local extra=(); [[ "$name" == soccer-* || "$name" == pursuit-* ]] && extra=("${ROBOT_SIZE[@]}")
  bg "train-$name" "$R/$name.log" "$PY" -m magic_mj.cli train --out "$R/$name" --no-progress "$@" "${SIZE[@]}" "${extra[@]}"
}
optin() { [ -n "$ONLY" ] && launch "$@"; return 0; }  # runs only when ONLY names them
if has_stage train; then
  stamp train
  launch soccer-magic --config train/soccer-3v2-magic-ppo.toml
  launch soccer-nocomm --config train/soccer-3v2-nocomm-ppo.toml
  launch soccer-magic-dr --config train/soccer-3v2-magic-ppo-dr.toml
  launch pursuit-magic --config train/pursuit-5-magic-ppo.toml
  launch pursuit-nocomm --config train/pursuit-5-nocomm-ppo.toml
  for s in 0 1 2; do launch pp-magic-s$s --config train/grid-pp-medium-magic.toml --seed $s; done
  launch pp-tarmac-s0 --config train/grid-pp-medium-tarmac.toml
  launch pp-gacomm-s0 --config train/grid-pp-medium-gacomm.toml
  launch pph-magic-s0 --config train/grid-pp-hard-magic.toml
  launch tj-easy-magic-s0 --config train/grid-tj-easy-magic.toml
  # Opt-in (name them in ONLY; too many for one call beside the defaults): the other Table 3.1
  # seeds and methods, and Table 3.2 (traffic junction) at every level.
  for s in 0 1 2; do
    for m in commnet ic3net tarmac gacomm; do [ "$s$m" = 0tarmac ] || [ "$s$m" = 0gacomm ] || optin pp-$m-s$s --config train/grid-pp-medium-$m.toml --seed $s; done
    for lv in easy medium hard; do for m in magic commnet ic3net tarmac gacomm; do
      [ "$lv$m$s" = easymagic0 ] || optin tj-$lv-$m-s$s --config train/grid-tj-$lv-$m.toml --seed $s
    done; done
  done
  # --- Chapter 4 (issue 14): multi-task MAGIC across team sizes; opt-in, by name in ONLY -----------
  # `magic-mj train-multitask` runs (want/bg as launch, which runs `train`): MT-MAGIC, Meta-MAGIC and
  # MT-TarMAC-IC3Net on grid PP 10x10 with 4/5/6 agents (Table 4.2(a)) and on soccer 2v2/3v2/3v3
  # (Table 4.1 analogue), each then tested zero-shot on its recipe's unseen team sizes (Tables
  # 4.3/4.4, Figures 4.3/4.4: 3 and 8 agents; 2v3 and 4v3); MT-MAGIC's all-tasks-in-one-batch mode
  # beside the in-turn one (same seed and budget: does it learn the same in less wall time?);
  # Table 4.5(b): MAGIC from scratch on 3 and 8 agents, and fine-tuning from the same call's MT-MAGIC
  # run once it has finished. Runs land in $R/ch4/ (no recipe.json: the post stage's exports skip
  # them); tables: python eval/table_4_{1..5}.py --runs "$R/ch4". E.g.
  #   ONLY="ch4-mt-magic-pp10-s0 ch4-meta-magic-pp10-s0 ch4-mt-tarmac-pp10-s0" bash eval/gpu_call_all.sh
  if [ -n "$DRY" ]; then
    CH4_SIZE=(--total-steps 96 --train-override num_envs=2 rollout_len=4 updates_per_chunk=1 checkpoint_every=1)
    CH4_ZS=(--batches 2 --episodes 2)
  else
    CH4_SIZE=(--time-budget "${TRAIN_BUDGET:-210}"); CH4_ZS=(--batches 100 --episodes 10)
  fi
  ch4_job() {  # out, recipe, train-multitask args...: train, then the zero-shot test if it names unseen tasks
    local out=$1 recipe=$2; shift 2
    "$PY" -m magic_mj.cli train-multitask --config "$recipe" --out "$out" --no-progress "$@" "${CH4_SIZE[@]}" || return $?
    grep -q '^\[\[unseen\]\]' "$recipe" || return 0
    "$PY" -m magic_mj.cli zeroshot --run "$out" "${CH4_ZS[@]}"
  }
  ch4_ft_job() {  # out, source run, recipe, args...: fine-tune once the source run has its summary
    local out=$1 src=$2 waited=0; shift 2
    while [ ! -f "$src/summary.json" ] && [ $waited -lt "${CH4_WAIT:-7200}" ]; do sleep 10; waited=$((waited + 10)); done
    [ -f "$src/summary.json" ] || { echo "no finished run at $src to fine-tune from"; return 1; }
    ch4_job "$out" "$@" --init-from "$src"
  }
  ch4() { local name=$1; shift; [ -n "$ONLY" ] && want "$name" || return 0; bg "train-$name" "$R/$name.log" "$@"; }
  C4=$R/ch4; mkdir -p "$C4"
  for s in 0 1 2; do
    for m in mt-magic meta-magic mt-tarmac; do
      ch4 ch4-$m-pp10-s$s ch4_job "$C4/ch4-$m-pp10-s$s" train/$m-pp10-456.toml --seed $s
      ch4 ch4-$m-soccer-s$s ch4_job "$C4/ch4-$m-soccer-s$s" train/$m-soccer-3set.toml --seed $s
    done
    ch4 ch4-mt-magic-pp10-onebatch-s$s ch4_job "$C4/ch4-mt-magic-pp10-onebatch-s$s" train/mt-magic-pp10-456.toml --seed $s --batching one_batch
    for n in 3 8; do
      ch4 ch4-scratch-pp10-$n-s$s ch4_job "$C4/ch4-scratch-pp10-$n-s$s" train/mt-scratch-pp10-$n.toml --seed $s
      ch4 ch4-ft-pp10-$n-s$s ch4_ft_job "$C4/ch4-ft-pp10-$n-s$s" "$C4/ch4-mt-magic-pp10-s$s" train/mt-ft-pp10-$n.toml --seed $s
    done
  done
  reap
  for f in "$R"/*.log; do echo "== $(basename "$f"): $(tail -1 "$f" | cut -c1-300)"; done
  pack_runs
fi

# --- evaluations, baselines, exports and videos, in parallel --------------------------------------
trained() { [ -f "$R/$1/summary.json" ] || [ -n "$(ls -A "$R/$1/checkpoints" 2>/dev/null)" ]; }
ev() {  # name, eval args...
  local name=$1; shift
  bg "eval-$name" "$R/eval-$name.err" "$PY" -m magic_mj.cli eval --episodes "$E" --batch "$E" --out "$R/eval-$name.json" "$@"
}
if has_stage post; then
  stamp post
  for n in soccer-magic soccer-nocomm soccer-magic-dr; do trained $n && ev $n --run "$R/$n" "${MODE[@]}"; done
  for n in pursuit-magic pursuit-nocomm; do trained $n && ev $n --run "$R/$n" --mode stochastic; done
  if [ -z "$ONLY" ] || [ -n "${BASELINES:-}" ]; then
    for t in soccer-3v2 pursuit-5 pursuit-10; do for p in random scripted; do ev "$t-$p" --policy $p --task $t; done; done
  fi
  for n in soccer-magic soccer-nocomm pursuit-magic pursuit-nocomm; do
    trained $n && bg "video-$n" "$R/video-$n.log" env MUJOCO_GL=egl "$PY" -m magic_mj.cli render --run "$R/$n" "${VIDEO[@]}" --out "$V_DIR/$n.$VIDEO_EXT"
  done
  for d in "$R"/*/; do
    n=$(basename "$d"); trained "$n" || continue
    bg "export-$n" "$R/export-$n.log" "$PY" -c "import sys; from magic_mj import runs; runs.export_policy(sys.argv[1], sys.argv[2])" "$R/$n" "$R/exports/$n"
  done
  reap
  pack_runs
  # Robot-task and grid policies apart: each archive must stay under the 16 MiB a file brings back.
  [ -n "$(ls -d "$R"/exports/soccer-* "$R"/exports/pursuit-* 2>/dev/null)" ] && pack policies-robot.tgz "$R" exports --exclude='p*-s[0-9]' --exclude='tj-*'
  [ -n "$(ls -d "$R"/exports/*-s[0-9] 2>/dev/null)" ] && pack policies-grid.tgz "$R" exports --exclude='soccer-*' --exclude='pursuit-*'
  pack videos.tgz "$R" videos
fi

stamp done; ls -la "$OUT"
echo "== summary: $(wc -l < "$OUT/status.txt") stages and runs, ${#FAILS[@]} failed"
if [ ${#FAILS[@]} -gt 0 ]; then
  printf '!!! FAILED: %s\n' "${FAILS[@]}"; echo "FAILED: ${FAILS[*]}" >> "$OUT/status.txt"; exit 1
fi
echo "all stages passed" | tee -a "$OUT/status.txt"
