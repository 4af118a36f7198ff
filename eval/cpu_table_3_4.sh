#!/usr/bin/env bash
# Table 3.4 (communication efficiency, PP 5x5 with 3 predators) on one CPU core: the five methods
# x SEEDS seeds of train/grid-pp-easy-*.toml, each stopped at STEPS env steps, then the table.
#   bash eval/cpu_table_3_4.sh   (RUNS=runs/easy STEPS=1000000 SEEDS="0 1 2" METHODS="magic ..." CORE=1)
# TABLE=0 skips the table at the end.
RUNS=${RUNS:-runs/easy}; STEPS=${STEPS:-1000000}; SEEDS=${SEEDS:-0 1 2}; CORE=${CORE:-1}
MJ=${MJ:-magic-mj}; PY=${PY:-python3}
export MAGIC_MJ_ALL_CORES=1   # one process per core, pinned below
mkdir -p "$RUNS"
for s in $SEEDS; do for m in ${METHODS:-magic commnet ic3net tarmac gacomm}; do
  d="$RUNS/$m-s$s"; flag=""; [ -f "$d/recipe.json" ] && flag="--resume"
  taskset -c "$CORE" $MJ train --config "train/grid-pp-easy-$m.toml" --seed "$s" --total-steps "$STEPS" \
    --out "$d" $flag --no-progress > "$d.log" 2>&1 || echo "train $d failed: $(tail -1 "$d.log")"
done; done
[ "${TABLE:-1}" = 0 ] || taskset -c "$CORE" $PY eval/table_comm_efficiency.py --runs "$RUNS" --episodes ${EPISODES:-1000} --out docs/results/table_3_4
