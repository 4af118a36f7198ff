#!/usr/bin/env bash
# The peer-learner comparison (docs/results/peer-learner.md) in one device call: JaxMARL's IPPO
# through magic_mj.jaxmarl (eval/peer_ippo.py) against magic_mj's no-comm PPO and MAGIC PPO
# (`magic-mj train` with the recipes' settings at 64 envs), same tasks, env-step budget and seeds.
#
#   run(command="bash eval/peer_device.sh", carry=[".whl", ".whl-peer"])
#   TASKS="pursuit-5" STEPS=150000 SEEDS="0 1" bash eval/peer_device.sh
#
# .whl/: the device kit (bash eval/device_kit.sh). .whl-peer/: the jaxmarl group's wheels the device
# lacks (jaxmarl gymnax distrax tfp-nightly gymnasium farama-notifications gast dm-tree tyro
# docstring_parser typeguard tensorboardX safetensors; cp312, pinned as in pyproject.toml).
# All runs of a task go in parallel on the one GPU; seeds run one after the other (the second
# reuses the first's compiled code). Results (metrics.csv, summary.json of every run, and logs)
# come back as $OUT/peer-results.tgz.
set -uo pipefail
. eval/gpu_setup.sh || exit 1
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl-peer/*.whl || exit 1
export MAGIC_MJ_JAX_CACHE=/tmp/jaxcache
python3 -c "import magic_mj.jaxmarl, jaxmarl, distrax, jax; print('peer_device: jaxmarl', jaxmarl.__version__, jax.devices())" || exit 1
TASKS=${TASKS:-"pursuit-5 soccer-3v2"}
STEPS=${STEPS:-150000}
SEEDS=${SEEDS:-"0 1"}
LIMIT=${LIMIT:-540}
R=/tmp/peer
mkdir -p "$R"

END=$(( $(date +%s) + LIMIT ))
left() { echo $(( END - $(date +%s) > 1 ? END - $(date +%s) : 1 )); }  # seconds to the deadline

ours() {  # task method
  for s in $SEEDS; do
    timeout "$(left)" python3 -m magic_mj.cli train --config "train/$1-$2-ppo.toml" --out "$R/$1-$2-s$s" \
      --num-envs 64 --total-steps "$STEPS" --seed "$s" --no-progress || return 1
  done
}

# Whatever has finished by the deadline comes back even if a run overruns the call.
for t in $TASKS; do
  ours "$t" nocomm > "$R/log-$t-nocomm.txt" 2>&1 &
  ours "$t" magic > "$R/log-$t-magic.txt" 2>&1 &
  timeout "$(left)" python3 eval/peer_ippo.py --recipe "train/$t-nocomm-ppo.toml" --seeds $SEEDS \
    --total-steps "$STEPS" --out "$R/$t-ippo" > "$R/log-$t-ippo.txt" 2>&1 &
done
wait
nvidia-smi --query-gpu=name,memory.used --format=csv,noheader
tail -n 3 "$R"/log-*.txt
tar czf "$OUT/peer-results.tgz" -C "$R" --exclude=checkpoints --exclude=tb .
ls -la "$OUT"
