"""Action-distribution math: samples agree with log_prob, entropies with their definitions, and the
squashed Gaussian's log-prob with a change-of-variables reference."""

import math

import jax
import numpy as np
import pytest

from magic_mj.policies import heads
from magic_mj.spaces import continuous, discrete
from tests.policies._util import fast_jit


def _disc_dist(seed, n, n_heads, n_actions):
    logits = 1.5 * np.random.default_rng(seed).standard_normal((n, n_heads, n_actions))
    logits = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    return {"logits": logits.astype(np.float32)}


def _samples(spec, dist, n, seed=0, fn=heads.sample, **kw):
    """n samples [n, ...] of `fn(spec, dist, key)`, in one jitted vmap."""
    f = fast_jit(
        lambda d, s: jax.vmap(lambda k: fn(spec, d, k, **kw))(jax.random.split(jax.random.key(s), n))
    )
    return jax.device_get(f(dist, seed))


def _log_probs(spec, dist, actions, **kw):
    """log_prob of a batch of actions [S, n, ...] -> [S, n]."""
    return np.asarray(
        fast_jit(lambda d, a: jax.vmap(lambda x: heads.log_prob(spec, d, x, **kw))(a))(dist, actions)
    )


def _call(fn, spec, dist, *args, **kw):
    return jax.device_get(fast_jit(lambda d, *a: fn(spec, d, *a, **kw))(dist, *args))


def test_discrete_sample_frequencies_match_probabilities():
    spec = discrete(4)
    dist = _disc_dist(0, 3, 1, 4)
    a = _samples(spec, dist, 20000)  # [S, n]
    assert a.shape == (20000, 3) and a.dtype == np.int32
    freq = np.stack([(a == k).mean(0) for k in range(4)], -1)  # [n, 4]
    np.testing.assert_allclose(freq, np.exp(dist["logits"][:, 0]), atol=0.015)
    # log_prob of each sample is the log-prob of that action
    lp = _log_probs(spec, dist, a[:50])
    want = np.take_along_axis(dist["logits"][:, 0][None], a[:50][..., None], -1)[..., 0]
    np.testing.assert_allclose(lp, want, rtol=1e-6)


def test_discrete_multi_head_sums_heads_and_entropy_is_exact():
    spec = discrete(3, n_heads=2)
    dist = _disc_dist(2, 4, 2, 3)
    a = _samples(spec, dist, 1, seed=3)[0]
    assert a.shape == (4, 2)
    lp = _log_probs(spec, dist, a[None])[0]
    logits = dist["logits"]
    want = sum(logits[np.arange(4), h, a[:, h]] for h in range(2))
    np.testing.assert_allclose(lp, want, rtol=1e-6)
    p = np.exp(logits)
    np.testing.assert_allclose(_call(heads.entropy, spec, dist), -(p * logits).sum((1, 2)), rtol=1e-6)
    np.testing.assert_array_equal(_call(heads.mode, spec, dist), logits.argmax(-1))
    # log_prob normalises raw logits too
    raw = {"logits": dist["logits"] + 3.0}
    np.testing.assert_allclose(_log_probs(spec, raw, a[None])[0], lp, rtol=1e-5)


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
    mean = np.asarray([[0.3, -1.0], [1.2, 0.0]], np.float32)
    log_std = np.asarray([[-0.5, 0.2], [0.0, -1.0]], np.float32)
    dist = {"mean": mean, "log_std": log_std}
    a, lp_exact = _samples(spec, dist, 64, seed=4, fn=heads.sample_and_log_prob)  # [S, n, 2], [S, n]
    assert np.all((a > -2) & (a < 3))
    want = _squash_reference_logp(a, mean, log_std, -2.0, 3.0)
    np.testing.assert_allclose(lp_exact, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(_log_probs(spec, dist, a), want, rtol=1e-4, atol=1e-4)


def test_squashed_gaussian_density_integrates_to_one_and_matches_samples():
    spec = continuous(1, -1.0, 2.0)
    dist = {"mean": np.asarray([[0.4]], np.float32), "log_std": np.asarray([[0.3]], np.float32)}
    grid = np.linspace(-1.0, 2.0, 30001)[1:-1]
    dens = np.exp(_log_probs(spec, dist, grid.reshape(-1, 1, 1).astype(np.float32))[:, 0])
    total = np.trapezoid(dens, grid)
    assert abs(total - 1.0) < 2e-3
    samples = _samples(spec, dist, 40000, seed=5)
    frac = (samples[:, 0, 0] < 0.5).mean()
    mass = np.trapezoid(dens[grid < 0.5], grid[grid < 0.5])
    assert abs(frac - mass) < 0.01
    # the entropy approximation upper-bounds the Monte-Carlo entropy (Jensen)
    mc = -np.mean(_log_probs(spec, dist, samples[:4000]))
    approx = float(_call(heads.entropy, spec, dist)[0])
    assert mc <= approx + 0.02


def test_clipped_gaussian_scores_bound_atoms_and_interior():
    spec = continuous(1, -1.0, 1.0)
    dist = {"mean": np.asarray([[0.8]], np.float32), "log_std": np.asarray([[-0.3]], np.float32)}
    samples = _samples(spec, dist, 40000, seed=6, bound="clip")[:, 0, 0]
    at_high = (samples == 1.0).mean()
    std = math.exp(-0.3)
    x = 0.1
    lp_high, lp_x = _log_probs(spec, dist, np.asarray([[[1.0]], [[x]]], np.float32), bound="clip")[:, 0]
    p_high = math.exp(float(lp_high))
    assert 0.2 < p_high < 0.5 and abs(at_high - p_high) < 0.01
    want = -0.5 * ((x - 0.8) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)
    assert abs(float(lp_x) - want) < 1e-5
    big = {"mean": np.asarray([[0.8], [5.0]], np.float32), "log_std": np.zeros((2, 1), np.float32)}
    np.testing.assert_allclose(_call(heads.mode, spec, big, bound="clip"), [[0.8], [1.0]], rtol=1e-6)


def test_squashed_mode_is_bounded_mean():
    spec = continuous(2, 0.0, 4.0)
    dist = {"mean": np.asarray([[0.0, 100.0]], np.float32), "log_std": np.zeros((1, 2), np.float32)}
    np.testing.assert_allclose(_call(heads.mode, spec, dist), [[2.0, 4.0]], rtol=1e-6)


def test_heads_modules_shapes():
    x = np.ones((3, 7), np.float32)

    def init_apply(module):
        return jax.device_get(
            fast_jit(
                lambda: (lambda p: (p, module.apply({"params": p}, x)))(
                    module.init(jax.random.key(0), x)["params"]
                )
            )()
        )

    params, d = init_apply(heads.ActionHead(discrete(5, n_heads=2)))
    assert params["linear"]["kernel"].shape == (7, 10)
    assert d["logits"].shape == (3, 2, 5)
    np.testing.assert_allclose(np.exp(d["logits"]).sum(-1), 1.0, rtol=1e-6)
    cp, cd = init_apply(heads.ActionHead(continuous(2, -1.0, 1.0)))
    np.testing.assert_array_equal(cp["log_std"], 0.0)
    assert cd["mean"].shape == (3, 2) and cd["log_std"].shape == (3, 2)
    _, v = init_apply(heads.ValueHead())
    assert v.shape == (3,)


def test_bad_dist_raises():
    with pytest.raises(ValueError, match="missing"):
        heads.log_prob(discrete(3), {"mean": np.zeros((2, 3))}, np.zeros(2))
    with pytest.raises(ValueError, match=r"\[n_agents, 1, 3\]"):
        heads.entropy(discrete(3), {"logits": np.zeros((2, 4))})
    with pytest.raises(ValueError, match="bound"):
        heads.mode(
            continuous(1, 0.0, 1.0), {"mean": np.zeros((2, 1)), "log_std": np.zeros((2, 1))}, bound="sigmoid"
        )
