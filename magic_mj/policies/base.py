"""The interface shared by MAGIC and every baseline.

A policy maps the per-agent observations of ONE environment to action-distribution parameters,
values and the communication graphs it used. Batch over environments with `jax.vmap`.

    policy = make_policy("magic", config=None, obs_size=..., action_spec=...)   # magic_mj.policies
    params = policy.init(key, n_agents)
    carry = policy.initial_carry(n_agents)
    out, carry = policy.apply(params, obs, alive, carry, key)

Shapes (one environment): obs [n_agents, obs_size]; alive [n_agents] bool; carry: a pytree whose
leaves have leading axis n_agents (LSTM h and c [n_agents, hid], plus the method's extras, e.g.
IC3Net's last gate). A masked agent (alive False: dead or padding) has no effect on the others'
outputs, and sends and receives no edges.

Graph convention everywhere: `graphs[l, i, j] = 1` means agent j sends to agent i in round l
(rows are receivers, columns senders), as in the reference MAGIC code.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class PolicyOutput:
    dist: dict[str, jax.Array]
    """Action-distribution parameters (see `magic_mj.policies.heads`):
    discrete {"logits": [n_agents, n_heads, n_actions]} (log-softmax normalised);
    continuous {"mean": [n_agents, dim], "log_std": [n_agents, dim]}."""
    value: jax.Array
    """[n_agents] state-value estimates."""
    comm_action: jax.Array
    """[n_agents] int32, the method's own discrete communication choice made this step
    (IC3Net / TarMAC-IC3Net gate: 1 = communicate next step); ones for methods without one."""
    comm_logp: jax.Array
    """[n_agents] log-probability of `comm_action` (differentiable; zeros without a gate). The
    learners add it to the action log-probability, as the reference's multi-head actions do."""
    comm_entropy: jax.Array
    """[n_agents] entropy of the gate distribution (zeros without a gate)."""
    graphs: jax.Array
    """[rounds, n_agents, n_agents] float32 communication graphs used this step (values in [0, 1];
    hard 0/1 for MAGIC and GA-Comm's hard attention, gated complete graphs for CommNet/IC3Net)."""


class Policy(Protocol):
    """What the learners, evaluation and rendering use. Implementations are frozen dataclasses."""

    name: str
    n_rounds: int

    def init(self, key: jax.Array, n_agents: int) -> Any:
        """Parameters (a pytree)."""

    def initial_carry(self, n_agents: int) -> Any:
        """The recurrent state at an episode's start (zeros for the LSTM)."""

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
        """One step for one environment.

        comm_action: [n_agents] int32; when given, the gate choice is scored instead of sampled
          (learners re-evaluating a stored trajectory pass what the rollout sampled).
        link_mask: [n_agents, n_agents] in {0, 1}; multiplies every round's communication graph
          (link_mask[i, j] = 0: messages from j never reach i), for message-dropout studies.
          All zeros makes every method behave exactly as its communication-blocked variant.
        message_noise: std of Gaussian noise added to every message sent, drawn from `key`.
        deterministic: argmax gates and (per the config) argmax scheduler graphs; the action is
          not sampled here at all (see heads.sample / heads.mode).
        """
