"""The physics-free toy tasks: API, rules, termination vs truncation, padding, metrics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.tasks.toy import ToyComm, ToyContinuous, make_env


def test_make_env_names():
    assert isinstance(make_env("toy-comm"), ToyComm)
    assert isinstance(make_env("toy-continuous", n_agents=5), ToyContinuous)
    assert make_env("toy-continuous", n_agents=5).n_agents == 5
    with pytest.raises(ValueError, match="toy-comm"):
        make_env("toy-soccer")
    with pytest.raises(ValueError, match="min_agents"):
        ToyComm(n_agents=3, min_agents=4)


@pytest.mark.parametrize("name", ["toy-comm", "toy-continuous"])
def test_reset_shapes_and_metric_keys(name):
    env = make_env(name)
    s = env.reset(jax.random.key(0))
    assert s.obs.shape == (env.n_agents, env.obs_size)
    assert s.alive.all() and not s.terminated and not s.truncated and s.t == 0
    assert env.metric_names == ("success", "steps_taken", "return")
    assert set(s.metrics) == set(env.metric_names)
    batched = jax.vmap(env.reset)(jax.random.split(jax.random.key(1), 6))
    assert batched.obs.shape == (6, env.n_agents, env.obs_size)


def _correct_action(env, s):
    if isinstance(env, ToyComm):
        return jnp.full(env.n_agents, env.majority(s.physics, s.alive), jnp.int32)
    return jnp.full((env.n_agents, 1), env.team_mean(s.physics, s.alive))


def _wrong_action(env, s):
    if isinstance(env, ToyComm):
        return 1 - _correct_action(env, s)
    return jnp.clip(
        _correct_action(env, s) + jnp.where(env.team_mean(s.physics, s.alive) > 0, -0.5, 0.5), -1, 1
    )


@pytest.mark.parametrize("name", ["toy-comm", "toy-continuous"])
def test_optimum_terminates_at_first_step(name):
    env = make_env(name)
    for seed in range(4):
        s = env.reset(jax.random.key(seed))
        s = env.step(s, _correct_action(env, s))
        assert bool(s.terminated) and not bool(s.truncated)
        np.testing.assert_allclose(s.reward, 0.0, atol=1e-6)
        assert float(s.metrics["success"]) == 1.0
        assert float(s.metrics["steps_taken"]) == 1.0
        assert float(s.metrics["return"]) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("name", ["toy-comm", "toy-continuous"])
def test_wrong_actions_truncate_at_time_limit(name):
    env = make_env(name, max_steps=3)
    s = env.reset(jax.random.key(7))
    for t in range(3):
        assert not bool(s.terminated | s.truncated)
        s = env.step(s, _wrong_action(env, s))
        assert (s.reward < 0).all()
        assert bool(s.truncated) == (t == 2) and not bool(s.terminated)
    assert float(s.metrics["success"]) == 0.0 and float(s.metrics["steps_taken"]) == 3.0
    if name == "toy-comm":
        assert float(s.metrics["return"]) == pytest.approx(-1.0)  # -1/max_steps for every wrong step


def test_majority_needs_the_others_bits():
    env = ToyComm(n_agents=3)
    bits = jnp.array([1, 0, 0])
    alive = jnp.ones(3, bool)
    assert int(env.majority(bits, alive)) == 0
    assert int(env.majority(bits, jnp.array([True, True, False]))) == 1  # tie goes to 1
    s = env.reset(jax.random.key(0)).replace(physics=bits)
    s = env.step(s, bits.astype(jnp.int32))  # everyone repeats its own bit: agent 0 is wrong
    np.testing.assert_allclose(s.reward, [-0.25, 0.0, 0.0])
    assert not bool(s.terminated)


def test_padding_rows_are_dead_and_silent():
    env = ToyComm(n_agents=5, min_agents=2)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 64))
    counts = np.asarray(states.alive.sum(-1))
    assert counts.min() >= 2 and counts.max() <= 5 and len(set(counts.tolist())) > 1
    # Alive rows come first; dead rows see nothing and get no reward.
    assert (np.diff(np.asarray(states.alive).astype(int), axis=-1) <= 0).all()
    assert (np.asarray(states.obs)[~np.asarray(states.alive)] == 0).all()
    nxt = jax.vmap(env.step)(states, jnp.zeros((64, 5), jnp.int32))
    assert (np.asarray(nxt.reward)[~np.asarray(states.alive)] == 0).all()


def test_continuous_actions_are_clipped():
    env = ToyContinuous(n_agents=2)
    s = env.reset(jax.random.key(0)).replace(physics=jnp.array([1.0, 0.4]))  # mean 0.7
    out = env.step(s, jnp.array([[5.0], [5.0]]))  # clipped to 1.0: error 0.3, not below tol
    np.testing.assert_allclose(out.reward, [-0.075, -0.075], rtol=1e-5)
    assert not bool(out.terminated)
    with pytest.raises(ValueError, match="NaN"):
        env.step(s, jnp.array([[jnp.nan], [0.0]]))
