"""The numpy forward pass of an exported experiment computes what the Flax policies compute.

Each case runs a few recurrent steps of the Flax policy and of `NumpyPolicy` on the same random
observations (one agent dead), with the same Gumbel noise where a method samples a hard graph
(MAGIC's Scheduler, GA-Comm's hard attention: `jax.random.gumbel` is replaced by a recorder that
hands the numpy side the very draws Flax used), and compares the action distributions, values,
graphs and LSTM states to 1e-5.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj import policies, runs, spaces
from magic_mj.robotarium import numpy_policy

TOL = 1e-5


def _action(spec):
    return {"kind": spec.kind, "n_actions": spec.n_actions, "n_heads": spec.n_heads, "dim": spec.dim,
            "low": spec.low, "high": spec.high}  # fmt: skip


def _compare(monkeypatch, policy, params, n_agents, steps=2, deterministic=False):
    """Largest |Flax - numpy| over dists, values, graphs and carries of `steps` steps."""
    nump = numpy_policy.NumpyPolicy(policy.name, dataclasses.asdict(policy.config), _action(policy.action_spec),
                                    numpy_policy.flatten_params(params))  # fmt: skip
    draws = []

    def recorded_gumbel(key, shape, dtype=jnp.float32):
        g = np.random.default_rng(len(draws)).gumbel(size=shape).astype(np.float32)
        draws.append(g)
        return jnp.asarray(g, dtype)

    monkeypatch.setattr(jax.random, "gumbel", recorded_gumbel)
    rng = np.random.default_rng(0)
    alive = np.ones(n_agents, np.float32)
    alive[-1] = 0.0
    carry, ncarry = policy.initial_carry(n_agents), nump.initial_carry(n_agents)
    worst, graphs_seen = 0.0, 0.0
    for t in range(steps):
        obs = rng.normal(size=(n_agents, policy.obs_size)).astype(np.float32)
        start = len(draws)
        out, carry = policy.apply(params, obs, alive, carry, jax.random.key(t), deterministic=deterministic)
        used = iter(draws[start:])
        nout, ncarry = nump.forward(
            obs, alive, ncarry, deterministic=deterministic, gumbel=lambda shape, used=used: next(used)
        )
        pairs = [(out.dist[k], nout["dist"][k]) for k in out.dist]
        pairs += [
            (out.value, nout["value"]),
            (out.graphs, nout["graphs"]),
            (carry["h"], ncarry["h"]),
            (carry["c"], ncarry["c"]),
        ]
        worst = max([worst] + [float(np.max(np.abs(np.asarray(a) - b))) for a, b in pairs])
        if "gate" in carry:
            np.testing.assert_array_equal(np.asarray(carry["gate"]), ncarry["gate"])
        graphs_seen += float(np.sum(nout["graphs"]))
    return worst, graphs_seen


def test_shipped_magic_policy_matches_flax_with_sampled_graphs(monkeypatch):
    loaded = runs.load_run(runs.pretrained_dir())
    worst, graphs = _compare(monkeypatch, loaded.policy, loaded.params, loaded.env.n_agents, steps=3)
    assert worst < TOL
    assert graphs > 0  # the sampled graphs had edges: the comparison covered the message path


@pytest.mark.parametrize(
    "method, config, spec, deterministic",
    [
        ("magic", policies.pp_medium(hid_size=16, gat_hid_size=8, gat_encoder_out_size=8, variant="paper"),
         spaces.continuous(2, -15.0, 15.0), False),
        ("magic", policies.tj(hid_size=16, gat_hid_size=8), spaces.discrete(9), True),
        ("commnet", policies.CommNetConfig(hid_size=16, comm_passes=2), spaces.discrete(9), True),
        ("ic3net", policies.IC3NetConfig(hid_size=16), spaces.discrete(5, n_heads=2), True),
        ("tarmac", policies.TarMACConfig(hid_size=16), spaces.continuous(2, -15.0, 15.0), True),
        ("gacomm", policies.GACommConfig(hid_size=8), spaces.discrete(9), False),
    ],
)  # fmt: skip
def test_baselines_match_flax(monkeypatch, method, config, spec, deterministic):
    policy = policies.make_policy(method, config, obs_size=12, action_spec=spec)
    params = policy.init(jax.random.key(1), 4)
    worst, _ = _compare(monkeypatch, policy, params, 4, deterministic=deterministic)
    assert worst < TOL


def test_greedy_actions_follow_the_distribution():
    nump = numpy_policy.NumpyPolicy("commnet", {"hid_size": 4, "comm_passes": 1, "comm_mode": "avg", "comm_blocked": False},
                                    {"kind": "discrete", "n_actions": 3, "n_heads": 1}, {})  # fmt: skip
    logits = np.log(np.array([[[0.1, 0.7, 0.2]], [[0.6, 0.3, 0.1]]], np.float32))
    np.testing.assert_array_equal(nump.act({"dist": {"logits": logits}}, deterministic=True), [1, 0])
    draws = np.stack([nump.act({"dist": {"logits": logits}}, np.random.default_rng(s)) for s in range(2000)])
    np.testing.assert_allclose(np.mean(draws[:, 0] == 1), 0.7, atol=0.04)
    cont = numpy_policy.NumpyPolicy("commnet", {"hid_size": 4}, {"kind": "continuous", "dim": 2, "low": -15.0,
                                    "high": 15.0, "bound": "tanh"}, {})  # fmt: skip
    a = cont.act(
        {"dist": {"mean": np.array([[0.0, 100.0]]), "log_std": np.zeros((1, 2))}}, deterministic=True
    )
    np.testing.assert_allclose(a, [[0.0, 15.0]])


def test_sigmoid_matches_jax_and_does_not_overflow_on_large_gates():
    """MAGIC's gates see pre-activations far below -88 (float32 exp(-x) overflows there): the exported
    forward pass must give 0 and 1 at the ends without a RuntimeWarning, and jax's values elsewhere."""
    x = np.array([-1e4, -200.0, -30.0, -1.5, 0.0, 0.7, 40.0, 1e4], np.float32)
    with np.errstate(all="raise"):
        got = numpy_policy.sigmoid(x)
    np.testing.assert_allclose(got, np.asarray(jax.nn.sigmoid(jnp.asarray(x))), rtol=1e-6, atol=1e-7)
    assert got[0] == 0.0 and got[-1] == 1.0


def test_unknown_method_and_missing_weights_are_named():
    with pytest.raises(ValueError, match="unsupported policy method 'qmix'"):
        numpy_policy.NumpyPolicy(
            "qmix", {"hid_size": 4}, {"kind": "discrete", "n_actions": 2, "n_heads": 1}, {}
        )
    nump = numpy_policy.NumpyPolicy("commnet", {"hid_size": 4, "comm_passes": 1, "comm_mode": "avg", "comm_blocked": False},
                                    {"kind": "discrete", "n_actions": 2, "n_heads": 1}, {})  # fmt: skip
    with pytest.raises(KeyError, match="encoder/kernel"):
        nump.forward(np.zeros((2, 3)), np.ones(2), nump.initial_carry(2))
