#!/usr/bin/env bash
# Issue 18's Robotarium measurement: the shipped soccer-3v2 MAGIC policy and a trained pursuit-5
# MAGIC policy, exported (`magic-mj export-robotarium --stochastic`, actions sampled as trained) and
# run in the Robotarium simulator (now V2; the committed rows were measured in V1) next to magic_mj's MJX evaluation (`magic-mj
# robotarium-check`), EPISODES episodes each, with the barrier filter off and on; then the table.
#   EPISODES=100 OUT=docs/results/robotarium bash eval/robotarium_table.sh
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-100}; OUT=${OUT:-docs/results/robotarium}; WORK=${WORK:-runs/robotarium}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT" "$WORK"
declare -A POLICIES=([soccer-3v2-magic]=magic_mj/pretrained/soccer-3v2-magic [pursuit-5-magic]=docs/results/robotarium/pursuit-5-magic-policy)
for name in soccer-3v2-magic pursuit-5-magic; do
  [ -f "$WORK/$name/experiment_config.py" ] || "$PY" -m magic_mj.cli export-robotarium --run "${POLICIES[$name]}" --out "$WORK/$name" --stochastic
  for b in off on; do
    f="$OUT/$name-barrier-$b.json"
    [ -f "$f" ] && { echo "== $f exists, kept"; continue; }
    echo "== $name, barrier $b, $EPISODES episodes"
    "$PY" -m magic_mj.cli robotarium-check --export "$WORK/$name" --episodes "$EPISODES" --barrier "$b" --out "$f"
  done
done
"$PY" -m eval.robotarium_table --results "$OUT" --out "$OUT/table"
