"""A tiny Policy for the learner tests: LSTM, mean-pooled messages, a fake IC3Net gate, linear heads.

Per agent: x = tanh(obs W_enc); (h, c) = LSTM(x, (h, c)); agent j sends its h to every other alive
agent i when its gate (chosen at j's previous step, ones at an episode start) is open:
G[i, j] = gate_j * alive_i * alive_j * (i != j) * link_mask[i, j]; message m_i = mean of the senders'
h (+ message noise). The heads read [h, m]. With `gated`, a 2-way gate is sampled every step from
h (or scored, when the learner passes comm_action) and kept in the carry for the next step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from magic_mj.policies.base import PolicyOutput
from magic_mj.spaces import ActionSpec


def _dense(key, n_in, n_out, scale=1.0):
    return {"w": scale * jax.random.normal(key, (n_in, n_out)) / jnp.sqrt(n_in), "b": jnp.zeros(n_out)}


def _apply_dense(p, x):
    return x @ p["w"] + p["b"]


@dataclasses.dataclass(frozen=True)
class ToyPolicy:
    obs_size: int
    action_spec: ActionSpec
    hidden: int = 16
    gated: bool = True
    name: str = "toy-lstm"
    n_rounds: int = 1

    def init(self, key, n_agents):
        del n_agents  # parameters are shared by all agents
        h, spec = self.hidden, self.action_spec
        ks = jax.random.split(key, 5)
        n_out = spec.n_heads * spec.n_actions if spec.kind == "discrete" else spec.dim
        params = {
            "enc": _dense(ks[0], self.obs_size, h),
            "lstm": _dense(ks[1], 2 * h, 4 * h),
            "gate": _dense(ks[2], h, 2, 0.1),
            "pi": _dense(ks[3], 2 * h, n_out, 0.1),
            "v": _dense(ks[4], 2 * h, 1, 0.1),
        }
        if spec.kind == "continuous":
            params["log_std"] = jnp.full(spec.dim, -0.5)
        return params

    def initial_carry(self, n_agents):
        z = jnp.zeros((n_agents, self.hidden), jnp.float32)
        return {"h": z, "c": z, "gate": jnp.ones(n_agents, jnp.int32)}

    def apply(
        self, params, obs, alive, carry, key, *, comm_action=None, link_mask=None, message_noise=0.0,
        deterministic=False,
    ):  # fmt: skip
        n = obs.shape[0]
        alive_f = alive.astype(jnp.float32)
        x = jnp.tanh(_apply_dense(params["enc"], obs))
        z = _apply_dense(params["lstm"], jnp.concatenate([x, carry["h"]], -1))
        i, f, g, o = jnp.split(z, 4, axis=-1)
        c = jax.nn.sigmoid(f) * carry["c"] + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        h, c = h * alive_f[:, None], c * alive_f[:, None]

        k_gate, k_noise = jax.random.split(key)
        send = carry["gate"].astype(jnp.float32) if self.gated else jnp.ones(n)
        graph = send[None, :] * alive_f[:, None] * alive_f[None, :] * (1.0 - jnp.eye(n))
        if link_mask is not None:
            graph = graph * link_mask
        sent = h + message_noise * jax.random.normal(k_noise, h.shape)
        msg = graph @ sent / jnp.maximum(graph.sum(-1, keepdims=True), 1.0)
        feat = jnp.concatenate([h, msg], -1)

        spec = self.action_spec
        head = _apply_dense(params["pi"], feat)
        if spec.kind == "discrete":
            dist = {"logits": jax.nn.log_softmax(head.reshape(n, spec.n_heads, spec.n_actions), -1)}
        else:
            dist = {"mean": head, "log_std": jnp.broadcast_to(params["log_std"], head.shape)}
        value = _apply_dense(params["v"], feat)[:, 0]

        if self.gated:
            gate_logp = jax.nn.log_softmax(_apply_dense(params["gate"], h), -1)
            if comm_action is None:
                if deterministic:
                    comm_action = jnp.argmax(gate_logp, -1)
                else:
                    comm_action = jax.random.categorical(k_gate, gate_logp, -1)
            comm_action = comm_action.astype(jnp.int32)
            comm_logp = jnp.take_along_axis(gate_logp, comm_action[:, None], -1)[:, 0] * alive_f
            comm_entropy = -(jnp.exp(gate_logp) * gate_logp).sum(-1) * alive_f
        else:
            comm_action = jnp.ones(n, jnp.int32)
            comm_logp = comm_entropy = jnp.zeros(n)
        out = PolicyOutput(
            dist=dist, value=value, comm_action=comm_action, comm_logp=comm_logp,
            comm_entropy=comm_entropy, graphs=graph[None],
        )  # fmt: skip
        return out, {"h": h, "c": c, "gate": comm_action}
