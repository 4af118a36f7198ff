"""MAGIC against STORED outputs and gradients of the reference's own PyTorch code.

tests/policies/data/magic_reference.npz was written by `make_reference_fixture.py` (its docstring
says how) from CORE-Robotics-Lab/MAGIC at HEAD, torch 2.13.0, float64: for the four presets (their
flags at reduced sizes) and two weight sets (the reference's own init, and a perturbed copy with
non-zero biases), 3 steps from the zero carry with given Gumbel noise, the log-probs, values, LSTM
states and graphs, and the gradients of sum(w_logp * log_probs) + sum(w_value * values) over every
parameter. Here the same weights run through magic_mj's Flax MAGIC (float64, the same noise) and
everything must agree to float64 precision. Step 1 leaves two receivers without any round-1 edge
while round 2 connects them, so pp_medium's round-2 attention meets LeakyReLU at exactly 0, where
torch's derivative (the slope) and JAX's (1) differ.
"""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.policies import magic as magic_lib
from magic_mj.policies import make_policy
from magic_mj.policies.gat import leaky_relu
from magic_mj.spaces import discrete
from tests.policies._util import fast_jit

FIXTURE = pathlib.Path(__file__).parent / "data" / "magic_reference.npz"
PRESETS = {
    "pp_medium": magic_lib.pp_medium,
    "pp_hard": magic_lib.pp_hard,
    "tj": magic_lib.tj,
    "grf": magic_lib.grf,
}
SIZES = ("hid_size", "gat_hid_size", "gat_num_heads", "ge_num_heads", "gat_encoder_out_size")
TOL = dict(rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="module")
def data():
    with np.load(FIXTURE) as z:
        return {k: z[k] for k in z.files}


def _tree(data, prefix):
    """{'a/b/c': x} entries under prefix -> nested dict."""
    tree: dict = {}
    for key, v in data.items():
        if key.startswith(prefix):
            *path, leaf = key[len(prefix) :].split("/")
            node = tree
            for p in path:
                node = node.setdefault(p, {})
            node[leaf] = v
    return tree


def _policy(data, preset):
    flags = json.loads(str(data[f"{preset}/flags"]))
    cfg = PRESETS[preset](**{k: flags[k] for k in SIZES})
    # The preset itself must carry the reference script's flags (only the sizes were reduced).
    for k, v in flags.items():
        assert getattr(cfg, "comm_blocked" if k == "comm_mask_zero" else k) == v, (preset, k)
    n_actions = data[f"{preset}/w_logp"].shape[-1]
    obs_size = data[f"{preset}/obs"].shape[-1]
    return make_policy("magic", cfg, obs_size=obs_size, action_spec=discrete(n_actions))


def _run(policy, data, preset, monkeypatch):
    """(loss, outputs) -> value_and_grad over params of the 3 stored steps, with the stored noise."""
    x = {k: data[f"{preset}/{k}"] for k in ("obs", "alive", "gumbel1", "gumbel2", "w_logp", "w_value")}
    n = x["obs"].shape[1]
    queue: list = []

    def given_noise(logits, key, *, tau=1.0, argmax=False):
        assert not argmax and tau == 1.0
        y_soft = jax.nn.softmax(logits + queue.pop(0), axis=-1)
        y_hard = jax.nn.one_hot(jnp.argmax(y_soft, axis=-1), logits.shape[-1], dtype=logits.dtype)
        return y_hard + (y_soft - jax.lax.stop_gradient(y_soft))

    monkeypatch.setattr(magic_lib, "gumbel_softmax_st", given_noise)

    # The Flax module itself: policy.apply casts its inputs (carry included) to float32.
    module = policy._module()

    def loss_fn(params):
        carry = jax.tree.map(lambda c: jnp.zeros(c.shape, jnp.float64), policy.initial_carry(n))
        loss, outs = 0.0, []
        for t in range(x["obs"].shape[0]):
            queue[:] = [jnp.asarray(x["gumbel1"][t]), jnp.asarray(x["gumbel2"][t])]
            alive = np.ones(n) if t == 0 else x["alive"][t]  # step 0: the reference's info = {}
            out, carry = module.apply(
                {"params": params}, x["obs"][t], alive, carry, jax.random.key(t), None, None, 0.0, False
            )
            logp = out.dist["logits"][:, 0]
            loss = loss + (logp * x["w_logp"][t]).sum() + (out.value * x["w_value"][t]).sum()
            outs.append(
                {"logp": logp, "value": out.value, "h": carry["h"], "c": carry["c"], "graphs": out.graphs}
            )
        return loss, jax.tree.map(lambda *v: jnp.stack(v), *outs)

    return fast_jit(jax.value_and_grad(loss_fn, has_aux=True))


@pytest.mark.parametrize("preset", list(PRESETS))
def test_outputs_and_gradients_match_the_stored_reference(data, preset, monkeypatch):
    policy = _policy(data, preset)
    with jax.enable_x64(True):
        shapes = jax.eval_shape(lambda k: policy.init(k, data[f"{preset}/obs"].shape[1]), jax.random.key(0))
        run = _run(policy, data, preset, monkeypatch)
        for ws in ("init", "perturbed"):
            params = _tree(data, f"{preset}/{ws}/params/")
            assert jax.tree.structure(params) == jax.tree.structure(shapes)  # same parameters, one to one
            for p, s in zip(jax.tree.leaves(params), jax.tree.leaves(shapes), strict=True):
                assert p.shape == s.shape
            (_, outs), grads = run(params)
            want = _tree(data, f"{preset}/{ws}/out/")
            for k in ("logp", "value", "h", "c"):
                np.testing.assert_allclose(np.asarray(outs[k]), want[k], **TOL, err_msg=f"{preset}/{ws} {k}")
            if "scheduled" in want:  # graphs the Scheduler drew (before the alive mask), per call
                alive = np.asarray(data[f"{preset}/alive"]).copy()
                alive[0] = 1.0
                pair = alive[:, :, None] * alive[:, None, :]
                drawn = want["scheduled"].reshape(alive.shape[0], -1, *pair.shape[1:])
                rounds = drawn if drawn.shape[1] == 2 else np.concatenate([drawn, drawn], 1)
                np.testing.assert_allclose(np.asarray(outs["graphs"]), rounds * pair[:, None], atol=1e-12)
            want_g = _tree(data, f"{preset}/{ws}/grad/")
            for path, g in jax.tree_util.tree_flatten_with_path(grads)[0]:
                ref = want_g
                for part in path:
                    ref = ref[part.key]
                np.testing.assert_allclose(np.asarray(g), ref, **TOL, err_msg=f"{preset}/{ws} grad {path}")


def test_leaky_relu_gradient_is_torchs(data):
    x, w = data["leaky_relu/x"], data["leaky_relu/w"]
    assert (x == 0).sum() >= 2  # the point where torch (slope) and jax.nn.leaky_relu (1) differ
    with jax.enable_x64(True):
        got = jax.jit(jax.grad(lambda x: (leaky_relu(x, 0.2) * w).sum()))(jnp.asarray(x))
        jax_nn = jax.jit(jax.grad(lambda x: (jax.nn.leaky_relu(x, 0.2) * w).sum()))(jnp.asarray(x))
    np.testing.assert_array_equal(np.asarray(got), data["leaky_relu/grad"])
    assert not np.array_equal(np.asarray(jax_nn), data["leaky_relu/grad"])  # what the fix is for
