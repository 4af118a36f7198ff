"""Recurrent PPO: exact ratio 1 at the rollout's params, clipping, minibatching over envs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from magic_mj.learn import returns as returns_lib
from magic_mj.learn import rollout as R
from magic_mj.learn.ppo import PPOConfig, ppo_loss, ppo_update
from magic_mj.learn.train import TrainConfig
from magic_mj.tasks.toy import ToyComm
from tests.learn.toy_policy import ToyPolicy

NUM_ENVS, STEPS = 4, 8


@pytest.fixture(scope="module")
def batch():
    env = ToyComm(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    params = policy.init(jax.random.key(0), env.n_agents)
    state = jax.jit(lambda k: R.init_rollout_state(env, policy, k, NUM_ENVS))(jax.random.key(1))
    _, traj = jax.jit(lambda p, s, k: R.rollout(env, policy, p, s, k, STEPS, bootstrap_truncation=True))(
        params, state, jax.random.key(2)
    )
    adv, targets, valid = returns_lib.gae(
        traj.reward,
        traj.value,
        traj.terminated,
        traj.truncated,
        traj.last_value,
        trunc_value=traj.trunc_value,
    )
    return env, policy, params, traj, (adv, targets, valid)


def _loss_fn(policy, spec, config):
    kw = dict(config=config, value_coeff=0.5, entropy_coef=0.01, detach_gap=10)
    return jax.jit(lambda p, traj, a, t, v: ppo_loss(p, policy, spec, traj, a, t, v, **kw))


def test_ratio_is_exactly_one_at_rollout_params(batch):
    env, policy, params, traj, (adv, targets, valid) = batch
    _, m = _loss_fn(policy, env.action_spec, PPOConfig())(params, traj, adv, targets, valid)
    assert abs(float(m["approx_kl"])) < 1e-6 and float(m["clip_frac"]) == 0.0
    # A sub-batch of envs replays on its own: minibatches keep whole sequences.
    idx = jnp.array([2, 0])
    _, m = _loss_fn(policy, env.action_spec, PPOConfig())(
        params, traj.take_envs(idx), adv[:, idx], targets[:, idx], valid[:, idx]
    )
    assert abs(float(m["approx_kl"])) < 1e-6


def test_value_clipping_only_raises_the_value_loss(batch):
    env, policy, params, traj, (adv, targets, valid) = batch
    # Move V towards the (negative) targets: the clipped value stays near the old, worse one.
    moved = {**params, "v": {"w": params["v"]["w"], "b": params["v"]["b"] + float(targets.mean())}}
    plain = _loss_fn(policy, env.action_spec, PPOConfig())(moved, traj, adv, targets, valid)[1]
    clipped = _loss_fn(policy, env.action_spec, PPOConfig(value_clip_eps=0.01))(
        moved, traj, adv, targets, valid
    )[1]
    assert float(clipped["value_loss"]) > float(plain["value_loss"])
    assert float(clipped["action_loss"]) == pytest.approx(float(plain["action_loss"]))


def test_update_moves_params_and_reports_finite_metrics(batch):
    env, policy, params, traj, _ = batch
    opt = optax.adam(1e-2)
    cfg = PPOConfig(epochs=2, num_minibatches=2)
    update = jax.jit(
        lambda p, o, tr, k: ppo_update(
            p,
            o,
            tr,
            k,
            policy=policy,
            spec=env.action_spec,
            optimizer=opt,
            config=cfg,
            gamma=0.99,
            value_coeff=0.5,
            entropy_coef=0.01,
            detach_gap=10,
        )  # fmt: skip
    )
    new, _, m = update(params, opt.init(params), traj, jax.random.key(5))
    assert all(np.isfinite(float(v)) for v in m.values())
    assert float(m["approx_kl"]) > 0  # later minibatches see moved params
    delta = jax.tree.leaves(jax.tree.map(lambda a, b: jnp.abs(a - b).max(), new, params))
    assert max(float(d) for d in delta) > 0


def test_config_checks():
    with pytest.raises(ValueError, match="divisible"):
        TrainConfig(learner="ppo", num_envs=6, ppo=PPOConfig(num_minibatches=4))
    with pytest.raises(ValueError, match="clip_eps"):
        PPOConfig(clip_eps=0.0)
    cfg = TrainConfig.for_learner("ppo")
    # Time-outs bootstrap rather than count as terminal; Adam by default.
    assert cfg.resolved_truncation == "bootstrap" and cfg.resolved_optimizer == "adam"
    assert dataclasses.replace(cfg, truncation="drop").resolved_truncation == "drop"
