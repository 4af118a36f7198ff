"""The env contract: pure reset/step under jit and vmap, clear errors for bad keys and actions,
invalid discrete actions counted (and made safe) under jit as eagerly, task names that state
their team sizes, and one config attribute (`env.config`) on every task."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import magic_mj
from magic_mj import actions


@pytest.fixture(scope="module")
def env():
    return magic_mj.make("pursuit-2", kind="discrete", decision_every=1, max_steps=5)


@pytest.mark.parametrize("key", [0, "abc", np.zeros(3, np.float32)])
def test_reset_refuses_what_is_not_a_key(env, key):
    with pytest.raises(ValueError, match="reset needs a PRNG key"):
        env.reset(key)


def test_reset_takes_typed_and_legacy_keys(env):
    a = env.reset(jax.random.key(1))
    b = env.reset(jax.random.PRNGKey(1))
    assert a.obs.shape == b.obs.shape == (env.n_agents, env.obs_size)


def test_out_of_range_discrete_actions_are_counted_and_stop_under_jit(env):
    state = env.reset(jax.random.key(0))
    stop = actions.ActionConfig(kind="discrete").primitives.index(actions.SAFE_ACTION)
    step = jax.jit(jax.vmap(env.step))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 3), state)
    acts = jnp.array([[99, 0], [-5, 0], [stop, 0]], jnp.int32)
    out = step(batch, acts)
    np.testing.assert_array_equal(np.asarray(out.metrics["invalid_actions"]), [1, 1, 0])
    # 99 and -5 move the robot exactly as the declared safe action does (both wheels stopped).
    np.testing.assert_array_equal(np.asarray(out.physics.qpos[0]), np.asarray(out.physics.qpos[2]))
    np.testing.assert_array_equal(np.asarray(out.physics.qpos[1]), np.asarray(out.physics.qpos[2]))
    with pytest.raises(ValueError, match=r"\[0, 9\)"):
        env.step(state, jnp.array([99, 0], jnp.int32))  # eagerly the value is checked


@pytest.mark.parametrize("dtype", [jnp.complex64, jnp.float32, jnp.bool_])
def test_discrete_actions_must_be_integers_even_under_jit(env, dtype):
    state = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="integers"):
        jax.jit(env.step)(state, jnp.zeros(2, dtype))


def test_continuous_actions_refuse_complex_values():
    cont = magic_mj.make("pursuit-2", decision_every=1, max_steps=5)
    state = cont.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="real numbers"):
        cont.step(state, jnp.zeros((2, 2), jnp.complex64))
    with pytest.raises(ValueError, match="real numbers"):
        jax.jit(cont.step)(state, jnp.zeros((2, 2), jnp.complex64))


def test_task_names_state_the_team_sizes_they_run():
    assert magic_mj.make("soccer-3v2", n_attackers=4).name == "soccer-4v2"
    assert magic_mj.make("soccer-3v2", n_defenders=3).n_agents == 4
    assert magic_mj.make("pursuit-5", n_predators=6).name == "pursuit-6"
    assert magic_mj.make("pursuit-evade-3", n_predators=4).name == "pursuit-evade-4"
    with pytest.raises(ValueError, match="n_attackers = 2.5: expected an integer"):
        magic_mj.make("soccer-3v2", n_attackers=2.5)


@pytest.mark.parametrize("task", ["soccer-2v2", "pursuit-2", "grid-pp-easy", "grid-tj-easy", "toy-comm"])
def test_every_task_names_its_config_config(task):
    env = magic_mj.make(task)
    assert hasattr(env, "config")
    if env.scene is not None:
        assert env.config.max_steps == env.max_steps
