"""The GAT layer against a NumPy float64 transcription of `gnn_layers.py` (JAX side in float64 via
`jax.enable_x64`, tolerance 1e-6), plus its masking, bias and gradient semantics."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.policies.gat import GraphAttention, apply_self_loops, attention_weights, graph_attention
from tests.policies import _reference as ref
from tests.policies._util import fast_jit


def gat_fn(**kw):
    """graph_attention with static options, jitted (eager JAX ops are slow to compile on CPU)."""
    return fast_jit(functools.partial(graph_attention, **kw))


def att_fn(**kw):
    return fast_jit(functools.partial(attention_weights, **kw))


def _f32(*xs):
    return tuple(np.asarray(x, np.float32) for x in xs)


def _random_case(rng, n=5, d_in=6, heads=3, out=4, average=False):
    x = rng.normal(size=(n, d_in))
    adj = (rng.random((n, n)) < 0.5).astype(np.float64)
    adj[1, :] = 0.0  # a receiver with no incoming edge (before self-loop rules)
    adj[:, 3] = 0.0  # a sender that talks to nobody
    params = {
        "W": rng.normal(size=(d_in, heads * out)),
        "a_i": rng.normal(size=(heads, out, 1)),
        "a_j": rng.normal(size=(heads, out, 1)),
        "bias": rng.normal(size=(out if average else heads * out,)),
    }
    return x, adj, params


@pytest.mark.parametrize(
    "self_loop_type,normalize,average", list(itertools.product((0, 1, 2), (False, True), (False, True)))
)
def test_matches_numpy_reference_float64(self_loop_type, normalize, average):
    rng = np.random.default_rng(100 + 4 * self_loop_type + 2 * normalize + average)
    heads, out = 3, 4
    x, adj, params = _random_case(rng, heads=heads, out=out, average=average)
    want = ref.gat(
        x,
        adj,
        **params,
        heads=heads,
        out=out,
        self_loop_type=self_loop_type,
        average=average,
        normalize=normalize,
    )
    with jax.enable_x64(True):
        f = gat_fn(
            num_heads=heads,
            out_features=out,
            self_loop_type=self_loop_type,
            average=average,
            normalize=normalize,
        )
        got = f(params, x, adj)
        assert got.dtype == jnp.float64
        got = np.asarray(got)
    assert got.shape == (5, out if average else heads * out)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_multiplicative_masking_rows_sum_below_one_without_normalize():
    """Masked logits become 0 (not -inf): every masked entry adds exp(0) to the softmax
    denominator, so a row sums to S / (S + n_masked), S = sum over its edges of exp(e)."""
    rng = np.random.default_rng(0)
    x, adj, params = _random_case(rng)
    h = (x @ params["W"]).reshape(5, 3, 4)
    att = np.asarray(att_fn()(*_f32(h, adj, params["a_i"], params["a_j"])))
    e = ref.leaky_relu(
        np.einsum("nho,ho->nh", h, params["a_i"][..., 0])[:, None]
        + np.einsum("nho,ho->nh", h, params["a_j"][..., 0])[None]
    )
    s = (np.exp(e) * adj[:, :, None]).sum(1)
    n_masked = (adj == 0).sum(1)[:, None]
    np.testing.assert_allclose(att.sum(axis=1), s / (s + n_masked), rtol=1e-5, atol=1e-7)
    assert np.all(att.sum(axis=1)[(adj == 0).any(1)] < 1)
    assert np.all(att[adj == 0] == 0)
    assert np.all(att[1] == 0)  # no incoming edge: nothing attended


def test_normalize_and_paper_masking_rows_sum_to_one_over_edges():
    rng = np.random.default_rng(1)
    x, adj, params = _random_case(rng)
    h, a_i, a_j, adj32 = _f32((x @ params["W"]).reshape(5, 3, 4), params["a_i"], params["a_j"], adj)
    norm = np.asarray(att_fn(normalize=True)(h, adj32, a_i, a_j))
    paper = np.asarray(att_fn(masking="paper")(h, adj32, a_i, a_j))
    nonempty = adj.sum(1) > 0
    np.testing.assert_allclose(norm.sum(1)[nonempty], 1.0, rtol=1e-5)
    np.testing.assert_allclose(paper.sum(1)[nonempty], 1.0, rtol=1e-5)
    assert np.all(paper[~nonempty] == 0) and np.all(paper[adj == 0] == 0)
    # the paper's Eq. 3.8 (-inf masking) and the reference's normalised masking agree in value
    np.testing.assert_allclose(paper, norm, rtol=1e-5, atol=1e-6)
    # and the paper value is exactly -inf-masked softmax
    e = ref.leaky_relu(
        np.einsum("nho,ho->nh", h, a_i[..., 0])[:, None] + np.einsum("nho,ho->nh", h, a_j[..., 0])[None]
    )
    masked = np.where(adj[:, :, None] > 0, e, -np.inf)
    with np.errstate(invalid="ignore"):
        want = np.nan_to_num(ref.softmax(masked, axis=1))
    np.testing.assert_allclose(paper, want, rtol=1e-5, atol=1e-7)


def test_masked_sender_has_no_influence_under_both_maskings():
    """A masked sender's features don't reach the receiver under either masking (its logit is
    multiplied by 0, or excluded), even when they are large."""
    rng = np.random.default_rng(2)
    x, adj, params = _random_case(rng, n=4)
    p = jax.tree.map(lambda v: np.asarray(v, np.float32), params)
    adj = np.ones((4, 4), np.float32)
    adj[0, 2] = 0
    f_mul, f_pap = gat_fn(num_heads=3, out_features=4), gat_fn(num_heads=3, out_features=4, masking="paper")
    x2 = x.copy()
    x2[2] *= 50.0  # a sender masked for receiver 0 only
    base_mul, mul = f_mul(p, *_f32(x), adj), f_mul(p, *_f32(x2), adj)
    base_pap, pap = f_pap(p, *_f32(x), adj), f_pap(p, *_f32(x2), adj)
    # row 0 does not see sender 2 under either masking ...
    np.testing.assert_allclose(np.asarray(pap[0]), np.asarray(base_pap[0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(mul[0]), np.asarray(base_mul[0]), rtol=1e-5, atol=1e-6)
    # while the other rows do see it
    assert np.abs(np.asarray(pap[1]) - np.asarray(base_pap[1])).max() > 1e-3
    assert np.abs(np.asarray(mul[1]) - np.asarray(base_mul[1])).max() > 1e-3


def test_self_loop_rules():
    adj = np.asarray([[1.0, 0.0], [1.0, 0.0]], np.float32)
    got = fast_jit(lambda a: [apply_self_loops(a, t) for t in (0, 1, 2)])(adj)
    np.testing.assert_array_equal(got[0], [[0, 0], [1, 0]])
    np.testing.assert_array_equal(got[1], [[1, 0], [1, 1]])
    np.testing.assert_array_equal(got[2], adj)


def test_empty_row_outputs_bias_and_gradient_reaches_adj():
    rng = np.random.default_rng(3)
    x, adj, params = _random_case(rng, average=True)
    p = jax.tree.map(lambda v: np.asarray(v, np.float32), params)
    x32, adj32 = _f32(x, adj)
    for normalize in (False, True):
        gat = functools.partial(
            graph_attention, num_heads=3, out_features=4, average=True, normalize=normalize
        )
        out, g = fast_jit(lambda a, gat=gat: (gat(p, x32, a), jax.grad(lambda b: gat(p, x32, b).sum())(a)))(
            adj32
        )
        np.testing.assert_allclose(np.asarray(out[1]), params["bias"], rtol=1e-6)
        g = np.asarray(g)
        assert np.isfinite(g).all()
        assert np.abs(g[adj == 0]).max() > 0  # d/d adj exists also where the graph says 0 (straight-through)


def test_module_bias_shape_rule_and_matches_pure_function():
    x = np.random.default_rng(0).standard_normal((4, 6)).astype(np.float32)
    adj = np.ones((4, 4), np.float32)
    for average, bias_size in ((True, 5), (False, 15)):
        layer = GraphAttention(5, num_heads=3, average=average, normalize=True)
        params = jax.device_get(
            fast_jit(lambda s, layer=layer: layer.init(jax.random.key(s), x, adj))(1)["params"]
        )
        assert params["bias"].shape == (bias_size,)
        assert (
            params["W"].shape == (6, 15)
            and params["a_i"].shape == (3, 5, 1)
            and params["a_j"].shape == (3, 5, 1)
        )
        np.testing.assert_array_equal(params["bias"], 0.0)
        y = fast_jit(lambda p, layer=layer: layer.apply({"params": p}, x, adj))(params)
        want = gat_fn(num_heads=3, out_features=5, average=average, normalize=True)(params, x, adj)
        np.testing.assert_allclose(np.asarray(y), np.asarray(want), rtol=1e-6)


def test_bad_arguments():
    with pytest.raises(ValueError, match="self_loop_type"):
        attention_weights(
            np.ones((2, 1, 1)), np.ones((2, 2)), np.ones((1, 1, 1)), np.ones((1, 1, 1)), self_loop_type=3
        )
    with pytest.raises(ValueError, match="masking"):
        attention_weights(
            np.ones((2, 1, 1)), np.ones((2, 2)), np.ones((1, 1, 1)), np.ones((1, 1, 1)), masking="minus_inf"
        )
