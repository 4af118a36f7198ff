"""MAGIC: parameter counts of the reference presets, agreement with a NumPy transcription of
`magic.py`, the straight-through Scheduler, masking, equivariance and the config switches."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.policies import count_params, heads, make_policy
from magic_mj.policies.common import gumbel_softmax_st
from magic_mj.policies.magic import MagicConfig, MagicPolicy, grf, pp_hard, pp_medium, tj
from magic_mj.spaces import discrete
from tests.policies import _reference as ref
from tests.policies._util import apply_fn, fast_jit, random_params

N, OBS, SPEC = 4, 7, discrete(3)
SMALL = {"hid_size": 16, "gat_hid_size": 4, "gat_num_heads": 2, "ge_num_heads": 2, "gat_encoder_out_size": 8}


def small(preset=pp_medium, **kw):
    kw = {**SMALL, **kw}
    if preset is grf:
        kw["gat_num_heads"], kw["gat_hid_size"] = 1, 16
    return preset(**kw)


def policy_of(cfg, name="magic"):
    return MagicPolicy(config=cfg, obs_size=OBS, action_spec=SPEC, name=name)


_PARAMS = {}


def params_of(policy, seed=0):
    """Random parameters of the policy's structure (see _util.random_params), cached per config."""
    k = (
        dataclasses.replace(
            policy.config, comm_blocked=False, deterministic_scheduler="sample", variant="reference"
        ),
        seed,
    )
    if k not in _PARAMS:
        _PARAMS[k] = random_params(policy, seed, scale=0.4)
    return _PARAMS[k]


def inputs(seed=0, alive=(1, 1, 0, 1)):
    """NumPy inputs of one env (no eager JAX ops on the test side: each would cost a compile)."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((N, OBS), np.float32)
    carry = {
        "h": 0.5 * rng.standard_normal((N, 16), np.float32),
        "c": 0.5 * rng.standard_normal((N, 16), np.float32),
    }
    return obs, np.asarray(alive, np.float32), carry


@fast_jit
def _gumbels(seed):
    ks = jax.random.split(
        jax.random.key(seed), 4
    )  # MagicNet's split: scheduler 1, scheduler 2, noise 0, noise 1
    return jax.random.gumbel(ks[0], (N, N, 2)), jax.random.gumbel(ks[1], (N, N, 2))


def shapes_count(policy, n=5):
    return jax.eval_shape(lambda k: policy.init(k, n), jax.random.key(0))


# --- parameter counts (magic.md 1.7 and the peer measurement) ------------------------------------


def test_param_count_pp_medium_exact_with_blocks():
    p = make_policy("magic", pp_medium(), obs_size=936, action_spec=discrete(5))
    shapes = shapes_count(p)
    assert count_params(shapes) == 323_114
    blocks = {k: count_params(v) for k, v in shapes.items()}
    assert blocks == {
        "obs_encoder": 119_936,
        "lstm_cell": 132_096,  # 4*128*(128+128) + 2*4*128: PyTorch's b_ih and b_hh
        "gat_encoder": 33_312,
        "sub_processor1": 16_768,
        "sub_processor2": 16_768,
        "sub_scheduler_mlp1": 1_346,
        "sub_scheduler_mlp2": 1_346,
        "action_head": 1_285,
        "value_head": 257,
    }


def test_param_count_grf_and_pp_hard():
    assert (
        count_params(shapes_count(make_policy("magic", grf(), obs_size=25, action_spec=discrete(19)), 3))
        == 241_782
    )
    assert (
        count_params(
            shapes_count(make_policy("magic", pp_hard(), obs_size=3636, action_spec=discrete(5)), 10)
        )
        == 667_240
    )
    # no scheduler parameters exist without a learned graph (TJ)
    tj_shapes = shapes_count(make_policy("magic", tj(), obs_size=137, action_spec=discrete(2)))
    assert not any(k.startswith(("sub_scheduler", "gat_encoder")) for k in tj_shapes)


# --- agreement with the reference computation ---------------------------------------------------


@pytest.mark.parametrize(
    "cfg",
    [
        small(),
        small(tj),
        small(grf),
        small(directed=False, use_gat_encoder=False, learn_second_graph=True, gat_encoder_normalize=True),
        small(self_loop_type1=0, self_loop_type2=1, first_gat_normalize=False),
    ],
    ids=["pp_medium", "tj", "grf", "undirected_no_encoder", "self_loops_0_1"],
)
def test_matches_numpy_transcription_of_reference(cfg):
    policy = policy_of(cfg)
    params = params_of(policy)
    obs, alive, carry = inputs(1)
    out, new = apply_fn(policy)(params, obs, alive, carry, 7)
    g1, g2 = (np.asarray(g, np.float64) for g in _gumbels(7))
    logp, value, h, c, adj1, adj2 = ref.magic_forward(cfg, params, obs, alive, carry["h"], carry["c"], g1, g2)
    np.testing.assert_array_equal(np.asarray(out.graphs[0]), adj1)
    np.testing.assert_array_equal(np.asarray(out.graphs[1]), adj2)
    np.testing.assert_allclose(np.asarray(new["h"]), h, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(new["c"]), c, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.dist["logits"][:, 0]), logp, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.value), value, rtol=1e-4, atol=1e-5)
    if cfg.uses_scheduler:
        assert 0 < float(out.graphs.mean()) < 1  # the check saw a non-trivial graph
    assert out.value.dtype == jnp.float32 and out.dist["logits"].dtype == jnp.float32


# --- the Scheduler --------------------------------------------------------------------------------


def test_gumbel_straight_through_forward_exact_backward_soft():
    logits = 3.0 * np.random.default_rng(0).standard_normal((50, 2)).astype(np.float32)

    @fast_jit
    def f(lg):
        key = jax.random.key(1)
        w = jnp.arange(50.0)
        g = jax.random.gumbel(key, lg.shape)
        y = gumbel_softmax_st(lg, key)
        grad_st = jax.grad(lambda x: (gumbel_softmax_st(x, key)[:, 1] * w).sum())(lg)
        grad_soft = jax.grad(lambda x: (jax.nn.softmax(x + g, axis=-1)[:, 1] * w).sum())(lg)
        return y, grad_st, grad_soft, gumbel_softmax_st(lg, None, argmax=True)

    y, grad_st, grad_soft, ya = jax.device_get(f(logits))
    assert set(np.unique(y)) <= {0.0, 1.0}
    np.testing.assert_array_equal(y.sum(-1), 1.0)
    np.testing.assert_allclose(grad_st, grad_soft, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(ya.argmax(-1), logits.argmax(-1))
    assert 0 < y[:, 1].mean() < 1


def test_graphs_are_exactly_binary_and_masked():
    policy = policy_of(small())
    obs, alive, carry = inputs(2)
    for seed in range(3):
        out, _ = apply_fn(policy)(params_of(policy), obs, alive, carry, seed)
        g = np.asarray(out.graphs)
        assert set(np.unique(g)) <= {0.0, 1.0}
        assert np.all(g[:, 2, :] == 0) and np.all(g[:, :, 2] == 0)  # agent 2 is dead


def _loss(policy, params, obs, alive, carry, key):
    out, _ = policy.apply(params, obs, alive, carry, jax.random.key(key))
    lp = heads.log_prob(SPEC, out.dist, jnp.asarray([0, 1, 2, 1]))
    adv = jnp.asarray([1.0, -2.0, 0.5, 1.5])
    return -(alive * adv * lp).sum() + 0.01 * (alive * (out.value - 1.0) ** 2).sum()


def _grads(cfg):
    policy = policy_of(cfg)
    obs, alive, carry = inputs(3, alive=(1, 1, 1, 1))
    g = fast_jit(jax.grad(lambda p, o, a, c: _loss(policy, p, o, a, c, 5)))(
        params_of(policy), obs, alive, carry
    )
    return jax.device_get(g)


def _norm(tree):
    return float(sum(np.abs(x).sum() for x in jax.tree.leaves(tree)))


def test_policy_loss_trains_the_scheduler():
    g = _grads(small())
    for block in ("sub_scheduler_mlp1", "sub_scheduler_mlp2", "gat_encoder"):
        assert _norm(g[block]) > 0, block
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(g))


def test_no_scheduler_gradient_without_learned_graphs():
    complete = small(first_graph_complete=True, second_graph_complete=True)
    g = _grads(complete)
    assert not any(k.startswith("sub_scheduler") for k in g)  # no scheduler at all ...
    assert _norm(g["gat_encoder"]) == 0.0 if "gat_encoder" in g else True
    assert _norm(g["sub_processor1"]) > 0  # ... while the message processor still learns
    # blocked communication: the scheduler exists but the graph is multiplied by 0
    gb = _grads(small(comm_blocked=True))
    assert _norm(gb["sub_scheduler_mlp1"]) == 0.0 and _norm(gb["sub_scheduler_mlp2"]) == 0.0
    assert _norm(gb["obs_encoder"]) > 0


def test_first_graph_complete_with_learned_second_graph():
    """The reference crashes here (encoded_state1 undefined); the port encodes for scheduler 2."""
    cfg = small(first_graph_complete=True)
    policy = policy_of(cfg)
    obs, alive, carry = inputs(4)
    out, _ = apply_fn(policy)(params_of(policy), obs, alive, carry, 0)
    expected = np.outer(np.asarray(alive), np.asarray(alive))
    np.testing.assert_array_equal(np.asarray(out.graphs[0]), expected)
    assert "sub_scheduler_mlp2" in params_of(policy) and "sub_scheduler_mlp1" not in params_of(policy)


# --- masking and symmetry ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "cfg", [small(), small(tj), small(grf, variant="paper")], ids=["pp_medium", "tj", "paper"]
)
def test_dead_agent_observation_has_no_effect(cfg):
    policy = policy_of(cfg)
    params = params_of(policy)
    obs, alive, carry = inputs(5)
    out, new = apply_fn(policy)(params, obs, alive, carry, 3)
    obs2 = obs.copy()
    obs2[2] = 100.0 * np.random.default_rng(9).standard_normal(OBS)
    carry2 = jax.tree.map(lambda x: x.copy(), carry)
    carry2["h"][2], carry2["c"][2] = 7.0, -7.0
    out2, new2 = apply_fn(policy)(params, obs2, alive, carry2, 3)
    live = np.asarray(alive) > 0
    for a, b in [(out.dist["logits"], out2.dist["logits"]), (out.value, out2.value), (new["h"], new2["h"])]:
        np.testing.assert_allclose(np.asarray(a)[live], np.asarray(b)[live], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.graphs), np.asarray(out2.graphs))
    assert not np.allclose(
        np.asarray(out.value)[2], np.asarray(out2.value)[2]
    )  # the dead agent itself did change


def test_permutation_equivariance():
    """With the scheduler's argmax the forward is deterministic; equivariance of the sampled version
    follows because the Gumbel noise is i.i.d. over (i, j)."""
    cfg = small(deterministic_scheduler="argmax")
    policy = policy_of(cfg)
    perm = np.asarray([2, 0, 3, 1])
    found = False
    for seed in range(4):
        params = params_of(policy, seed)
        obs, alive, carry = inputs(10 + seed)
        out, new = apply_fn(policy)(params, obs, alive, carry, 0, deterministic=True)
        g = np.asarray(out.graphs)
        if not 0 < g[:, alive > 0][:, :, alive > 0].mean() < 1:
            continue  # a trivial graph would make the check weak
        found = True
        pc = jax.tree.map(lambda x: x[perm], carry)
        outp, newp = apply_fn(policy)(params, obs[perm], alive[perm], pc, 1, deterministic=True)
        np.testing.assert_allclose(
            np.asarray(outp.dist["logits"]), np.asarray(out.dist["logits"])[perm], atol=1e-5
        )
        np.testing.assert_allclose(np.asarray(outp.value), np.asarray(out.value)[perm], atol=1e-5)
        np.testing.assert_allclose(np.asarray(newp["h"]), np.asarray(new["h"])[perm], atol=1e-5)
        np.testing.assert_array_equal(np.asarray(outp.graphs), g[:, perm][:, :, perm])
    assert found


def test_deterministic_modes():
    obs, alive, carry = inputs(6)
    ref_policy = policy_of(small())  # the reference: graphs stay sampled in deterministic mode
    arg_policy = policy_of(small(deterministic_scheduler="argmax"))
    params = params_of(ref_policy)
    g_ref = [
        apply_fn(ref_policy)(params, obs, alive, carry, s, deterministic=True)[0].graphs for s in range(4)
    ]
    assert any(not np.array_equal(g_ref[0], g) for g in g_ref[1:])
    outs = [apply_fn(arg_policy)(params, obs, alive, carry, s, deterministic=True)[0] for s in range(2)]
    np.testing.assert_array_equal(np.asarray(outs[0].graphs), np.asarray(outs[1].graphs))
    np.testing.assert_array_equal(np.asarray(outs[0].value), np.asarray(outs[1].value))


def test_undirected_argmax_graph_is_symmetric():
    cfg = small(directed=False, deterministic_scheduler="argmax")
    policy = policy_of(cfg)
    obs, alive, carry = inputs(7, alive=(1, 1, 1, 1))
    out, _ = apply_fn(policy)(params_of(policy), obs, alive, carry, 0, deterministic=True)
    g = np.asarray(out.graphs[0])
    np.testing.assert_array_equal(g, g.T)


def test_paper_variant_changes_the_function_not_the_parameters():
    ref_p, paper_p = policy_of(small()), policy_of(small(variant="paper"))
    params = params_of(ref_p)
    assert jax.tree.structure(params) == jax.tree.structure(params_of(paper_p))
    obs, alive, carry = inputs(8)
    a, _ = apply_fn(ref_p)(params, obs, alive, carry, 0)
    b, _ = apply_fn(paper_p)(params, obs, alive, carry, 0)
    assert np.isfinite(np.asarray(b.value)).all()
    assert np.abs(np.asarray(a.value) - np.asarray(b.value)).max() > 1e-6


def test_comm_init_zeros():
    cfg = small(pp_hard, learn_second_graph=True, comm_init="zeros", message_encoder=True)
    p = jax.device_get(fast_jit(lambda s: policy_of(cfg).init(jax.random.key(s), N))(0))
    for name in ("message_encoder", "message_decoder"):
        np.testing.assert_array_equal(p[name]["kernel"], 0.0)
        assert np.abs(np.asarray(p[name]["bias"])).max() > 0
    for name in ("sub_scheduler_mlp1", "sub_scheduler_mlp2"):
        assert _norm(p[name]) == 0.0
    # The reference at HEAD zeroes without learn_second_graph too (`if args.comm_init == 'zeros'`):
    # pp_hard reuses G1, so only mlp1 exists, and it is zero; the uniform init is not.
    cfg = small(pp_hard, comm_init="zeros", message_encoder=True)
    p = jax.device_get(fast_jit(lambda s: policy_of(cfg).init(jax.random.key(s), N))(0))
    assert "sub_scheduler_mlp2" not in p and _norm(p["sub_scheduler_mlp1"]) == 0.0
    np.testing.assert_array_equal(p["message_encoder"]["kernel"], 0.0)
    p = jax.device_get(fast_jit(lambda s: policy_of(small(pp_hard)).init(jax.random.key(s), N))(0))
    assert _norm(p["sub_scheduler_mlp1"]) > 0


def test_bad_configs():
    with pytest.raises(ValueError, match="self_loop_type1"):
        MagicConfig(self_loop_type1=3)
    with pytest.raises(ValueError, match="variant"):
        MagicConfig(variant="thesis")
    with pytest.raises(ValueError, match="init"):
        MagicConfig(init="xavier")
    with pytest.raises(ValueError, match="deterministic_scheduler"):
        MagicConfig(deterministic_scheduler="greedy")
    with pytest.raises(ValueError, match="MagicConfig"):
        MagicPolicy(config=object(), obs_size=3, action_spec=SPEC, name="magic")
