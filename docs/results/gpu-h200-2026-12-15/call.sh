. eval/gpu_setup.sh || exit 1
R=/tmp/runs; mkdir -p $R
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/device.txt
T0=$(date +%s); st() { echo "[$(( $(date +%s) - T0 ))s] $*"; }
st bench
timeout 100 python3 eval/gpu_bench.py --out $OUT/bench.jsonl --budget 60 --steps 30 --cpu-steps 300 --only 0,1,2,3,4,5,7 2>&1 | grep -v warp | tail -12
st t31
for s in 0 1 2; do timeout 300 python3 -m magic_mj.cli train --config train/grid-pp-medium-magic.toml --seed $s --num-envs 200 --rollout-len 40 --total-steps 20000000 --time-budget 230 --no-progress --out $R/t31g-s$s > $R/t31g-s$s.log 2>&1 & done
sleep 60; tail -2 $R/t31g-s0.log | cut -c1-300; wait
st done
for s in 0 1 2; do tail -2 $R/t31g-s$s.log | cut -c1-400; done
tar czf $OUT/t31g.tgz -C $R --exclude=checkpoints --exclude=tb .
ls -la $OUT
