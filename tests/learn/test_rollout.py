"""Batched rollout: auto-reset from the pool, carries, counters, records, and exact replay."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.learn import rollout as R
from magic_mj.tasks.toy import ToyContinuous
from tests.learn.toy_policy import ToyPolicy

NUM_ENVS, STEPS, POOL = 4, 12, 16


def _random_links(key, state):
    n = state.alive.shape[0]
    return jax.random.bernoulli(key, 0.7, (n, n)).astype(jnp.float32)


@pytest.fixture(scope="module")
def run():
    # Continuous private values make every reset state unique, so pool gathers can be traced.
    env = ToyContinuous(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    params = policy.init(jax.random.key(0), env.n_agents)
    state0 = R.init_rollout_state(env, policy, jax.random.key(1), NUM_ENVS, POOL)
    state0 = R.refresh_reset_pool(env, state0, jax.random.key(2))

    @jax.jit
    def go(params, state, key):
        return R.rollout(
            env, policy, params, state, key, STEPS, link_mask_fn=_random_links, message_noise=0.3,
            bootstrap_truncation=True,
        )  # fmt: skip

    final, traj = go(params, state0, jax.random.key(3))
    return env, policy, params, state0, final, traj, go


def test_shapes(run):
    env, policy, _, _, _, traj, _ = run
    assert traj.obs.shape == (STEPS, NUM_ENVS, env.n_agents, env.obs_size)
    assert traj.action.shape == (STEPS, NUM_ENVS, env.n_agents, 1)
    assert traj.reward.shape == traj.value.shape == traj.log_prob.shape == (STEPS, NUM_ENVS, env.n_agents)
    assert traj.terminated.shape == traj.truncated.shape == traj.ep_step.shape == (STEPS, NUM_ENVS)
    assert traj.density.shape == (STEPS, NUM_ENVS, policy.n_rounds)
    assert traj.link_mask.shape == (STEPS, NUM_ENVS, env.n_agents, env.n_agents)
    assert traj.policy_key.shape == (STEPS, NUM_ENVS)
    assert traj.last_value.shape == (NUM_ENVS, env.n_agents)


def test_episode_counters_and_resets(run):
    env, _, _, state0, final, traj, _ = run
    done = np.asarray(traj.done)
    ep = np.asarray(traj.ep_step)
    assert done.any() and (ep < env.max_steps).all()
    np.testing.assert_array_equal(ep[0], np.asarray(state0.ep_step))
    np.testing.assert_array_equal(ep[1:], np.where(done[:-1], 0, ep[:-1] + 1))
    np.testing.assert_array_equal(np.asarray(final.ep_step), np.where(done[-1], 0, ep[-1] + 1))
    # Terminated and truncated stay apart: time-outs happen only at the time limit.
    trunc = np.asarray(traj.truncated)
    assert trunc.any() and (ep[trunc] == env.max_steps - 1).all()
    assert not (trunc & np.asarray(traj.terminated)).any()


def test_finished_envs_take_distinct_pool_entries_in_order(run):
    _, _, _, state0, final, traj, _ = run
    done = np.asarray(traj.done)
    pool_x = np.asarray(state0.reset_pool.physics)  # [POOL, A] private values
    nxt = 0
    for t in range(STEPS):
        for b in range(NUM_ENVS):
            if done[t, b]:
                # The reset obs is [x_i, 0]: the private values of pool entry `nxt`.
                seen = (
                    np.asarray(traj.obs[t + 1, b, :, 0])
                    if t + 1 < STEPS
                    else np.asarray(final.env_state.obs[b, :, 0])
                )
                np.testing.assert_allclose(seen, pool_x[nxt % POOL])
                nxt += 1
    assert 0 < nxt <= POOL
    assert int(final.pool_next) == nxt % POOL


def test_pool_wraps_around_when_exhausted(run):
    env, _, params, state0, _, _, go = run
    start = POOL - 3  # only three unused entries left: later resets wrap to the pool's start
    final, traj = go(params, state0.replace(pool_next=jnp.asarray(start, jnp.int32)), jax.random.key(4))
    done = np.asarray(traj.done)
    assert done.sum() > 3
    pool_x = np.asarray(state0.reset_pool.physics)
    nxt = start
    for t in range(STEPS - 1):
        for b in range(NUM_ENVS):
            if done[t, b]:
                np.testing.assert_allclose(np.asarray(traj.obs[t + 1, b, :, 0]), pool_x[nxt % POOL])
                nxt += 1
    assert nxt > POOL


def test_carry_restarts_with_each_episode(run):
    # The toy policy's gate lives in its carry: at an episode's first step it is the initial
    # "all open" (density 1 where links allow), later it is what the agents chose the step before.
    _, _, _, _, _, traj, _ = run
    ep = np.asarray(traj.ep_step)
    link = np.asarray(traj.link_mask) * (1 - np.eye(3))
    gate = np.asarray(traj.comm_action)
    dens = np.asarray(traj.density[..., 0])
    for t in range(STEPS):
        for b in range(NUM_ENVS):
            prev = np.ones(3) if ep[t, b] == 0 else gate[t - 1, b]
            if t == 0 and ep[t, b] != 0:
                continue  # the previous gate is in the initial state, not recorded
            assert dens[t, b] == pytest.approx((link[t, b] * prev[None, :]).sum() / 6)


def test_metrics_recorded_only_where_done(run):
    _, _, _, _, _, traj, _ = run
    done = np.asarray(traj.done)
    steps = np.asarray(traj.metrics["steps_taken"])
    assert (steps[~done] == 0).all()
    np.testing.assert_array_equal(steps[done], np.asarray(traj.ep_step)[done] + 1)
    success = np.asarray(traj.metrics["success"])
    np.testing.assert_array_equal(success[done], np.asarray(traj.terminated)[done])


def test_trunc_value_only_at_time_outs(run):
    _, _, _, _, _, traj, _ = run
    time_out = np.asarray(traj.truncated & ~traj.terminated)
    tv = np.abs(np.asarray(traj.trunc_value)).sum(-1)
    assert (tv[time_out] > 0).all() and (tv[~time_out] == 0).all()


def test_replay_reproduces_rollout_exactly(run):
    env, policy, params, _, _, traj, _ = run
    out = jax.jit(lambda p, tr: R.replay(policy, env.action_spec, p, tr, detach_gap=2, message_noise=0.3))(
        params, traj
    )
    np.testing.assert_allclose(out.log_prob, traj.log_prob, atol=1e-5)
    np.testing.assert_allclose(out.value, traj.value, atol=1e-5)
    # Without the same message noise the values change: the keys really drive the replay.
    other = jax.jit(lambda p, tr: R.replay(policy, env.action_spec, p, tr, detach_gap=2))(params, traj)
    assert np.abs(np.asarray(other.value) - np.asarray(traj.value)).max() > 1e-4


def test_graph_density():
    g = jnp.array([[[1, 1, 0], [0, 1, 1], [1, 0, 1]]], jnp.float32)  # [R=1, 3, 3]
    assert float(R.graph_density(g, jnp.ones(3, bool))[0]) == pytest.approx(3 / 6)  # self-loops don't count
    assert float(R.graph_density(g, jnp.array([True, True, False]))[0]) == pytest.approx(1 / 2)
    assert float(R.graph_density(g, jnp.array([True, False, False]))[0]) == 0.0


def test_no_communication_gives_zero_density():
    env = ToyContinuous(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=4)
    params = policy.init(jax.random.key(0), env.n_agents)
    state = R.init_rollout_state(env, policy, jax.random.key(1), 2)
    _, traj = jax.jit(
        lambda p, s, k: R.rollout(env, policy, p, s, k, 3, link_mask_fn=lambda k, st: jnp.zeros((3, 3)))
    )(params, state, jax.random.key(2))
    assert float(jnp.abs(traj.density).max()) == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("method", ["magic", "commnet", "ic3net", "tarmac", "gacomm"])
def test_real_policies_replay_exactly(method):
    # The learners' premise for every method: same keys and recorded gates -> same graphs,
    # log-probs and values when the stored trajectory is re-run.
    from magic_mj.policies import make_policy
    from magic_mj.tasks.toy import ToyComm

    env = ToyComm(n_agents=4, min_agents=3)
    policy = make_policy(method, obs_size=env.obs_size, action_spec=env.action_spec, hid_size=16)
    params = policy.init(jax.random.key(0), env.n_agents)
    state = jax.jit(lambda k: R.init_rollout_state(env, policy, k, 3))(jax.random.key(1))
    _, traj = jax.jit(lambda p, s, k: R.rollout(env, policy, p, s, k, 8, message_noise=0.1))(
        params, state, jax.random.key(2)
    )
    out = jax.jit(lambda p, tr: R.replay(policy, env.action_spec, p, tr, detach_gap=3, message_noise=0.1))(
        params, traj
    )
    np.testing.assert_allclose(out.log_prob, traj.log_prob, atol=1e-5)
    np.testing.assert_allclose(out.value, traj.value, atol=1e-5)
