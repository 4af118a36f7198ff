"""PyTorch-matching initialisation and the PyTorch LSTMCell parameterisation."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj.policies.gat import GraphAttention
from magic_mj.policies.torch_init import Linear, LSTMCell, torch_fans
from tests.policies import _reference as ref


def test_linear_torch_init_is_uniform_one_over_sqrt_fan_in():
    x = jnp.ones((1, 400))
    p = Linear(300).init(jax.random.key(0), x)["params"]
    bound = 1 / math.sqrt(400)
    w, b = np.asarray(p["kernel"]), np.asarray(p["bias"])
    assert w.shape == (400, 300) and b.shape == (300,)
    assert np.abs(w).max() <= bound and np.abs(w).max() > 0.99 * bound
    assert abs(w.std() - bound / math.sqrt(3)) < 0.02 * bound  # U(-a, a) has std a / sqrt(3)
    assert np.abs(b).max() <= bound and b.std() > 0.4 * bound  # the bias is random too (not zeros)
    pf = Linear(300, init_kind="flax").init(jax.random.key(0), x)["params"]
    np.testing.assert_array_equal(pf["bias"], 0.0)
    assert abs(float(pf["kernel"].std()) - 1 / math.sqrt(400)) < 0.05 / math.sqrt(400)  # lecun_normal
    pz = Linear(3, zero_kernel=True).init(jax.random.key(0), x)["params"]
    np.testing.assert_array_equal(pz["kernel"], 0.0)
    assert np.abs(np.asarray(pz["bias"])).max() > 0


def test_lstm_cell_matches_torch_formula_and_parameter_count():
    hid, d = 8, 5
    cell = LSTMCell(hid)
    x = jax.random.normal(jax.random.key(1), (3, d))
    h = jax.random.normal(jax.random.key(2), (3, hid))
    c = jax.random.normal(jax.random.key(3), (3, hid))
    p = cell.init(jax.random.key(4), x, h, c)["params"]
    assert {k: v.shape for k, v in p.items()} == {
        "kernel_ih": (d, 4 * hid), "kernel_hh": (hid, 4 * hid), "bias_ih": (4 * hid,), "bias_hh": (4 * hid,)}
    assert sum(v.size for v in p.values()) == 4 * hid * (d + hid) + 2 * 4 * hid
    bound = 1 / math.sqrt(hid)
    for v in p.values():
        assert np.abs(np.asarray(v)).max() <= bound
    h2, c2 = cell.apply({"params": p}, x, h, c)
    wh, wc = ref.lstm_cell(*(np.asarray(v, np.float64) for v in (x, h, c, p["kernel_ih"], p["kernel_hh"], p["bias_ih"],
                                                                  p["bias_hh"])))
    np.testing.assert_allclose(np.asarray(h2), wh, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(c2), wc, rtol=1e-5, atol=1e-6)


def test_gat_xavier_normal_uses_torch_fans():
    assert torch_fans((64, 128)) == (128, 64)
    assert torch_fans((8, 32, 1)) == (32, 8)
    layer = GraphAttention(64, num_heads=8, average=True)
    x, adj = jnp.ones((2, 256)), jnp.ones((2, 2))
    p = layer.init(jax.random.key(0), x, adj)["params"]
    gain = math.sqrt(2)
    w_std = gain * math.sqrt(2 / (256 + 8 * 64))  # W [in=256, heads*out=512]
    a_std = gain * math.sqrt(2 / (64 + 8))  # a [heads=8, out=64, 1]: fan_in 64, fan_out 8
    assert abs(float(p["W"].std()) - w_std) < 0.02 * w_std
    a = np.concatenate([np.asarray(p["a_i"]).ravel(), np.asarray(p["a_j"]).ravel()])
    assert abs(a.std() - a_std) < 0.06 * a_std
    np.testing.assert_array_equal(p["bias"], 0.0)
