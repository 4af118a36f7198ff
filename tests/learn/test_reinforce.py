"""The reference's REINFORCE loss: value, normalisation, truncated BPTT, gate scoring, RMSprop."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from magic_mj.learn import returns as returns_lib
from magic_mj.learn import rollout as R
from magic_mj.learn.reinforce import reinforce_loss
from magic_mj.learn.train import TrainConfig, make_optimizer
from magic_mj.tasks.toy import ToyComm
from tests.learn.toy_policy import ToyPolicy

NUM_ENVS, STEPS, GAP = 3, 10, 3


@pytest.fixture(scope="module")
def batch():
    env = ToyComm(n_agents=3, max_steps=6, min_agents=2)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    params = policy.init(jax.random.key(0), env.n_agents)
    state = jax.jit(lambda k: R.init_rollout_state(env, policy, k, NUM_ENVS))(jax.random.key(1))
    _, traj = jax.jit(lambda p, s, k: R.rollout(env, policy, p, s, k, STEPS))(
        params, state, jax.random.key(2)
    )
    return env, policy, params, traj


def test_loss_is_the_reference_sum_over_env_steps(batch):
    env, policy, params, traj = batch
    kw = dict(value_coeff=0.3, entropy_coef=0.05, detach_gap=GAP)
    loss, metrics = jax.jit(lambda p: reinforce_loss(p, policy, env.action_spec, traj, **kw))(params)
    out = R.replay(policy, env.action_spec, params, traj, detach_gap=GAP)
    ret, _ = returns_lib.mc_returns(traj.reward, traj.terminated, traj.truncated, traj.alive, traj.last_value)
    w = np.asarray(traj.alive, np.float64)
    adv = np.asarray(ret) - np.asarray(out.value)
    total = (
        (w * -adv * np.asarray(out.log_prob)).sum()
        + 0.3 * (w * (np.asarray(out.value) - np.asarray(ret)) ** 2).sum()
        - 0.05 * (w * np.asarray(out.entropy)).sum()
    )
    # Divided by env steps (T * B), not by agent-steps or episodes.
    assert float(loss) == pytest.approx(total / (STEPS * NUM_ENVS), rel=1e-5)
    assert float(metrics["value_loss"]) == pytest.approx(
        (w * (np.asarray(out.value) - np.asarray(ret)) ** 2).sum() / (STEPS * NUM_ENVS), rel=1e-5
    )
    assert w.sum() < w.size, "padding agents should be present to exercise the alive mask"


def test_mask_cut_drops_the_unfinished_tail(batch):
    env, policy, params, traj = batch
    full = reinforce_loss(params, policy, env.action_spec, traj, detach_gap=GAP, cut="bootstrap")[1]
    masked = reinforce_loss(params, policy, env.action_spec, traj, detach_gap=GAP, cut="mask")[1]
    assert np.isfinite(float(masked["loss"])) and float(masked["value_loss"]) != float(full["value_loss"])


def test_gradients_stop_at_detach_points_and_episode_starts(batch):
    env, policy, params, traj = batch

    def logp_at(obs, t, b):
        out = R.replay(policy, env.action_spec, params, traj.replace(obs=obs), detach_gap=GAP)
        return out.log_prob[t, b].sum()

    ep = np.asarray(traj.ep_step)
    episode = np.cumsum(np.asarray(traj.ep_step == 0), axis=0)  # episode id per env
    checked_blocked = checked_open = 0
    grad_fn = jax.jit(jax.grad(logp_at))
    for t, b in [(STEPS - 1, 0), (STEPS - 1, 1), (6, 2), (4, 0)]:
        g = grad_fn(traj.obs, t, b)
        reach = np.abs(np.asarray(g)).sum((2, 3))  # [T, B]
        for s in range(STEPS):
            for e in range(NUM_ENVS):
                connected = (
                    e == b
                    and s <= t
                    and episode[s, e] == episode[t, e]
                    and ep[s, e] // GAP == ep[t, e] // GAP
                )
                if connected:
                    assert reach[s, e] > 0, (t, b, s, e)
                    checked_open += s < t
                else:
                    assert reach[s, e] == 0, (t, b, s, e)
                    checked_blocked += e == b and s < t
    assert checked_open > 0 and checked_blocked > 0


def test_gate_log_prob_is_scored(batch):
    env, policy, params, traj = batch
    grad = jax.jit(jax.grad(lambda p: reinforce_loss(p, policy, env.action_spec, traj, detach_gap=GAP)[0]))(
        params
    )
    assert float(jnp.abs(grad["gate"]["w"]).sum()) > 0  # the gate only learns through comm_logp

    ungated = ToyPolicy(env.obs_size, env.action_spec, hidden=8, gated=False)
    grad = jax.jit(jax.grad(lambda p: reinforce_loss(p, ungated, env.action_spec, traj, detach_gap=GAP)[0]))(
        params
    )
    assert float(jnp.abs(grad["gate"]["w"]).sum()) == 0


def test_rmsprop_matches_pytorch():
    # torch.optim.RMSprop(alpha=0.97, eps=1e-6): v = a v + (1 - a) g^2; p -= lr g / (sqrt(v) + eps).
    tx = make_optimizer(TrainConfig(lr=0.01))
    p = {"w": jnp.array([1.0, -2.0, 0.5])}
    state = tx.init(p)
    v = np.zeros(3)
    want = np.array(p["w"], np.float64)
    for g in (np.array([0.1, -0.3, 2.0]), np.array([-0.2, 0.0, 1.0])):
        updates, state = tx.update({"w": jnp.asarray(g, jnp.float32)}, state, p)
        p = optax.apply_updates(p, updates)
        v = 0.97 * v + 0.03 * g**2
        want = want - 0.01 * g / (np.sqrt(v) + 1e-6)
    np.testing.assert_allclose(p["w"], want, rtol=1e-5)


def test_grad_clipping_is_opt_in():
    g = {"w": jnp.array([30.0, 40.0])}  # global norm 50
    p = {"w": jnp.zeros(2)}

    def seen_grad_norm(clip):
        tx = make_optimizer(TrainConfig(optimizer="adam", max_grad_norm=clip))
        _, state = tx.update(g, tx.init(p), p)
        is_adam = lambda x: isinstance(x, optax.ScaleByAdamState)  # noqa: E731
        (adam,) = [x for x in jax.tree.leaves(state, is_leaf=is_adam) if is_adam(x)]
        return float(optax.tree.norm(adam.mu)) / (1 - 0.9)  # Adam's first moment after one step

    assert seen_grad_norm(None) == pytest.approx(50.0, rel=1e-5)
    assert seen_grad_norm(1.0) == pytest.approx(1.0, rel=1e-5)
