"""MAGIC and its baselines as pure JAX/Flax policies (see `base.py` for the interface).

    policy = make_policy("magic", obs_size=936, action_spec=discrete(5))
    params = policy.init(jax.random.key(0), n_agents)
    out, carry = policy.apply(params, obs, alive, policy.initial_carry(n_agents), key)

Methods (`METHODS`): "magic" (default config `magic.pp_medium()`), "nocomm" (the same MAGIC with
communication blocked), "commnet", "ic3net", "tarmac" (TarMAC-IC3Net), "gacomm". Every config
has `comm_blocked` for the method's communication-blocked variant.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax

from magic_mj.policies.base import Policy, PolicyOutput
from magic_mj.policies.commnet import CommNetConfig, CommNetPolicy
from magic_mj.policies.gacomm import GACommConfig, GACommPolicy
from magic_mj.policies.ic3net import IC3NetConfig, IC3NetPolicy
from magic_mj.policies.magic import MagicConfig, MagicPolicy, grf, pp_hard, pp_medium, tj
from magic_mj.policies.tarmac import TarMACConfig, TarMACPolicy
from magic_mj.spaces import ActionSpec

METHODS: tuple[str, ...] = ("magic", "commnet", "ic3net", "tarmac", "gacomm", "nocomm")

_TABLE = {
    # method: (policy class, config class, default config factory)
    "magic": (MagicPolicy, MagicConfig, pp_medium),
    "nocomm": (MagicPolicy, MagicConfig, lambda: pp_medium(comm_blocked=True)),
    "commnet": (CommNetPolicy, CommNetConfig, CommNetConfig),
    "ic3net": (IC3NetPolicy, IC3NetConfig, IC3NetConfig),
    "tarmac": (TarMACPolicy, TarMACConfig, TarMACConfig),
    "gacomm": (GACommPolicy, GACommConfig, GACommConfig),
}


def make_policy(
    method: str, config: Any = None, *, obs_size: int, action_spec: ActionSpec, **overrides
) -> Policy:
    """The policy of `method` with `config` (default: the method's default config), with
    `overrides` applied to the config's fields (e.g. hid_size=64, comm_blocked=True).

    "nocomm" is MAGIC with comm_blocked=True (whatever MagicConfig is given). Raises ValueError
    for an unknown method, a config of the wrong type or an unknown override.
    """
    if method not in _TABLE:
        raise ValueError(f"unknown policy method {method!r}; valid methods: {', '.join(METHODS)}")
    policy_cls, config_cls, default = _TABLE[method]
    if config is None:
        config = default()
    if type(config) is not config_cls:
        raise ValueError(f"method {method!r} needs a {config_cls.__name__}, got {type(config).__name__}")
    if method == "nocomm":
        overrides = {**overrides, "comm_blocked": True}
    if overrides:
        fields = {f.name for f in dataclasses.fields(config_cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f"unknown {config_cls.__name__} field(s) {unknown}; valid: {sorted(fields)}")
        config = dataclasses.replace(config, **overrides)
    return policy_cls(config=config, obs_size=obs_size, action_spec=action_spec, name=method)


def count_params(params: Any) -> int:
    """Number of scalars in a parameter pytree (arrays or jax.ShapeDtypeStruct leaves, so
    `count_params(jax.eval_shape(lambda k: policy.init(k, n), key))` counts without computing)."""
    return sum(math.prod(leaf.shape) for leaf in jax.tree.leaves(params))


__all__ = [
    "METHODS",
    "CommNetConfig",
    "GACommConfig",
    "IC3NetConfig",
    "MagicConfig",
    "Policy",
    "PolicyOutput",
    "TarMACConfig",
    "count_params",
    "grf",
    "make_policy",
    "pp_hard",
    "pp_medium",
    "tj",
]
