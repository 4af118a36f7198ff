"""Pieces every method shares: the policy wrapper around a Flax module, input validation, the
straight-through Gumbel-softmax, the IC3Net gate and message noise.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, ClassVar, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from magic_mj.policies.base import PolicyOutput
from magic_mj.spaces import ActionSpec

SchedulerEval = Literal["sample", "argmax"]
SCHEDULER_EVALS: tuple[str, ...] = ("sample", "argmax")


def check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def check_positive(**sizes: int) -> None:
    for name, v in sizes.items():
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")


def lstm_carry(n_agents: int, hid: int) -> dict[str, jax.Array]:
    """Zero LSTM state, as `init_hidden` in the reference: {"h", "c"}: [n_agents, hid] float32."""
    z = jnp.zeros((n_agents, hid), jnp.float32)
    return {"h": z, "c": z}


def gumbel_softmax_st(
    logits: jax.Array, key: jax.Array | None, *, tau: float = 1.0, argmax: bool = False
) -> jax.Array:
    """`F.gumbel_softmax(logits, tau, hard=True)` over the last axis: one-hot forward, the soft
    sample's gradient backward (straight-through).

    Written y_hard + (y_soft - stop_gradient(y_soft)) rather than PyTorch's
    y_hard - y_soft.detach() + y_soft so the forward value is exactly 0 or 1 (the latter rounds).
    argmax=True drops the Gumbel noise (a deterministic graph; not in the reference).
    """
    if argmax:
        y_soft = jax.nn.softmax(logits / tau, axis=-1)
        idx = jnp.argmax(logits, axis=-1)
    else:
        g = jax.random.gumbel(key, logits.shape, logits.dtype)
        y_soft = jax.nn.softmax((logits + g) / tau, axis=-1)
        idx = jnp.argmax(y_soft, axis=-1)
    y_hard = jax.nn.one_hot(idx, logits.shape[-1], dtype=logits.dtype)
    return y_hard + (y_soft - jax.lax.stop_gradient(y_soft))


def gate_decision(
    gate_logits: jax.Array, key: jax.Array, comm_action: jax.Array | None, deterministic: bool
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The IC3Net talk/silent gate (an extra 2-way action head in the reference,
    `args.num_actions = [*num_actions, 2]`; 1 = talk).

    gate_logits: [n, 2] log-softmaxed. The gate is sampled, taken as argmax (deterministic) or,
    when `comm_action` [n] is given, scored as given. Returns (gate [n] int32, logp [n], entropy [n]).
    """
    if comm_action is not None:
        gate = comm_action.astype(jnp.int32)
    elif deterministic:
        gate = jnp.argmax(gate_logits, axis=-1).astype(jnp.int32)
    else:
        gate = jax.random.categorical(key, gate_logits, axis=-1).astype(jnp.int32)
    logp = jnp.take_along_axis(gate_logits, gate[:, None], axis=-1)[:, 0]
    ent = -(jnp.exp(gate_logits) * gate_logits).sum(-1)
    return gate, logp, ent


def no_gate(n: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """comm_action ones, comm_logp and comm_entropy zeros: methods without a gate."""
    return jnp.ones((n,), jnp.int32), jnp.zeros((n,), jnp.float32), jnp.zeros((n,), jnp.float32)


def noisy(x: jax.Array, key: jax.Array, std, sender_mask: jax.Array) -> jax.Array:
    """x [n, d] + std * N(0, 1) on the rows that send (`sender_mask` [n]); a Python 0 skips it."""
    if isinstance(std, int | float) and std == 0:
        return x
    return x + std * jax.random.normal(key, x.shape, x.dtype) * sender_mask[:, None]


def _shape_error(policy: str, what: str, expected: str, got) -> ValueError:
    return ValueError(f"{policy}: {what} must have shape {expected}, got {got}")


@dataclasses.dataclass(frozen=True)
class ModulePolicy:
    """A `magic_mj.policies.base.Policy` backed by a Flax module.

    Subclasses define `_module()`, `n_rounds` and `hidden_size`, and (for gated methods)
    `gated = True`. The module's __call__ is
    `(obs, alive, carry, key, comm_action, link_mask, message_noise, deterministic) ->
    (PolicyOutput, carry)` on validated float32 inputs; link_mask and comm_action may be None.
    """

    config: Any
    obs_size: int
    action_spec: ActionSpec
    name: str

    gated = False  # class attribute: the carry holds the IC3Net gate
    config_type: ClassVar[type] = object  # class attribute: the config dataclass this policy takes

    def __post_init__(self):
        if not isinstance(self.config, self.config_type):
            raise ValueError(
                f"{type(self).__name__} needs a {self.config_type.__name__}, got {type(self.config).__name__}"
            )
        check_positive(obs_size=self.obs_size)
        if not isinstance(self.action_spec, ActionSpec):
            raise ValueError(
                f"action_spec must be a magic_mj.spaces.ActionSpec, got {type(self.action_spec)}"
            )

    # --- to override ---------------------------------------------------------------------------
    def _module(self) -> nn.Module:
        raise NotImplementedError

    @property
    def n_rounds(self) -> int:
        raise NotImplementedError

    @property
    def hidden_size(self) -> int:
        return self.config.hid_size

    # --- the Policy interface ------------------------------------------------------------------
    def initial_carry(self, n_agents: int) -> dict[str, jax.Array]:
        """{"h", "c"}: [n_agents, hid] zeros; gated methods add "gate": [n_agents] int32 zeros
        (the reference starts every episode with `comm_action = zeros`, i.e. silent at t = 0)."""
        check_positive(n_agents=n_agents)
        carry = lstm_carry(n_agents, self.hidden_size)
        if self.gated:
            carry["gate"] = jnp.zeros((n_agents,), jnp.int32)
        return carry

    def init(self, key: jax.Array, n_agents: int) -> Any:
        """Parameters (the Flax "params" collection). Their shapes don't depend on n_agents.

        Called on a concrete key it runs as one jitted computation (cached per policy and
        n_agents; on CPU compiled with low XLA optimisation, as the computation is trivial and
        its compile dominates): an eager Flax init compiles every op separately, several times
        slower. Under a trace (jit, eval_shape) it is traced inline.
        """
        check_positive(n_agents=n_agents)
        if isinstance(key, jax.core.Tracer):
            return self._init_params(key, n_agents)
        return _jitted_init(self, n_agents)(key)

    def _init_params(self, key: jax.Array, n_agents: int) -> Any:
        k_param, k_apply = jax.random.split(key)
        obs = jnp.zeros((n_agents, self.obs_size), jnp.float32)
        alive = jnp.ones((n_agents,), jnp.float32)
        variables = self._module().init(
            {"params": k_param}, obs, alive, self.initial_carry(n_agents), k_apply, None, None, 0.0, False
        )
        return variables["params"]

    def apply(
        self,
        params: Any,
        obs: jax.Array,
        alive: jax.Array,
        carry: Any,
        key: jax.Array,
        *,
        comm_action: jax.Array | None = None,
        link_mask: jax.Array | None = None,
        message_noise: float | jax.Array = 0.0,
        deterministic: bool = False,
    ) -> tuple[PolicyOutput, Any]:
        """See `magic_mj.policies.base.Policy.apply`. Shapes are for ONE environment."""
        return self._apply_module(
            params, obs, alive, carry, key,
            comm_action=comm_action, link_mask=link_mask, message_noise=message_noise, deterministic=deterministic,
        )  # fmt: skip

    def apply_with_intermediates(self, params, obs, alive, carry, key, **kw):
        """`apply` (same keywords) that also returns the sown intermediates (attention weights, ...)."""
        (out, new_carry), state = self._apply_module(
            params, obs, alive, carry, key, mutable=["intermediates"], **kw
        )
        return out, new_carry, state.get("intermediates", {})

    def _apply_module(
        self, params, obs, alive, carry, key, *, comm_action=None, link_mask=None, message_noise=0.0,
        deterministic=False, mutable=False,
    ):  # fmt: skip
        """Validate the inputs and run the module (`mutable` goes to Flax's `apply`)."""
        obs, alive, carry, comm_action, link_mask = self._validate(obs, alive, carry, comm_action, link_mask)
        return self._module().apply(
            {"params": params}, obs, alive, carry, key, comm_action, link_mask, message_noise, bool(deterministic),
            mutable=mutable,
        )  # fmt: skip

    def _validate(self, obs, alive, carry, comm_action, link_mask):
        name = self.name
        obs = jnp.asarray(obs)
        if obs.ndim != 2 or obs.shape[1] != self.obs_size:
            raise _shape_error(
                name,
                "obs",
                f"[n_agents, {self.obs_size}] (one environment; vmap over environments)",
                obs.shape,
            )
        n = obs.shape[0]
        if n < 1:
            raise ValueError(f"{name}: obs has no agents (shape {obs.shape})")
        obs = obs.astype(jnp.float32)
        alive = jnp.asarray(alive)
        if alive.shape != (n,):
            raise _shape_error(name, "alive", f"[{n}] (n_agents from obs)", alive.shape)
        alive = alive.astype(jnp.float32)
        expected = jax.eval_shape(lambda: self.initial_carry(n))  # shapes only, no compute
        if jax.tree.structure(carry) != jax.tree.structure(expected):
            raise ValueError(
                f"{name}: carry must be a pytree like initial_carry(n_agents) with keys {sorted(expected)}, "
                f"got {jax.tree.structure(carry)}"
            )
        for k in expected:
            got = jnp.shape(carry[k])
            if got != expected[k].shape:
                raise _shape_error(name, f"carry[{k!r}]", str(list(expected[k].shape)), got)
        carry = jax.tree.map(lambda c, e: jnp.asarray(c).astype(e.dtype), carry, expected)
        if comm_action is not None:
            comm_action = jnp.asarray(comm_action)
            if comm_action.shape != (n,):
                raise _shape_error(name, "comm_action", f"[{n}]", comm_action.shape)
            comm_action = comm_action.astype(jnp.int32)
        if link_mask is not None:
            link_mask = jnp.asarray(link_mask)
            if link_mask.shape != (n, n):
                raise _shape_error(name, "link_mask", f"[{n}, {n}]", link_mask.shape)
            link_mask = link_mask.astype(jnp.float32)
        return obs, alive, carry, comm_action, link_mask


# Cheap-to-compile XLA options for the one-off init computation (CPU only).
_INIT_COMPILER_OPTIONS = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
}


@functools.lru_cache(maxsize=64)
def _jitted_init(policy: ModulePolicy, n_agents: int):
    options = _INIT_COMPILER_OPTIONS if jax.default_backend() == "cpu" else None
    return jax.jit(lambda key: policy._init_params(key, n_agents), compiler_options=options)


def output(dist, value, graphs, gate=None) -> PolicyOutput:
    """Assemble a PolicyOutput; `gate` = (comm_action, comm_logp, comm_entropy) or None."""
    n = value.shape[0]
    comm_action, comm_logp, comm_entropy = no_gate(n) if gate is None else gate
    return PolicyOutput(
        dist=dist,
        value=value,
        comm_action=comm_action,
        comm_logp=comm_logp,
        comm_entropy=comm_entropy,
        graphs=graphs.astype(jnp.float32),
    )
