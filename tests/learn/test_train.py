"""Training end to end on the toy task: it learns, logs everything, vmaps over seeds."""

import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.learn.ppo import PPOConfig
from magic_mj.learn.train import TrainConfig, config_from_dict, config_to_dict, make_train, run_training
from magic_mj.tasks.toy import make_env
from tests.learn.toy_policy import ToyPolicy


def _learn(tmp_path, config, name="toy-comm"):
    env = make_env(name)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=16)
    summary = run_training(config, env, policy, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    return summary, rows


def test_reinforce_learns_to_communicate(tmp_path):
    # The thesis's algorithm (RMSprop, gamma 1, no entropy) on the majority game. Without
    # messages the team is right at once only when all bits agree; the optimum is success 1 at
    # the first step, return 0.
    config = TrainConfig(
        num_envs=16,
        rollout_len=16,
        total_steps=16 * 16 * 40,
        lr=1e-2,
        updates_per_chunk=20,
        checkpoint_every=40,
    )
    summary, rows = _learn(tmp_path, config)
    first = rows[0]
    assert len(rows) == 40 and summary["updates"] == 40 and summary["env_steps"] == 40 * 256
    assert float(first["success"]) < 0.6 and float(first["return"]) < -0.3
    final = summary["final"]  # mean of the last 10 updates
    assert final["success"] > 0.9 and final["return"] > -0.05 and final["steps_taken"] < 1.3
    # Everything the brief asks to log is there, every update.
    for col in ("success", "steps_taken", "return", "density_r0", "gate", "entropy", "loss", "action_loss",
                "value_loss", "env_sps", "agent_sps", "episodes"):  # fmt: skip
        assert col in rows[0], col
    assert all(float(r["env_sps"]) > 0 for r in rows)
    run = tmp_path / "run"
    assert (run / "learning_curves.png").stat().st_size > 1000
    assert list((run / "tb").glob("events.out.tfevents.*"))
    on_disk = json.loads((run / "summary.json").read_text())
    assert on_disk["final"]["success"] == pytest.approx(final["success"])
    assert config_from_dict(json.loads((run / "config.json").read_text())["config"]) == config


@pytest.mark.slow
def test_ppo_learns_too(tmp_path):
    config = TrainConfig.for_learner(
        "ppo", num_envs=16, rollout_len=16, total_steps=16 * 16 * 24, lr=3e-3, updates_per_chunk=12,
        checkpoint_every=24, ppo=PPOConfig(epochs=2, num_minibatches=2),
    )  # fmt: skip
    summary, rows = _learn(tmp_path, config)
    assert float(rows[0]["success"]) < 0.6
    assert summary["final"]["success"] > 0.9
    assert "approx_kl" in rows[0] and "clip_frac" in rows[0]


@pytest.fixture(scope="module")
def vmapped():
    env = make_env("toy-continuous")
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=4)
    config = TrainConfig(num_envs=4, rollout_len=4, total_steps=4 * 4 * 2)
    fns = make_train(config, env, policy)
    return config, fns, jax.jit(jax.vmap(fns.train)), jax.random.split(jax.random.key(0), 2)


def test_vmap_over_seeds(vmapped):
    config, _, train, keys = vmapped
    states, metrics = train(keys)
    assert metrics["loss"].shape == (2, config.num_updates)
    np.testing.assert_array_equal(states.update, [config.num_updates] * 2)
    diff = max(float(jnp.abs(a[0] - a[1]).max()) for a in jax.tree.leaves(states.params))
    assert diff > 1e-3  # the two seeds are different runs
    # Seeds don't leak into each other: swapping them swaps the results, bit for bit.
    swapped, _ = train(keys[::-1])
    for a, b in zip(jax.tree.leaves(states.params), jax.tree.leaves(swapped.params), strict=True):
        np.testing.assert_array_equal(a[::-1], b)


@pytest.mark.slow
def test_vmap_matches_single_runs(vmapped):
    _, fns, train, keys = vmapped
    states, _ = train(keys)
    single, _ = jax.jit(fns.train)(keys[1])
    for a, b in zip(jax.tree.leaves(states.params), jax.tree.leaves(single.params), strict=True):
        np.testing.assert_allclose(a[1], b, rtol=1e-5, atol=1e-6)


def test_config_round_trip_and_validation():
    config = TrainConfig.for_learner("ppo", num_envs=8, ppo=PPOConfig(epochs=3, value_clip_eps=0.2))
    again = config_from_dict(json.loads(json.dumps(config_to_dict(config))))
    assert again == config and isinstance(again.ppo, PPOConfig)
    assert config.lr == 3e-4 and config.max_grad_norm == 0.5  # PPO defaults, overridable
    assert TrainConfig().resolved_optimizer == "rmsprop" and TrainConfig().resolved_truncation == "terminal"
    assert TrainConfig(num_envs=4, rollout_len=10, total_steps=95).num_updates == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.lr = 1.0
    with pytest.raises(ValueError, match="unknown TrainConfig fields"):
        config_from_dict({"learning_rate": 1.0})
    for bad, match in [
        (dict(learner="a2c"), "learner"),
        (dict(num_envs=0), "num_envs"),
        (dict(gamma=1.5), "gamma"),
        (dict(truncation="drop"), "drop"),
        (dict(cut="tail"), "cut"),
        (dict(max_grad_norm=0.0), "max_grad_norm"),
    ]:
        with pytest.raises(ValueError, match=match):
            TrainConfig(**bad)


@pytest.mark.slow
def test_magic_learns_the_toy_task(tmp_path):
    # The real MAGIC policy (PP-medium layout, small hidden size) with the thesis's REINFORCE:
    # its scheduler opens the graph and the team solves the majority game.
    from magic_mj.policies import make_policy

    env = make_env("toy-comm")
    policy = make_policy("magic", obs_size=env.obs_size, action_spec=env.action_spec, hid_size=32)
    config = TrainConfig(
        num_envs=16, rollout_len=16, total_steps=16 * 16 * 60, updates_per_chunk=30, checkpoint_every=60
    )
    summary = run_training(config, env, policy, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "metrics.csv") as f:
        first = next(csv.DictReader(f))
    assert float(first["success"]) < 0.6
    assert summary["final"]["success"] > 0.95
    assert summary["final"]["density_r0"] > float(first["density_r0"]) + 0.2
