"""PyTorch-matching initialisation and the PyTorch LSTMCell parameterisation."""

import math

import jax
import numpy as np

from magic_mj.policies.gat import GraphAttention
from magic_mj.policies.torch_init import Linear, LSTMCell, torch_fans
from tests.policies import _reference as ref
from tests.policies._util import fast_jit


def init(module, *args, seed=0):
    return jax.device_get(fast_jit(lambda: module.init(jax.random.key(seed), *args)["params"])())


def test_linear_torch_init_is_uniform_one_over_sqrt_fan_in():
    x = np.ones((1, 400), np.float32)
    p = init(Linear(300), x)
    bound = 1 / math.sqrt(400)
    w, b = np.asarray(p["kernel"]), np.asarray(p["bias"])
    assert w.shape == (400, 300) and b.shape == (300,)
    assert np.abs(w).max() <= bound and np.abs(w).max() > 0.99 * bound
    assert abs(w.std() - bound / math.sqrt(3)) < 0.02 * bound  # U(-a, a) has std a / sqrt(3)
    assert np.abs(b).max() <= bound and b.std() > 0.4 * bound  # the bias is random too (not zeros)
    pf = init(Linear(300, init_kind="flax"), x)
    np.testing.assert_array_equal(pf["bias"], 0.0)
    assert abs(float(pf["kernel"].std()) - 1 / math.sqrt(400)) < 0.05 / math.sqrt(400)  # lecun_normal
    pz = init(Linear(3, zero_kernel=True), x)
    np.testing.assert_array_equal(pz["kernel"], 0.0)
    assert np.abs(np.asarray(pz["bias"])).max() > 0


def test_lstm_cell_matches_torch_formula_and_parameter_count():
    hid, d = 8, 5
    cell = LSTMCell(hid)
    rng = np.random.default_rng(1)
    x, h, c = (rng.standard_normal(shape).astype(np.float32) for shape in ((3, d), (3, hid), (3, hid)))
    p = init(cell, x, h, c, seed=4)
    assert {k: v.shape for k, v in p.items()} == {
        "kernel_ih": (d, 4 * hid),
        "kernel_hh": (hid, 4 * hid),
        "bias_ih": (4 * hid,),
        "bias_hh": (4 * hid,),
    }
    assert sum(v.size for v in p.values()) == 4 * hid * (d + hid) + 2 * 4 * hid
    bound = 1 / math.sqrt(hid)
    for v in p.values():
        assert np.abs(np.asarray(v)).max() <= bound
    h2, c2 = fast_jit(lambda q: cell.apply({"params": q}, x, h, c))(p)
    wh, wc = ref.lstm_cell(
        *(
            np.asarray(v, np.float64)
            for v in (x, h, c, p["kernel_ih"], p["kernel_hh"], p["bias_ih"], p["bias_hh"])
        )
    )
    np.testing.assert_allclose(np.asarray(h2), wh, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(c2), wc, rtol=1e-5, atol=1e-6)


def test_gat_xavier_normal_uses_torch_fans():
    assert torch_fans((64, 128)) == (128, 64)
    assert torch_fans((8, 32, 1)) == (32, 8)
    layer = GraphAttention(64, num_heads=8, average=True)
    x, adj = np.ones((2, 256), np.float32), np.ones((2, 2), np.float32)
    p = init(layer, x, adj)
    gain = math.sqrt(2)
    w_std = gain * math.sqrt(2 / (256 + 8 * 64))  # W [in=256, heads*out=512]
    a_std = gain * math.sqrt(2 / (64 + 8))  # a [heads=8, out=64, 1]: fan_in 64, fan_out 8
    assert abs(float(p["W"].std()) - w_std) < 0.02 * w_std
    a = np.concatenate([np.asarray(p["a_i"]).ravel(), np.asarray(p["a_j"]).ravel()])
    assert abs(a.std() - a_std) < 0.06 * a_std
    np.testing.assert_array_equal(p["bias"], 0.0)
