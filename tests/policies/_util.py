"""Test helpers. `random_params` gives a policy's parameter tree (structure and shapes from
`jax.eval_shape(policy.init)`, i.e. traced, never compiled) filled with NumPy normals: property
tests don't need PyTorch-style initial values, and skipping the XLA compile of every init keeps
the suite fast on a small CPU. `policy.init` itself is tested separately."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def param_shapes(policy, n_agents=3):
    return jax.eval_shape(lambda k: policy.init(k, n_agents), jax.random.key(0))


def random_params(policy, seed=0, scale=0.5):
    shapes = param_shapes(policy)
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: jnp.asarray(scale * rng.standard_normal(s.shape), s.dtype), shapes)


def tree_close(a, b, atol=1e-6, rtol=1e-5):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=atol, rtol=rtol)


def tree_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# Per-computation XLA options that cut CPU compile time ~4x for these tiny test graphs (they
# don't leak into other tests: they're passed to each jit, not set globally).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def fast_jit(f, **kw):
    return jax.jit(f, compiler_options=FAST_COMPILE, **kw)


_APPLY = {}


def apply_fn(policy):
    """policy.apply, jitted once per policy (deterministic static)."""
    if policy not in _APPLY:
        _APPLY[policy] = fast_jit(policy.apply, static_argnames=("deterministic",))
    return _APPLY[policy]


BATCH = 8
_MANY = {}


def run_many(policy, params, scenarios, *, deterministic=False):
    """Run `policy.apply` on up to BATCH scenarios (dicts with obs, alive, carry, key, and
    optional link, noise) in ONE jit(vmap(apply)) call, so every test of a policy shares one
    compiled program. link_mask is always passed (ones when absent: the same as None) and
    message_noise always traced. Returns [(PolicyOutput, carry)] per scenario."""
    if not 1 <= len(scenarios) <= BATCH:
        raise ValueError(f"1..{BATCH} scenarios, got {len(scenarios)}")
    n = scenarios[0]["obs"].shape[0]
    rows = []
    for s in scenarios:
        rows.append((s["obs"], s["alive"], s["carry"], s.get("key", jax.random.key(0)),
                     s["link"] if s.get("link") is not None else jnp.ones((n, n)), jnp.float32(s.get("noise", 0.0))))
    rows = rows + [rows[-1]] * (BATCH - len(rows))
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *rows)
    k = (policy, bool(deterministic))
    if k not in _MANY:

        def one(p, obs, alive, carry, key, link, noise):
            return policy.apply(p, obs, alive, carry, key, link_mask=link, message_noise=noise,
                                deterministic=deterministic)

        _MANY[k] = fast_jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0, 0)))
    outs = _MANY[k](params, *batch)
    return [jax.tree.map(lambda x, i=i: x[i], outs) for i in range(len(scenarios))]
