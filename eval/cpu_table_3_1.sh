#!/usr/bin/env bash
# Thesis Table 3.1 (MAGIC, 5 predators on 10x10, train/grid-pp-medium-magic.toml: the reference's
# whole-episode Monte-Carlo REINFORCE) on one CPU core: SEEDS one at a time, each stopped at STEPS
# env steps (rounded up to whole updates) or by --time-budget BUDGET seconds of training wall
# clock (counted across resumes), whichever comes first, then the table.
#   nohup setsid bash eval/cpu_table_3_1.sh > runs/t31.log 2>&1 < /dev/null &
#   (RUNS=runs SEEDS="0 1 2" STEPS=20000000 BUDGET=9000 CORE=1 OUT=runs/t31-table_3_1 TABLE=1 REV=)
# Resumable: re-run the same command. A seed whose run directory holds summary.json is done (delete
# it to give the seed more time with a larger BUDGET); any other seed continues from its latest
# checkpoint (`--resume` only where its recipe.json exists: it refuses a directory without a run). Each seed logs to $RUNS/t31-s<seed>.log.
# REV=<commit> runs every seed on that commit's code (exported once with `git archive` to
# $RUNS/t31-code-<commit>, first on PYTHONPATH), so seeds started hours apart run the same code
# whatever happens to the working tree meanwhile.
set -u
{  # parsed whole before it runs, so editing this file cannot disturb a running driver
cd "$(dirname "$0")/.."
RUNS=${RUNS:-runs}; SEEDS=${SEEDS:-0 1 2}; STEPS=${STEPS:-20000000}; BUDGET=${BUDGET:-9000}; CORE=${CORE:-1}
OUT=${OUT:-$RUNS/t31-table_3_1}; PY=${PY:-$PWD/.venv/bin/python}; SRC=.
mkdir -p "$RUNS"; RUNS=$(cd "$RUNS" && pwd); OUT=$(realpath -m "$OUT")
if [ -n "${REV:-}" ]; then
  SRC="$RUNS/t31-code-$REV"
  [ -d "$SRC" ] || { mkdir -p "$SRC.tmp" && git archive "$REV" | tar -x -C "$SRC.tmp" && mv "$SRC.tmp" "$SRC"; } || exit 1
  export PYTHONPATH="$SRC${PYTHONPATH:+:$PYTHONPATH}"
fi
cd "$SRC"  # python -m imports the package from the current directory first
echo "$(date -Is) code: $($PY -c 'import magic_mj; print(magic_mj.__file__)' 2>/dev/null)"
dirs=()
for s in $SEEDS; do
  d="$RUNS/t31-s$s"; dirs+=("$d")
  if [ -f "$d/summary.json" ]; then echo "$(date -Is) seed $s: done ($d/summary.json)"; continue; fi
  echo "$(date -Is) seed $s: training in $d (log $d.log)"
  flag=""; [ -f "$d/recipe.json" ] && flag="--resume"  # --resume refuses a directory without a run
  taskset -c "$CORE" $PY -m magic_mj.cli train --config train/grid-pp-medium-magic.toml --seed "$s" --out "$d" \
    --total-steps "$STEPS" --time-budget "$BUDGET" $flag --no-progress >> "$d.log" 2>&1 \
    || { echo "$(date -Is) seed $s: train failed: $(tail -1 "$d.log")"; exit 1; }
done
[ "${TABLE:-1}" = 0 ] || taskset -c "$CORE" $PY eval/table_pp.py --runs "${dirs[@]}" --out "$OUT"
echo "$(date -Is) all seeds done"
exit
}
