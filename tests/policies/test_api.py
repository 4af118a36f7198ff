"""make_policy, the Policy interface and input validation."""

import dataclasses

import jax
import numpy as np
import pytest

from magic_mj.policies import (
    METHODS,
    CommNetConfig,
    GACommConfig,
    IC3NetConfig,
    MagicConfig,
    TarMACConfig,
    count_params,
    make_policy,
    pp_medium,
)
from magic_mj.policies.base import PolicyOutput
from magic_mj.spaces import discrete
from tests.policies._util import fast_jit, param_shapes

SPEC = discrete(3)
SMALL = {
    "magic": {
        "hid_size": 8,
        "gat_hid_size": 4,
        "gat_num_heads": 2,
        "ge_num_heads": 2,
        "gat_encoder_out_size": 4,
    },
    "nocomm": {
        "hid_size": 8,
        "gat_hid_size": 4,
        "gat_num_heads": 2,
        "ge_num_heads": 2,
        "gat_encoder_out_size": 4,
    },
}


def small(method):
    return make_policy(method, obs_size=5, action_spec=SPEC, **SMALL.get(method, {"hid_size": 8}))


def test_methods_and_unknown_method():
    assert METHODS == ("magic", "commnet", "ic3net", "tarmac", "gacomm", "nocomm")
    with pytest.raises(ValueError) as err:
        make_policy("maddpg", obs_size=5, action_spec=SPEC)
    assert "maddpg" in str(err.value)
    for m in METHODS:
        assert m in str(err.value)


def test_defaults_configs_and_overrides():
    expected = {
        "magic": MagicConfig,
        "nocomm": MagicConfig,
        "commnet": CommNetConfig,
        "ic3net": IC3NetConfig,
        "tarmac": TarMACConfig,
        "gacomm": GACommConfig,
    }
    for m in METHODS:
        p = make_policy(m, obs_size=5, action_spec=SPEC)
        assert p.name == m and type(p.config) is expected[m]
        assert p.hidden_size == 128 and p.config.comm_blocked == (m == "nocomm")
        assert p.n_rounds == {"magic": 2, "nocomm": 2, "tarmac": 1}.get(m, 1)
        assert dataclasses.is_dataclass(p) and hash(p) == hash(make_policy(m, obs_size=5, action_spec=SPEC))
    assert make_policy("magic", obs_size=5, action_spec=SPEC).config == pp_medium()
    assert make_policy(
        "nocomm", pp_medium(comm_blocked=False), obs_size=5, action_spec=SPEC
    ).config.comm_blocked
    assert make_policy("tarmac", obs_size=5, action_spec=SPEC, comm_passes=3).n_rounds == 3
    with pytest.raises(ValueError, match="unknown CommNetConfig field"):
        make_policy("commnet", obs_size=5, action_spec=SPEC, hidden=3)
    with pytest.raises(ValueError, match="needs a IC3NetConfig"):
        make_policy("ic3net", CommNetConfig(), obs_size=5, action_spec=SPEC)
    with pytest.raises(ValueError, match="obs_size"):
        make_policy("commnet", obs_size=0, action_spec=SPEC)
    with pytest.raises(ValueError, match="comm_mode"):
        CommNetConfig(comm_mode="max")


@pytest.mark.parametrize("method", [m for m in METHODS if m != "nocomm"])  # nocomm: MAGIC's parameters
def test_init_is_pytorch_style_and_matches_shapes(method):
    policy = small(method)
    params = jax.device_get(fast_jit(lambda s: policy.init(jax.random.key(s), 3))(0))
    shapes = param_shapes(policy)
    assert jax.tree.structure(params) == jax.tree.structure(shapes)
    assert count_params(params) == count_params(shapes) > 0
    leaves = jax.tree.leaves(params)
    assert all(np.isfinite(x).all() and x.dtype == np.float32 for x in leaves)
    # PyTorch-style: Linear biases are random, GAT biases zero
    assert np.abs(params["value_head"]["linear"]["bias"]).max() > 0
    if method == "magic":
        np.testing.assert_array_equal(params["sub_processor1"]["bias"], 0.0)


def test_bad_inputs_name_the_problem():
    policy = small("ic3net")
    params = param_shapes(policy)  # validation happens before any compute
    carry = policy.initial_carry(3)
    obs, alive, key = np.zeros((3, 5), np.float32), np.ones(3, np.float32), jax.random.key(0)
    with pytest.raises(ValueError, match=r"obs must have shape \[n_agents, 5\]"):
        policy.apply(params, np.zeros((3, 6)), alive, carry, key)
    with pytest.raises(ValueError, match=r"obs must have shape \[n_agents, 5\].*got \(2, 3, 5\)"):
        policy.apply(params, np.zeros((2, 3, 5)), alive, carry, key)
    with pytest.raises(ValueError, match=r"alive must have shape \[3\]"):
        policy.apply(params, obs, np.ones(4), carry, key)
    with pytest.raises(ValueError, match="carry"):
        policy.apply(params, obs, alive, {"h": carry["h"], "c": carry["c"]}, key)
    with pytest.raises(ValueError, match=r"carry\['h'\] must have shape \[3, 8\]"):
        policy.apply(params, obs, alive, {**carry, "h": np.zeros((3, 7))}, key)
    with pytest.raises(ValueError, match=r"link_mask must have shape \[3, 3\]"):
        policy.apply(params, obs, alive, carry, key, link_mask=np.ones((3, 2)))
    with pytest.raises(ValueError, match=r"comm_action must have shape \[3\]"):
        policy.apply(params, obs, alive, carry, key, comm_action=np.ones(2, np.int32))
    with pytest.raises(ValueError, match="n_agents"):
        policy.initial_carry(0)


def test_jitted_apply_output_type_and_bool_alive():
    policy = small("commnet")
    params = jax.device_get(fast_jit(lambda s: policy.init(jax.random.key(s), 2))(0))
    carry = jax.device_get(policy.initial_carry(2))
    out, carry = fast_jit(policy.apply)(params, np.zeros((2, 5)), np.ones(2, bool), carry, jax.random.key(1))
    assert isinstance(out, PolicyOutput)
    assert out.dist["logits"].shape == (2, 1, 3) and carry["h"].shape == (2, 8)
    assert np.isfinite(np.asarray(out.value)).all()
