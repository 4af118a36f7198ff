"""Data-parallel training: the 4-device update equals the 1-device update on the same global batch.

Runs in a subprocess, because the 4 virtual CPU devices must be requested (XLA_FLAGS) before JAX
starts, and the test process's JAX has already started.
"""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from magic_mj.tasks.toy import make_env
    from magic_mj.learn.train import TrainConfig, make_train, place_on_devices
    from magic_mj.learn import distributed
    sys_path = None
    from tests.learn.toy_policy import ToyPolicy
    assert jax.device_count() == 4, jax.devices()
    env = make_env("toy-comm")
    policy = ToyPolicy(obs_size=env.obs_size, action_spec=env.action_spec)
    for learner in LEARNERS:
        cfg = TrainConfig.for_learner(learner, num_envs=8, rollout_len=6, total_steps=96, num_devices=1)
        fns = make_train(cfg, env, policy)
        state = jax.jit(fns.init)(jax.random.key(0))
        update = jax.jit(fns.update)
        one, _ = update(state)
        cfg4 = TrainConfig.for_learner(learner, num_envs=8, rollout_len=6, total_steps=96, num_devices=4)
        four, _ = update(place_on_devices(cfg4, state))
        leaf = jax.tree.leaves(four.rollout)[0]
        assert len(leaf.sharding.device_set) == 4, leaf.sharding
        a, b = jax.tree.leaves(one.params), jax.tree.leaves(four.params)
        err = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(a, b))
        moved = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(a, jax.tree.leaves(state.params)))
        assert moved > 1e-6, "the update did not change the parameters"
        assert err < 1e-5, (learner, err)
        print(learner, "max |1-device - 4-device| =", err, "update size", moved)
    try:
        distributed.shard_train_state(state, distributed.make_mesh(jax.devices()[:3]), (8,))
    except ValueError as e:
        print("uneven:", e)
    else:
        raise AssertionError("an uneven split must be refused")
    """
)


def four_devices(learners):
    env = dict(
        os.environ,
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
    )
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    head = f"from magic_mj.platform import pin_single_core_on_cpu_hosts as p; p()\nLEARNERS = {learners!r}\n"
    proc = subprocess.run([sys.executable, "-c", head + SCRIPT], env=env, cwd=root, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert all(f"{learner} max" in proc.stdout for learner in learners) and "uneven:" in proc.stdout


def test_four_devices_give_the_one_device_update():
    four_devices(("reinforce",))


@pytest.mark.slow
def test_four_devices_give_the_one_device_ppo_update():
    four_devices(("ppo",))


def test_only_the_writer_process_writes_logs(tmp_path):
    """A process other than process 0 of a multi-host run keeps its rows for the summary but
    writes no metrics.csv, TensorBoard file or plot (the writer's files are not raced)."""
    from magic_mj.learn.logger import RunLogger

    rows = [{"update": float(u), "env_steps": 100.0 * u, "time_s": 1.0 * u, "return": -1.0} for u in (1, 2)]
    quiet = RunLogger(tmp_path / "other", 0, 100, write=False)
    (tmp_path / "other").mkdir()
    for r in rows:
        quiet.log(r)
    quiet.flush(), quiet.plot(), quiet.close()
    assert quiet.rows == rows and list((tmp_path / "other").iterdir()) == []
    loud = RunLogger(tmp_path, 0, 100)
    for r in rows:
        loud.log(r)
    assert loud.plot() is not None
    loud.close()
    assert (tmp_path / "metrics.csv").read_text().count("\n") == 3 and (tmp_path / "tb").is_dir()
