"""Test helpers. `random_params` gives a policy's parameter tree (structure and shapes from
`jax.eval_shape(policy.init)`, i.e. traced, never compiled) filled with NumPy normals: property
tests don't need PyTorch-style initial values, and skipping the XLA compile of every init keeps
the suite fast on a small CPU. `policy.init` itself is tested separately."""

from __future__ import annotations

import jax
import numpy as np


def param_shapes(policy, n_agents=3):
    return jax.eval_shape(lambda k: policy.init(k, n_agents), jax.random.key(0))


def random_params(policy, seed=0, scale=0.5):
    shapes = param_shapes(policy)
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: (scale * rng.standard_normal(s.shape)).astype(s.dtype), shapes)


def tree_close(a, b, atol=1e-6, rtol=1e-5):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=atol, rtol=rtol)


def tree_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# Per-computation XLA options that cut CPU compile time ~10x for these tiny test graphs (they
# don't leak into other tests: they're passed to each jit, not set globally).
FAST_COMPILE = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
}


def fast_jit(f, **kw):
    return jax.jit(f, compiler_options=FAST_COMPILE, **kw)


_APPLY = {}


def apply_fn(policy):
    """(params, obs, alive, carry, seed, **kw) -> policy.apply(..., jax.random.key(seed), **kw),
    jitted once per policy (deterministic static), outputs as NumPy. Inputs may be NumPy."""
    if policy not in _APPLY:

        def f(p, obs, alive, carry, seed, deterministic=False, **kw):
            return policy.apply(p, obs, alive, carry, jax.random.key(seed), deterministic=deterministic, **kw)

        _APPLY[policy] = fast_jit(f, static_argnames=("deterministic",))
    jitted = _APPLY[policy]
    return lambda *a, **kw: jax.device_get(jitted(*a, **kw))


BATCH = 8
_MANY = {}


def run_many(policy, params, scenarios, *, deterministic=False):
    """Run `policy.apply` on up to BATCH scenarios (dicts of NumPy obs, alive, carry, int key and
    optional link, noise) in ONE jit(vmap(apply)) call, so every test of a policy shares one
    compiled program and the test side runs no eager JAX ops (each costs a compile on CPU).
    link_mask is always passed (ones when absent: the same as None) and message_noise always
    traced. Returns [(PolicyOutput, carry)] per scenario, as NumPy."""
    if not 1 <= len(scenarios) <= BATCH:
        raise ValueError(f"1..{BATCH} scenarios, got {len(scenarios)}")
    n = np.shape(scenarios[0]["obs"])[0]
    rows = []
    for s in scenarios:
        link = s.get("link")
        rows.append(
            (
                np.asarray(s["obs"], np.float32),
                np.asarray(s["alive"], np.float32),
                jax.tree.map(np.asarray, s["carry"]),
                np.int32(s.get("key", 0)),
                np.ones((n, n), np.float32) if link is None else np.asarray(link, np.float32),
                np.float32(s.get("noise", 0.0)),
            )
        )
    rows = rows + [rows[-1]] * (BATCH - len(rows))
    batch = jax.tree.map(lambda *xs: np.stack(xs), *rows)
    k = (policy, bool(deterministic))
    if k not in _MANY:

        def one(p, obs, alive, carry, seed, link, noise):
            return policy.apply(
                p,
                obs,
                alive,
                carry,
                jax.random.key(seed),
                link_mask=link,
                message_noise=noise,
                deterministic=deterministic,
            )

        _MANY[k] = fast_jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0, 0)))
    outs = jax.device_get(_MANY[k](params, *batch))
    return [jax.tree.map(lambda x, i=i: x[i], outs) for i in range(len(scenarios))]
