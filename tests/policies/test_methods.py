"""Properties every method must have (masking, link dropout = comm-blocked, noise, batching,
gradients) and each baseline's defining property.

Most checks of a policy go through `run_many` (one compiled jit(vmap(apply)) per policy) to keep
the suite's compile time small."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.policies import (
    METHODS,
    CommNetConfig,
    GACommConfig,
    IC3NetConfig,
    TarMACConfig,
    count_params,
    heads,
)
from magic_mj.policies import make_policy as _make
from magic_mj.spaces import continuous, discrete
from tests.policies._util import apply_fn, fast_jit, random_params, run_many, tree_close

N, OBS, HID, SPEC = 4, 7, 16, discrete(3)
SMALL_MAGIC = {
    "hid_size": HID,
    "gat_hid_size": 4,
    "gat_num_heads": 2,
    "ge_num_heads": 2,
    "gat_encoder_out_size": 8,
}
CONFIGS = {
    "magic": None,
    "nocomm": None,
    "commnet": CommNetConfig(hid_size=HID),
    "ic3net": IC3NetConfig(hid_size=HID),
    "tarmac": TarMACConfig(hid_size=HID, qk_size=4, comm_passes=2),
    "gacomm": GACommConfig(hid_size=HID, qk_hid_size=4),
}
COMM_METHODS = [m for m in METHODS if m != "nocomm"]


def make(method, spec=SPEC, **overrides):
    if method in ("magic", "nocomm"):
        overrides = {**SMALL_MAGIC, **overrides}
    return _make(method, CONFIGS[method], obs_size=OBS, action_spec=spec, **overrides)


_PARAMS = {}


def params(method):
    if method not in _PARAMS:
        _PARAMS[method] = random_params(make("magic" if method == "nocomm" else method), seed=1, scale=0.4)
    return _PARAMS[method]


def scen(policy, seed=0, alive=(1, 1, 0, 1), gate=(1, 1, 1, 1), key=0, **kw):
    """One environment's inputs, as NumPy (see _util.run_many); `key` is an int seed."""
    rng = np.random.default_rng(seed)
    carry = {
        "h": 0.5 * rng.standard_normal((N, HID), np.float32),
        "c": 0.5 * rng.standard_normal((N, HID), np.float32),
    }
    if "gate" in _carry_keys(policy):
        carry["gate"] = np.asarray(gate, np.int32)
    return {
        "obs": rng.standard_normal((N, OBS), np.float32),
        "alive": np.asarray(alive, np.float32),
        "carry": carry,
        "key": key,
        **kw,
    }


def _carry_keys(policy):
    return set(jax.eval_shape(lambda: policy.initial_carry(N)))


def with_carry(s, **changes):
    return {**s, "carry": {**s["carry"], **changes}}


def _live(s):
    return np.asarray(s["alive"]) > 0


# --- every method ---------------------------------------------------------------------------------


@pytest.mark.parametrize("method", COMM_METHODS)
def test_zero_link_mask_equals_comm_blocked_variant(method):
    policy, blocked = make(method), make(method, comm_blocked=True)
    s = scen(policy, 1, noise=0.3)
    (full, _), (link0, c_link0) = run_many(policy, params(method), [s, {**s, "link": np.zeros((N, N))}])
    [(out_blocked, c_blocked)] = run_many(blocked, params(method), [s])
    tree_close((link0, c_link0), (out_blocked, c_blocked), atol=1e-6, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(link0.graphs), 0.0)
    # and communication mattered: the full-link output is different
    assert np.abs(np.asarray(full.value) - np.asarray(out_blocked.value))[_live(s)].max() > 1e-5


@pytest.mark.parametrize("method", COMM_METHODS)
def test_partial_link_mask_cuts_exactly_those_links(method):
    policy = make(method)
    link = np.ones((N, N))
    link[0, 1:] = link[1:, 0] = 0.0  # isolate agent 0
    s = scen(policy, 2, alive=(1, 1, 1, 1), link=link)
    obs2, h2 = s["obs"].copy(), s["carry"]["h"].copy()
    obs2[1:] += 3.0
    h2[1:] += 1.0
    s2 = with_carry({**s, "obs": obs2}, h=h2)
    (out, _), (out2, _), (free, _), (free2, _) = run_many(
        policy, params(method), [s, s2, {**s, "link": None}, {**s2, "link": None}]
    )
    g = np.asarray(out.graphs)
    assert np.all(g[:, 0, 1:] == 0) and np.all(g[:, 1:, 0] == 0) and g[:, 1:, 1:].sum() > 0
    # agent 0 is cut off: what the others observe or hold can't reach it ...
    np.testing.assert_allclose(np.asarray(out2.value[0]), np.asarray(out.value[0]), rtol=1e-5, atol=1e-6)
    # ... while with all links it does
    assert abs(float(free2.value[0]) - float(free.value[0])) > 1e-5


@pytest.mark.parametrize("method", METHODS)
def test_dead_agent_has_no_influence_and_no_edges(method):
    policy = make(method)
    s = scen(policy, 3, key=4)
    obs2, h2, c2 = s["obs"].copy(), s["carry"]["h"].copy(), s["carry"]["c"].copy()
    obs2[2], h2[2], c2[2] = 50.0, 3.0, -3.0
    s2 = with_carry({**s, "obs": obs2}, h=h2, c=c2)
    (out, new), (out2, new2) = run_many(policy, params(method), [s, s2])
    live = _live(s)
    for a, b in [
        (out.dist["logits"], out2.dist["logits"]),
        (out.value, out2.value),
        (new["h"], new2["h"]),
        (out.comm_logp, out2.comm_logp),
    ]:
        np.testing.assert_allclose(np.asarray(a)[live], np.asarray(b)[live], rtol=1e-5, atol=1e-6)
    g = np.asarray(out.graphs)
    assert g.shape == (policy.n_rounds, N, N)
    assert np.all(g[:, 2, :] == 0) and np.all(g[:, :, 2] == 0)
    np.testing.assert_array_equal(g, np.asarray(out2.graphs))
    assert abs(float(out.value[2]) - float(out2.value[2])) > 1e-4  # the dead agent's own row did change


@pytest.mark.parametrize("method", ["commnet", "ic3net", "tarmac"])
def test_permutation_equivariance(method):
    """MAGIC's is in test_magic.py. GA-Comm is left out on purpose: its bi-LSTM reads the other
    agents in index order (as in the reference), so it is not permutation-equivariant."""
    policy = make(method)
    perm = np.asarray([3, 1, 0, 2])

    def pm(x):
        return x[perm]

    pairs = []
    for seed in range(4):
        s = scen(policy, 5 + seed, gate=(1, 0, 1, 1))
        sp = {
            **s,
            "obs": pm(s["obs"]),
            "alive": pm(s["alive"]),
            "carry": jax.tree.map(pm, s["carry"]),
            "key": 9,
        }
        pairs += [s, sp]
    outs = run_many(policy, params(method), pairs, deterministic=True)
    nontrivial = 0
    for k in range(4):
        (out, new), (outp, newp) = outs[2 * k], outs[2 * k + 1]
        live = _live(pairs[2 * k])
        nontrivial += 0 < np.asarray(out.graphs)[:, live][:, :, live].mean() < 1
        want = out.replace(
            dist=jax.tree.map(pm, out.dist),
            value=pm(out.value),
            comm_action=pm(out.comm_action),
            comm_logp=pm(out.comm_logp),
            comm_entropy=pm(out.comm_entropy),
            graphs=out.graphs[:, perm][:, :, perm],
        )
        tree_close((outp, newp), (want, jax.tree.map(pm, new)), atol=1e-5)
    assert method == "commnet" or nontrivial > 0  # the graphs were neither empty nor complete


@pytest.mark.parametrize("method", METHODS)
def test_message_noise(method):
    policy = make(method)
    s = scen(policy, 6)
    (clean, _), (noisy, _) = run_many(policy, params(method), [s, {**s, "noise": 1.0}])
    diff = np.abs(np.asarray(noisy.value) - np.asarray(clean.value))[_live(s)].max()
    if method == "nocomm":
        assert diff == 0.0
    else:
        assert diff > 1e-4
    if method == "magic":  # a Python 0 skips the noise entirely and equals the traced zero (unbatched jit)
        single, _ = apply_fn(policy)(params(method), s["obs"], s["alive"], s["carry"], s["key"])
        tree_close(single, clean, atol=1e-5)


@pytest.mark.parametrize("method", METHODS)
def test_batched_envs_are_independent_and_typed(method):
    policy = make(method)
    envs = [scen(policy, 10 + e, alive=a) for e, a in enumerate([(1, 1, 1, 1), (1, 0, 1, 0), (0, 1, 1, 1)])]
    outs = run_many(policy, params(method), envs + envs[::-1])
    for e in range(3):  # the same env in another batch slot, next to other envs: the same result
        tree_close(outs[e], outs[5 - e], atol=1e-6)
    out, new = outs[0]
    assert out.value.shape == (N,) and out.dist["logits"].shape == (N, 1, 3)
    assert out.graphs.shape == (policy.n_rounds, N, N) and out.graphs.dtype == jnp.float32
    assert out.comm_action.dtype == jnp.int32 and out.comm_logp.dtype == jnp.float32
    init = jax.eval_shape(lambda: policy.initial_carry(N))
    assert jax.tree.structure(new) == jax.tree.structure(init)
    assert all(
        a.dtype == b.dtype and a.shape == b.shape
        for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(init), strict=True)
    )


@pytest.mark.parametrize("method", ["commnet", "ic3net", "tarmac", "gacomm"])  # MAGIC: test_magic.py
def test_gradients_reach_the_communication_modules(method):
    policy = make(method)
    s = scen(policy, 7)
    obs, alive, carry = s["obs"], s["alive"], s["carry"]

    def loss(q, obs, alive, carry):
        out, _ = policy.apply(q, obs, alive, carry, jax.random.key(1))
        lp = heads.log_prob(SPEC, out.dist, jnp.asarray([0, 2, 1, 1])) + out.comm_logp
        return -(alive * lp * jnp.asarray([1.0, -1.0, 2.0, 0.5])).sum() + (alive * out.value**2).sum()

    g = jax.device_get(fast_jit(jax.grad(loss))(params(method), obs, alive, carry))
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(g))
    comm_blocks = {
        "commnet": ["C_modules_0"],
        "ic3net": ["C_modules_0", "gate_head"],
        "tarmac": ["state2query", "state2key", "state2value", "C_modules_1", "gate_head"],
        "gacomm": ["hard_attn_lstm", "hard_attn_linear", "wq", "wk"],
    }[method]
    for block in comm_blocks:
        assert sum(float(np.abs(x).sum()) for x in jax.tree.leaves(g[block])) > 0, block


def test_continuous_actions():
    spec = continuous(2, -1.0, 1.0)
    policy = make("commnet", spec=spec)
    [(out, _)] = run_many(policy, random_params(policy), [scen(policy)])
    assert out.dist["mean"].shape == (N, 2) and out.dist["log_std"].shape == (N, 2)
    a = fast_jit(lambda d: heads.sample(spec, d, jax.random.key(0)))(out.dist)
    assert a.shape == (N, 2) and np.all(np.abs(np.asarray(a)) < 1)


def test_baseline_parameter_counts_pp_medium_sizes():
    """hid 128, obs 936, 5 actions. The reference also allocates unused modules, left out here:
    `hidd_encoder` (16,512) in all four baselines and, in GA-Comm, `C_modules` (16,512)."""

    def n(method, cfg):
        pol = _make(method, cfg, obs_size=936, action_spec=discrete(5))
        return count_params(jax.eval_shape(lambda k: pol.init(k, 5), jax.random.key(0)))

    lstm = 4 * 128 * 256 + 8 * 128
    base = (936 * 128 + 128) + lstm + (128 * 128 + 128) + (128 * 5 + 5) + 129
    assert n("commnet", CommNetConfig()) == base == 269_318
    assert n("ic3net", IC3NetConfig()) == base + 258
    assert n("tarmac", TarMACConfig()) == base + 258 + 2 * (128 * 16 + 16) + (128 * 128 + 128)
    bilstm = 2 * (4 * 256 * (256 + 256) + 8 * 256)
    assert (
        n("gacomm", GACommConfig())
        == (936 * 128 + 128) + lstm + bilstm + (512 * 2 + 2) + 2 * (128 * 16 + 16) + (256 * 5 + 5) + 257
        == 1_311_400
    )


# --- CommNet / IC3Net ---------------------------------------------------------------------------


_INTER = {}


def _intermediates(policy, p, s):
    if policy not in _INTER:
        _INTER[policy] = fast_jit(
            lambda p, o, a, c, k: policy.apply_with_intermediates(p, o, a, c, jax.random.key(k))
        )
    return jax.device_get(_INTER[policy](p, s["obs"], s["alive"], s["carry"], s["key"]))


@pytest.mark.parametrize(
    "method,alive,gate", [("commnet", (1, 1, 0, 1), None), ("ic3net", (1, 1, 1, 1), (1, 1, 0, 1))]
)
def test_commnet_message_is_mean_of_other_talking_agents(method, alive, gate):
    """CommNet: message to i = sum over the other alive j of h_j / (n_alive - 1). IC3Net: a
    closed gate masks the agent as sender AND receiver (the count n_alive still includes it)."""
    policy = make(method)
    s = scen(policy, 8, alive=alive, gate=gate or (1, 1, 1, 1))
    _, _, inter = _intermediates(policy, params(method), s)
    got = np.asarray(inter["comm_in"][0])
    h, a = np.asarray(s["carry"]["h"]), np.asarray(s["alive"])
    talk = a * (np.asarray(gate) if gate else 1)
    for i in range(N):
        others = [j for j in range(N) if j != i and talk[j] and talk[i]]
        want = h[others].sum(0) / (a.sum() - 1) if others else np.zeros(HID)
        np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-6)
    assert np.abs(got[0]).max() > 0
    if gate:
        np.testing.assert_array_equal(got[2], 0.0)


def test_commnet_sum_mode_and_ic3net_closed_gate_hides_the_agent():
    summed = make("commnet", comm_mode="sum")
    s = scen(summed, 8)
    _, _, inter = _intermediates(summed, params("commnet"), s)
    h = np.asarray(s["carry"]["h"])
    np.testing.assert_allclose(np.asarray(inter["comm_in"][0][0]), h[1] + h[3], rtol=1e-5, atol=1e-6)

    policy = make("ic3net")
    s = scen(policy, 9, alive=(1, 1, 1, 1), gate=(1, 1, 0, 1))
    h2 = s["carry"]["h"].copy()
    h2[2] += 2.0
    s2 = with_carry(s, h=h2)
    opened = [with_carry(x, gate=np.ones(N, np.int32)) for x in (s, s2)]
    (a, _), (b, _), (c, _), (d, _) = run_many(policy, params("ic3net"), [s, s2, *opened])
    g = np.asarray(a.graphs[0])
    assert np.all(g[2] == 0) and np.all(g[:, 2] == 0) and g[0, 1] == 1
    np.testing.assert_allclose(np.asarray(b.value)[[0, 1, 3]], np.asarray(a.value)[[0, 1, 3]], atol=1e-6)
    assert (
        np.abs(np.asarray(d.value) - np.asarray(c.value))[[0, 1, 3]].max() > 1e-5
    )  # once open, it reaches them


@pytest.mark.parametrize("method", ["ic3net", "tarmac"])
def test_gate_is_kept_for_the_next_step_and_rescored(method):
    policy = make(method)
    p = params(method)
    s = scen(policy, 11, key=3)
    init = jax.device_get(policy.initial_carry(N))
    assert np.all(init["gate"] == 0) and init["gate"].dtype == np.int32  # silent at t = 0, as the reference
    (first, _), (out, new) = run_many(policy, p, [{**s, "carry": init}, s])
    np.testing.assert_array_equal(np.asarray(first.graphs), 0.0)
    np.testing.assert_array_equal(np.asarray(new["gate"]), np.asarray(out.comm_action))
    flipped = 1 - out.comm_action
    out_f, new_f = apply_fn(policy)(p, s["obs"], s["alive"], s["carry"], s["key"], comm_action=flipped)
    np.testing.assert_array_equal(np.asarray(new_f["gate"]), np.asarray(flipped))
    np.testing.assert_allclose(
        np.exp(np.asarray(out.comm_logp)) + np.exp(np.asarray(out_f.comm_logp)), 1.0, rtol=1e-5
    )
    ent = -(np.exp(out.comm_logp) * out.comm_logp + np.exp(out_f.comm_logp) * out_f.comm_logp)
    np.testing.assert_allclose(np.asarray(out.comm_entropy), np.asarray(ent), rtol=1e-5)
    tree_close(out.dist, out_f.dist, atol=1e-6)  # re-scoring the gate doesn't change this step's actions
    # deterministic: the more likely gate, whatever the key
    (d1, _), (d2, _) = run_many(policy, p, [s, {**s, "key": 8}], deterministic=True)
    np.testing.assert_array_equal(np.asarray(d1.comm_action), np.asarray(d2.comm_action))
    assert np.all(np.asarray(d1.comm_logp) >= math.log(0.5) - 1e-6)
    one = make(method, comm_action_one=True)
    [(_, c1)] = run_many(one, p, [s])
    np.testing.assert_array_equal(np.asarray(c1["gate"]), 1)


def test_methods_without_gate_report_ones():
    for method in ("magic", "commnet", "gacomm"):
        policy = make(method)
        [(out, _)] = run_many(policy, params(method), [scen(policy, 12)])
        np.testing.assert_array_equal(np.asarray(out.comm_action), 1)
        np.testing.assert_array_equal(np.asarray(out.comm_logp), 0.0)


# --- TarMAC, GA-Comm -----------------------------------------------------------------------------


def test_tarmac_attention_rows_sum_to_one_over_allowed_senders():
    policy = make("tarmac")
    s = scen(policy, 13, gate=(1, 0, 1, 1))
    out, _, inter = _intermediates(policy, params("tarmac"), s)
    atts = np.asarray(inter["attention"])
    assert atts.shape == (2, N, N)  # two rounds
    allowed = np.asarray(s["alive"]) * np.asarray(
        s["carry"]["gate"]
    )  # senders: alive and talking, self included
    for att in atts:
        np.testing.assert_allclose(att.sum(-1), 1.0, rtol=1e-5)  # every receiver has a sender
        assert np.all(att[:, allowed == 0] == 0)
        assert np.all(att[:, allowed > 0] > 0)
    # a silent but alive agent (1) still receives; the dead one (2) gets nothing (graph row zero)
    g = np.asarray(out.graphs[0])
    assert g[1].sum() > 0 and g[2].sum() == 0 and g[:, 1].sum() == 0
    # nobody allowed: rows are zero, not uniform
    _, _, inter0 = _intermediates(policy, params("tarmac"), with_carry(s, gate=np.zeros(N, np.int32)))
    np.testing.assert_array_equal(np.asarray(inter0["attention"]), 0.0)


def test_gacomm_hard_mask_zeros_the_soft_weights():
    policy = make("gacomm")
    base = scen(policy, 14, alive=(1, 1, 1, 1))
    found = False
    for key in range(6):
        out, _, inter = _intermediates(policy, params("gacomm"), {**base, "key": key})
        hard, w = np.asarray(out.graphs[0]), np.asarray(inter["attention"][0])
        assert set(np.unique(hard)) <= {0.0, 1.0} and np.all(np.diag(hard) == 0)
        assert np.all(w[hard == 0] == 0) and np.all(w[hard == 1] > 0)
        found |= bool(0 < hard.mean() < 0.75)
    assert found  # some of the sampled graphs were neither empty nor complete
    complete = make("gacomm", comm_action_one=True)
    [(out1, _)] = run_many(
        complete, params("gacomm"), [{**base, "alive": np.asarray([1, 0, 1, 1], np.float32)}]
    )
    want = (1 - np.eye(N)) * np.outer([1, 0, 1, 1], [1, 0, 1, 1])
    np.testing.assert_array_equal(np.asarray(out1.graphs[0]), want)
