"""MetaEnv (Meta-MAGIC's meta-episodes: meta-state inputs, inner resets, hidden state kept across
episodes) and PaddedEnv (agent rows padded for the all-tasks-in-one-batch mode)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj import policies
from magic_mj.learn.rollout import init_rollout_state, rollout
from magic_mj.tasks.meta import MetaConfig, MetaEnv, PaddedEnv
from magic_mj.tasks.toy import make_env

KEY = jax.random.key(0)


def _majority(state, inner_env):
    """The correct toy-comm action of every agent, from the state's private bits."""
    return jnp.full(inner_env.n_agents, inner_env.majority(state.physics, state.alive), jnp.int32)


def _arrays(state):
    """A state's leaves as numpy arrays (PRNG keys as their key data)."""

    def as_np(x):
        return np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)

    return [as_np(x) for x in jax.tree.leaves(state)]


def test_meta_state_inner_resets_and_the_meta_episode_end():
    inner = make_env("toy-comm", n_agents=3, max_steps=2)
    env = MetaEnv(inner, MetaConfig(episodes=3))
    assert env.obs_size == inner.obs_size + 2 + 2  # one-hot of 2 actions, reward, done flag
    s = env.reset(KEY)
    assert np.all(np.asarray(s.obs[:, inner.obs_size :]) == 0)  # nothing before the first step
    ends = []
    for t in range(1, 7):  # always the wrong bit: every inner episode times out after 2 steps
        wrong = 1 - _majority(s, inner)
        s = env.step(s, wrong)
        extra = np.asarray(s.obs[:, inner.obs_size :])
        np.testing.assert_array_equal(extra[:, :2], np.eye(2)[np.asarray(wrong)])  # a^{t-1}
        np.testing.assert_allclose(extra[:, 2], -0.5)  # r^{t-1}: error 1 / max_steps 2
        np.testing.assert_array_equal(extra[:, 3], float(t % 2 == 0))  # d^{t-1}: an inner episode ended
        assert int(s.t) == t and not bool(s.truncated)
        ends.append(bool(s.terminated))
        if t % 2 == 0 and t < 6:  # the inner task was reset inside the meta-episode
            assert int(s.task.inner.t) == 0 and int(s.task.episodes) == t // 2
    assert ends == [False] * 5 + [True]
    m = {k: float(v) for k, v in s.metrics.items()}
    assert m == {"success": 0.0, "steps_taken": 2.0, "return": -1.0, "inner_episodes": 3.0}


def test_meta_episode_by_steps_ends_at_the_first_inner_end_after_them():
    inner = make_env("toy-comm", n_agents=2, max_steps=2)
    env = MetaEnv(inner, MetaConfig(steps=3))
    assert env.max_steps == 4
    s, t = env.reset(KEY), 0
    while not bool(s.terminated):
        s, t = env.step(s, 1 - _majority(s, inner)), t + 1
    assert t == 4 and float(s.metrics["inner_episodes"]) == 2.0
    s = env.reset(KEY)
    s = env.step(s, _majority(s, inner))  # right at once: success ends the inner episode
    assert float(s.obs[0, -1]) == 1.0 and not bool(s.terminated)


def test_meta_config_and_plain_chaining():
    with pytest.raises(ValueError, match="exactly one"):
        MetaConfig(episodes=2, steps=10)
    with pytest.raises(ValueError, match="exactly one"):
        MetaConfig()
    inner = make_env("toy-continuous", n_agents=2, max_steps=2)
    env = MetaEnv(inner, MetaConfig(episodes=2, meta_state=False))
    assert env.obs_size == inner.obs_size
    meta = MetaEnv(inner, MetaConfig(episodes=2))
    s = meta.step(meta.reset(KEY), jnp.full((2, 1), 0.5))
    assert float(s.obs[0, inner.obs_size]) == 0.5  # continuous a^{t-1} / max(|low|, |high|)


def test_meta_magic_hidden_state_survives_inner_episodes_and_resets_between_meta_episodes():
    inner = make_env("toy-comm", n_agents=3, max_steps=2)
    env = MetaEnv(inner, MetaConfig(episodes=2))
    policy = policies.make_policy("magic", policies.tj(hid_size=8, gat_hid_size=8, gat_num_heads=1),
                                  obs_size=env.obs_size, action_spec=env.action_spec)  # fmt: skip
    params = policy.init(KEY, env.n_agents)
    rs = init_rollout_state(env, policy, KEY, num_envs=4)
    step = jax.jit(lambda rs, k: rollout(env, policy, params, rs, k, 1))
    inner_ends = meta_ends = 0
    for k in jax.random.split(jax.random.key(1), 12):
        before = rs.env_state.task.episodes
        rs, traj = step(rs, k)
        h = np.abs(np.asarray(rs.carry["h"])).sum((1, 2))  # [B] carry entering the next step
        meta_end = np.asarray(traj.terminated[0])
        inner_end = (np.asarray(rs.env_state.task.episodes) > np.asarray(before)) & ~meta_end
        assert np.all(h[meta_end] == 0)  # a new meta-episode starts from the initial carry
        assert np.all(h[inner_end] > 0)  # a new inner episode keeps what the agents learned
        inner_ends, meta_ends = inner_ends + inner_end.sum(), meta_ends + meta_end.sum()
    assert inner_ends > 0 and meta_ends > 0


def test_meta_returns_stop_at_inner_episode_ends_only_when_asked():
    """returns="episode" (the reference code): the Monte-Carlo return of an inner episode's last
    step is that step's reward alone; with the thesis's meta-episode returns it also holds every
    later inner episode's rewards. The hidden state runs on in both (agent_end cuts returns only)."""
    from magic_mj.learn.returns import mc_returns

    inner = make_env("toy-comm", n_agents=2, max_steps=2)
    rets = {}
    for mode in ("meta_episode", "episode"):
        env = MetaEnv(inner, MetaConfig(episodes=3, returns=mode))
        s, rewards, ends, agent_end = env.reset(KEY), [], [], []
        for _ in range(6):  # always wrong: 3 inner episodes of 2 steps, reward -0.5 a step
            s = env.step(s, 1 - _majority(s, inner))
            (
                rewards.append(np.asarray(s.reward)),
                ends.append(bool(s.terminated)),
                agent_end.append(np.asarray(env.agent_end(s))),
            )
        assert ends == [False] * 5 + [True]
        if mode == "episode":
            np.testing.assert_array_equal(np.stack(agent_end)[:, 0], [False, True, False, True, False, True])
        else:
            assert not np.stack(agent_end).any()
        r = jnp.asarray(np.stack(rewards))
        term = jnp.asarray(ends)
        ret, _ = mc_returns(r, term, jnp.zeros_like(term), jnp.ones(r.shape, bool), agent_end=jnp.asarray(np.stack(agent_end)),
                            cut="episodes")  # fmt: skip
        rets[mode] = np.asarray(ret)[:, 0]
    np.testing.assert_allclose(rets["episode"], [-1.0, -0.5] * 3)
    np.testing.assert_allclose(rets["meta_episode"], [-3.0, -2.5, -2.0, -1.5, -1.0, -0.5])
    with pytest.raises(ValueError, match="returns must be one of"):
        MetaConfig(episodes=2, returns="inner")


def test_meta_episode_returns_need_individual_returns():
    from magic_mj.learn import multitask

    d = multitask.load_multitask_recipe("train/meta-magic-pp10-456.toml").to_dict()
    assert d["meta"]["returns"] == "episode"
    d["train"]["mean_ratio"] = 0.5
    with pytest.raises(ValueError, match="needs train.mean_ratio = 0"):
        multitask.MultiTaskRecipe.from_dict(d)
    d["train"].update(mean_ratio=0.0, learner="ppo")
    with pytest.raises(ValueError, match="is a REINFORCE setting"):
        multitask.MultiTaskRecipe.from_dict(d)


def test_padded_env_rows_are_absent():
    inner = make_env("toy-comm", n_agents=3, max_steps=3)
    env = PaddedEnv(inner, 5)
    s = env.reset(KEY)
    assert s.obs.shape == (5, inner.obs_size) and s.alive.tolist() == [True] * 3 + [False] * 2
    assert np.all(np.asarray(s.obs[3:]) == 0)
    a = jnp.array([1, 0, 1, 0, 0], jnp.int32)
    s0, s1 = env.step(s, a), env.step(s, a.at[3:].set(1))  # padding rows' actions are dropped
    for x, y in zip(_arrays(s0), _arrays(s1), strict=True):
        np.testing.assert_array_equal(x, y)
    ref = inner.step(inner.reset(KEY), a[:3])
    np.testing.assert_array_equal(np.asarray(s0.reward[:3]), np.asarray(ref.reward))
    assert np.all(np.asarray(s0.reward[3:]) == 0)
    with pytest.raises(ValueError, match="fewer"):
        PaddedEnv(inner, 2)
