"""Evaluation acts with the policy training sampled from (issue 37, D1): one sampler,
`acting.sample_actions`, with the recipe's `train.action_bound`, for the rollout and every actor;
the Robotarium export's numpy policy bounds actions the same way."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj import acting, runs
from magic_mj.learn import rollout as rollout_lib
from magic_mj.policies import heads
from magic_mj.robotarium import export, numpy_policy
from magic_mj.tasks.registry import make
from tests.learn.toy_policy import ToyPolicy

B = 512


@pytest.fixture(scope="module")
def setup():
    env = make("toy-continuous", n_agents=3, max_steps=4)
    policy = ToyPolicy(env.obs_size, env.action_spec, gated=False)
    params = policy.init(jax.random.key(0), env.n_agents)
    # a wide, off-centre policy: a good share of its Gaussian lies beyond the bounds [-1, 1]
    params["pi"]["b"] = jnp.full_like(params["pi"]["b"], 0.8)
    params["log_std"] = jnp.full_like(params["log_std"], 0.3)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), B))
    return env, policy, params, states


def _dists(policy, params, states):
    step = jax.jit(lambda p, s: acting.policy_step(policy, p, s.obs, s.alive, acting.initial_carry(policy, 3, B),
                                                   jax.random.split(jax.random.key(0), B))[0])  # fmt: skip
    return step(params, states)


def _eval_actions(env, policy, params, states, key, bound, deterministic=False):
    actor = acting.policy_actor(policy, params, env, deterministic=deterministic, bound=bound)
    action, _, _ = jax.jit(actor.act)(actor.init(B), states, key)
    return np.asarray(action)


def test_eval_and_training_draw_the_same_actions_for_a_clip_policy(setup):
    env, policy, params, states = setup
    key = jax.random.key(7)
    evaluated = _eval_actions(env, policy, params, states, key, "clip")
    act, _ = rollout_lib._acting(policy, params, env.action_spec, B, None, 0.0, "clip")
    carry = acting.initial_carry(policy, env.n_agents, B)
    _, _, trained, _, _, _ = jax.jit(act)(
        states, carry, jax.random.split(key, 3)
    )  # the actor's own key split
    np.testing.assert_array_equal(evaluated, np.asarray(trained))
    # clip semantics: actions on the bounds (where a tanh policy never is), the same share in both
    at_bound = np.mean(np.abs(evaluated) == 1.0)
    assert 0.2 < at_bound < 0.8, at_bound
    tanh = _eval_actions(env, policy, params, states, key, "tanh")
    assert np.all(np.abs(tanh) < 1.0) and not np.allclose(tanh, evaluated)


def test_a_run_is_evaluated_with_its_recipes_bound(setup):
    env, policy, params, states = setup
    key = jax.random.key(3)
    for bound in ("clip", "tanh"):
        recipe = runs.Recipe(task="toy-continuous", train=runs.train_config({"action_bound": bound}))
        exp = runs.Experiment(recipe=recipe, env=env, policy=policy, link_mask_fn=None, message_noise=0.0)
        for deterministic in (False, True):
            actor = runs.run_actor(exp, params, deterministic)
            got, _, _ = jax.jit(actor.act)(actor.init(B), states, key)
            want = _eval_actions(env, policy, params, states, key, bound, deterministic)
            np.testing.assert_array_equal(np.asarray(got), want)
    assert acting.recipe_bound(runs.Recipe()) == "tanh"
    with pytest.raises(ValueError, match="action bound"):
        acting.policy_actor(policy, params, env, bound="squash")


@pytest.mark.parametrize("bound", ["clip", "tanh"])
def test_the_export_bounds_actions_as_eval_does(setup, bound):
    env, policy, params, states = setup
    out = _dists(policy, params, states)
    dist = jax.device_get(out.dist)
    recipe = runs.Recipe(task="toy-continuous", train=runs.train_config({"action_bound": bound}))

    @dataclasses.dataclass
    class _Cfg:
        hid_size: int = 8

    cfg = export.policy_config(recipe, type("P", (), {"config": _Cfg()})(), env)
    assert cfg["action"]["bound"] == bound
    nump = numpy_policy.NumpyPolicy.__new__(numpy_policy.NumpyPolicy)
    nump.action = cfg["action"]
    # greedy: the same actions on the same states
    greedy = acting.sample_actions(
        env.action_spec, out.dist, jax.random.key(0), bound=bound, deterministic=True
    )
    np_greedy = np.stack(
        [nump.act({"dist": {k: v[b] for k, v in dist.items()}}, deterministic=True) for b in range(B)]
    )
    np.testing.assert_allclose(np_greedy, np.asarray(greedy), rtol=1e-6, atol=1e-6)
    # sampled: the same distribution (share on the bounds, mean, spread) from different generators
    jax_s = np.asarray(acting.sample_actions(env.action_spec, out.dist, jax.random.key(5), bound=bound))
    rng = np.random.default_rng(5)
    np_s = np.stack([nump.act({"dist": {k: v[b] for k, v in dist.items()}}, rng=rng) for b in range(B)])
    assert np.all(np.abs(np_s) <= 1.0)
    np.testing.assert_allclose(np.mean(np.abs(np_s) == 1.0), np.mean(np.abs(jax_s) == 1.0), atol=0.05)
    np.testing.assert_allclose(np_s.mean(), jax_s.mean(), atol=0.05)
    np.testing.assert_allclose(np_s.std(), jax_s.std(), atol=0.05)


def test_sample_actions_is_heads_sample_per_env(setup):
    env, policy, params, states = setup
    out = _dists(policy, params, states)
    key = jax.random.key(11)
    got = jax.jit(lambda d: acting.sample_actions(env.action_spec, d, key, bound="clip"))(out.dist)
    keys = jax.random.split(key, B)
    for b in (0, 17, B - 1):
        d = jax.tree.map(lambda x, b=b: x[b], out.dist)
        np.testing.assert_array_equal(
            np.asarray(got[b]), np.asarray(heads.sample(env.action_spec, d, keys[b], bound="clip"))
        )
