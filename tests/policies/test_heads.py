"""Action-distribution math: samples agree with log_prob, entropies with their definitions, and the
squashed Gaussian's log-prob with a change-of-variables reference."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.policies import heads
from magic_mj.spaces import continuous, discrete


def _disc_dist(key, n, n_heads, n_actions):
    logits = 1.5 * jax.random.normal(key, (n, n_heads, n_actions))
    return {"logits": jax.nn.log_softmax(logits, axis=-1)}


def test_discrete_sample_frequencies_match_probabilities():
    spec = discrete(4)
    dist = _disc_dist(jax.random.key(0), 3, 1, 4)
    keys = jax.random.split(jax.random.key(1), 20000)
    a = jax.vmap(lambda k: heads.sample(spec, dist, k))(keys)  # [S, n]
    assert a.shape == (20000, 3) and a.dtype == jnp.int32
    freq = np.stack([(np.asarray(a) == k).mean(0) for k in range(4)], -1)  # [n, 4]
    np.testing.assert_allclose(freq, np.exp(np.asarray(dist["logits"][:, 0])), atol=0.015)
    # log_prob of each sample is the log-prob of that action
    lp = jax.vmap(lambda x: heads.log_prob(spec, dist, x))(a[:50])
    want = np.take_along_axis(np.asarray(dist["logits"][:, 0])[None], np.asarray(a[:50])[..., None], -1)[..., 0]
    np.testing.assert_allclose(np.asarray(lp), want, rtol=1e-6)


def test_discrete_multi_head_sums_heads_and_entropy_is_exact():
    spec = discrete(3, n_heads=2)
    dist = _disc_dist(jax.random.key(2), 4, 2, 3)
    a = heads.sample(spec, dist, jax.random.key(3))
    assert a.shape == (4, 2)
    lp = np.asarray(heads.log_prob(spec, dist, a))
    logits = np.asarray(dist["logits"])
    want = sum(logits[np.arange(4), h, np.asarray(a)[:, h]] for h in range(2))
    np.testing.assert_allclose(lp, want, rtol=1e-6)
    p = np.exp(logits)
    np.testing.assert_allclose(np.asarray(heads.entropy(spec, dist)), -(p * logits).sum((1, 2)), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(heads.mode(spec, dist)), logits.argmax(-1))
    # log_prob normalises raw logits too
    raw = {"logits": dist["logits"] + 3.0}
    np.testing.assert_allclose(np.asarray(heads.log_prob(spec, raw, a)), lp, rtol=1e-5)


def _squash_reference_logp(a, mean, log_std, low, high):
    """log p(a) for a = c + s tanh(u), u ~ N(mean, std), by change of variables (float64)."""
    a, mean, log_std = (np.asarray(v, np.float64) for v in (a, mean, log_std))
    s, c = (high - low) / 2, (high + low) / 2
    y = (a - c) / s
    u = np.arctanh(y)
    std = np.exp(log_std)
    log_n = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    return (log_n - np.log(s * (1 - y**2))).sum(-1)


def test_squashed_gaussian_log_prob_is_change_of_variables():
    spec = continuous(2, -2.0, 3.0)
    mean = jnp.asarray([[0.3, -1.0], [1.2, 0.0]])
    log_std = jnp.asarray([[-0.5, 0.2], [0.0, -1.0]])
    dist = {"mean": mean, "log_std": log_std}
    a, lp_exact = heads.sample_and_log_prob(spec, dist, jax.random.key(4))
    assert np.all((np.asarray(a) > -2) & (np.asarray(a) < 3))
    want = _squash_reference_logp(a, mean, log_std, -2.0, 3.0)
    np.testing.assert_allclose(np.asarray(lp_exact), want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(heads.log_prob(spec, dist, a)), want, rtol=1e-4, atol=1e-4)


def test_squashed_gaussian_density_integrates_to_one_and_matches_samples():
    spec = continuous(1, -1.0, 2.0)
    dist = {"mean": jnp.asarray([[0.4]]), "log_std": jnp.asarray([[0.3]])}
    grid = np.linspace(-1.0, 2.0, 30001)[1:-1]
    dens = np.exp(np.asarray(jax.vmap(lambda x: heads.log_prob(spec, dist, x.reshape(1, 1)))(jnp.asarray(grid)))[:, 0])
    total = np.trapezoid(dens, grid)
    assert abs(total - 1.0) < 2e-3
    samples = np.asarray(jax.vmap(lambda k: heads.sample(spec, dist, k))(jax.random.split(jax.random.key(5), 40000)))
    frac = (samples[:, 0, 0] < 0.5).mean()
    mass = np.trapezoid(dens[grid < 0.5], grid[grid < 0.5])
    assert abs(frac - mass) < 0.01
    # the entropy approximation upper-bounds the Monte-Carlo entropy (Jensen)
    mc = -np.mean(np.asarray(jax.vmap(lambda x: heads.log_prob(spec, dist, x))(jnp.asarray(samples[:4000]))))
    approx = float(heads.entropy(spec, dist)[0])
    assert mc <= approx + 0.02


def test_clipped_gaussian_scores_bound_atoms_and_interior():
    spec = continuous(1, -1.0, 1.0)
    dist = {"mean": jnp.asarray([[0.8]]), "log_std": jnp.asarray([[-0.3]])}
    samples = np.asarray(jax.vmap(lambda k: heads.sample(spec, dist, k, bound="clip"))(
        jax.random.split(jax.random.key(6), 40000)))[:, 0, 0]
    at_high = (samples == 1.0).mean()
    p_high = math.exp(float(heads.log_prob(spec, dist, jnp.asarray([[1.0]]), bound="clip")[0]))
    assert 0.2 < p_high < 0.5 and abs(at_high - p_high) < 0.01
    std = math.exp(-0.3)
    x = 0.1
    want = -0.5 * ((x - 0.8) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)
    got = float(heads.log_prob(spec, dist, jnp.asarray([[x]]), bound="clip")[0])
    assert abs(got - want) < 1e-5
    np.testing.assert_allclose(np.asarray(heads.mode(spec, dist, bound="clip")), [[0.8]])
    big = {"mean": jnp.asarray([[5.0]]), "log_std": jnp.asarray([[0.0]])}
    np.testing.assert_allclose(np.asarray(heads.mode(spec, big, bound="clip")), [[1.0]])


def test_squashed_mode_is_bounded_mean():
    spec = continuous(2, 0.0, 4.0)
    dist = {"mean": jnp.asarray([[0.0, 100.0]]), "log_std": jnp.zeros((1, 2))}
    np.testing.assert_allclose(np.asarray(heads.mode(spec, dist)), [[2.0, 4.0]], rtol=1e-6)


def test_heads_modules_shapes():
    x = jnp.ones((3, 7))
    head = heads.ActionHead(discrete(5, n_heads=2))
    params = head.init(jax.random.key(0), x)["params"]
    assert params["linear"]["kernel"].shape == (7, 10)
    d = head.apply({"params": params}, x)
    assert d["logits"].shape == (3, 2, 5)
    np.testing.assert_allclose(np.asarray(jnp.exp(d["logits"]).sum(-1)), 1.0, rtol=1e-6)
    chead = heads.ActionHead(continuous(2, -1.0, 1.0))
    cp = chead.init(jax.random.key(0), x)["params"]
    np.testing.assert_array_equal(cp["log_std"], 0.0)
    cd = chead.apply({"params": cp}, x)
    assert cd["mean"].shape == (3, 2) and cd["log_std"].shape == (3, 2)
    v = heads.ValueHead()
    vp = v.init(jax.random.key(0), x)["params"]
    assert v.apply({"params": vp}, x).shape == (3,)


def test_bad_dist_raises():
    with pytest.raises(ValueError, match="missing"):
        heads.log_prob(discrete(3), {"mean": jnp.zeros((2, 3))}, jnp.zeros(2))
    with pytest.raises(ValueError, match=r"\[n_agents, 1, 3\]"):
        heads.entropy(discrete(3), {"logits": jnp.zeros((2, 4))})
    with pytest.raises(ValueError, match="bound"):
        heads.mode(continuous(1, 0.0, 1.0), {"mean": jnp.zeros((2, 1)), "log_std": jnp.zeros((2, 1))}, bound="sigmoid")
