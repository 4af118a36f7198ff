"""Whole-episode batches (cut="episodes"), the reference's batching: every env runs complete
episodes until it has >= min_steps steps, carries start at zero, BPTT detaches every 10 steps
counted from each episode's start, and the loss divides by the real env steps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.learn import rollout as R
from magic_mj.learn.reinforce import reinforce_loss
from magic_mj.learn.train import TrainConfig, make_train
from magic_mj.tasks.toy import ToyComm, ToyContinuous
from tests.learn.toy_policy import ToyPolicy

NUM_ENVS, MIN_STEPS, GAP = 4, 9, 10


def _episode_rollout(env, num_envs, min_steps, seed=0):
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    params = policy.init(jax.random.key(seed), env.n_agents)
    n_steps = R.episodes_scan_len(min_steps, env.max_steps)

    @jax.jit
    def go(params, key):
        k0, k1, k2 = jax.random.split(key, 3)
        state = R.init_rollout_state(env, policy, k0, num_envs, 64)
        # Run a few steps first so the state entering the batch is mid-episode.
        state, _ = R.rollout(env, policy, params, state, k1, 3)
        state = R.start_episodes(env, policy, state, k2)
        return R.rollout(env, policy, params, state, jax.random.fold_in(key, 7), n_steps, min_steps=min_steps)

    _, traj = go(params, jax.random.key(seed + 1))
    return policy, params, traj


@pytest.fixture(scope="module")
def varied():
    # Majority game: episodes end at the first all-right step, so their lengths vary.
    env = ToyComm(n_agents=3, max_steps=6, min_agents=2)
    return env, *_episode_rollout(env, NUM_ENVS, MIN_STEPS)


@pytest.fixture(scope="module")
def long():
    # Team-mean game with a tight tolerance: episodes practically always last max_steps (12), so
    # the second episode of every env starts at step 12, mid-batch.
    env = ToyContinuous(n_agents=2, max_steps=12, tol=1e-6)
    return env, *_episode_rollout(env, 2, 14)


def test_batch_holds_whole_episodes(varied):
    env, _, _, traj = varied
    valid, done, ep = (np.asarray(x) for x in (traj.step_valid, traj.done, traj.ep_step))
    assert traj.obs.shape[0] == MIN_STEPS + env.max_steps - 1
    for b in range(NUM_ENVS):
        n = valid[:, b].sum()
        # The reference: episodes until >= min_steps, so at most max_steps - 1 more.
        assert MIN_STEPS <= n <= MIN_STEPS + env.max_steps - 1
        assert valid[:n, b].all() and not valid[n:, b].any()  # real steps first, then idle
        assert ep[0, b] == 0 and done[n - 1, b]  # starts fresh, ends with its last episode
        ends = np.flatnonzero(done[:n, b])
        assert (ep[ends[:-1] + 1, b] == 0).all()  # each end is followed by a new episode
        if len(ends) > 1:  # the last episode started before the env had its min_steps
            assert ends[-2] + 1 < MIN_STEPS
        assert not done[n:, b].any() and not np.asarray(traj.alive)[n:, b].any()
        assert not np.asarray(traj.reward)[n:, b].any()
    assert (done.sum(0) > 1).any(), "some env should run several episodes"


def test_carry_is_zero_at_every_episode_start(varied):
    env, policy, params, traj = varied
    init = policy.initial_carry(env.n_agents)
    starts = np.argwhere((np.asarray(traj.ep_step) == 0) & np.asarray(traj.step_valid))
    assert (starts[:, 0] > 0).any(), "need episode starts inside the batch"
    for t, b in starts:
        out, _ = policy.apply(params, traj.obs[t, b], traj.alive[t, b], init, traj.policy_key[t, b])
        np.testing.assert_allclose(out.value, traj.value[t, b], rtol=1e-6, atol=1e-7)
    # And the batch does not start from the carry the envs had before it.
    t_mid = np.argwhere(np.asarray(traj.ep_step) > 0)[0]
    out, _ = policy.apply(params, traj.obs[tuple(t_mid)], traj.alive[tuple(t_mid)], init,
                          traj.policy_key[tuple(t_mid)])  # fmt: skip
    assert np.abs(np.asarray(out.value) - np.asarray(traj.value[tuple(t_mid)])).max() > 1e-6


def test_detach_grid_starts_at_each_episode_start(long):
    env, policy, params, traj = long
    ep = np.asarray(traj.ep_step)
    assert (ep[:12, :] == np.arange(12)[:, None]).all() and (ep[12:24, :] == np.arange(12)[:, None]).all()

    @jax.jit
    def reach(t, b):
        def logp(obs):
            out = R.replay(policy, env.action_spec, params, traj.replace(obs=obs), detach_gap=GAP)
            return out.log_prob[t, b].sum()

        return jnp.abs(jax.grad(logp)(traj.obs)).sum((2, 3))[:, b]  # [T] how much step s feeds step t

    # The batch's first episode and the one that starts mid-batch at 12: a grid counted from the
    # batch start (0, 10, 20) would cut 21 from 12..19; counted from the episode start it cuts at 22.
    for start in (0, 12):
        r9 = np.asarray(reach(start + 9, 0))
        r10 = np.asarray(reach(start + 10, 0))
        assert (r9[start : start + 10] > 0).all()  # through 10 steps: connected
        assert (r10[start : start + 10] == 0).all() and r10[start + 10] > 0  # 11 steps: cut
        assert (r9[:start] == 0).all()  # nothing flows across an episode start


def test_loss_divides_by_the_real_env_steps(varied):
    env, policy, params, traj = varied
    loss, m = jax.jit(
        lambda p: reinforce_loss(p, policy, env.action_spec, traj, detach_gap=GAP, cut="episodes")
    )(params)
    valid = np.asarray(traj.step_valid)
    out = R.replay(policy, env.action_spec, params, traj, detach_gap=GAP)
    # Per agent, without bootstrap: the reference's undiscounted sum to the episode's end.
    ret = np.zeros(traj.reward.shape)
    for b in range(NUM_ENVS):
        acc = np.zeros(env.n_agents)
        for t in reversed(range(valid.shape[0])):
            acc = np.asarray(traj.reward[t, b]) + acc * (1.0 - float(traj.done[t, b]))
            ret[t, b] = acc
    w = np.asarray(traj.next_alive, np.float64) * valid[..., None]
    value_loss = (w * (np.asarray(out.value) - ret) ** 2).sum() / valid.sum()
    assert float(m["value_loss"]) == pytest.approx(value_loss, rel=1e-5)
    assert np.isfinite(float(loss))


def test_make_train_runs_whole_episode_updates():
    env = ToyComm(n_agents=3, max_steps=6)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    config = TrainConfig(num_envs=4, rollout_len=8, total_steps=64, cut="episodes")
    assert (
        config.pool_size == 4 * 1
        and TrainConfig(cut="episodes", num_envs=2, rollout_len=500).pool_size == 100
    )
    fns = make_train(config, env, policy)
    state = jax.jit(fns.init)(jax.random.key(0))
    state, m = jax.jit(fns.update)(state)
    state, m2 = jax.jit(fns.update)(state)
    for metrics in (m, m2):
        assert 4 * 8 <= float(metrics["batch_env_steps"]) <= 4 * (8 + 5)
        assert float(metrics["episodes"]) >= 4 and np.isfinite(float(metrics["loss"]))
