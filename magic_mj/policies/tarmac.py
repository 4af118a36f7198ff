"""TarMAC (Das et al. 2019) on the IC3Net backbone, as the reference runs it: `baselines/tar_comm.py::
TarCommNetMLP` with --tarcomm --ic3net --recurrent ("TarMAC-IC3Net" in the paper).

One step for one environment, `comm_passes` rounds (multi-round as in TarMAC; default 1):

    x = encoder(o)
    repeat comm_passes times (h: the hidden state before this round):
        q = state2query(h) [n, 16]; k = state2key(h) [n, 16]; v = state2value(h) [n, hid]
        scores[i, j] = q_i . k_j / sqrt(hid_size)        (the reference scales by sqrt(hid_size),
                                                          not sqrt(16))
        scores[i, j] = -1e9 where allowed[i, j] == 0;  allowed[i, j] = alive_j * gate_j (senders)
        att = softmax_j(scores) * allowed                (rows sum to 1 over the allowed senders,
                                                          self included; 0 if there are none)
        m_i = alive_i * sum_j att[i, j] v_j              (a silent agent still receives)
        h, c = LSTMCell(x + C_round(m), (h, c))
    logits = log_softmax(action_head(h)); V = value_head(h); gate head as IC3Net (`ic3net.py`)

Differences from the reference: `comm_blocked` really blocks (the reference's --comm_mask_zero
only fills a `comm_mask` that TarMAC's forward never reads); message_noise is added to the keys
and values sent; the unused `hidd_encoder` is not allocated. `ic3net_gate=False` gives
TarMAC-CommNet (--tarcomm --commnet: every agent always talks).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from magic_mj.policies.common import ModulePolicy, check_choice, check_positive, gate_decision, noisy, output
from magic_mj.policies.heads import ActionHead, ValueHead
from magic_mj.policies.torch_init import INITS, Init, Linear, LSTMCell
from magic_mj.spaces import ActionSpec


@dataclasses.dataclass(frozen=True)
class TarMACConfig:
    hid_size: int = 128
    comm_passes: int = 1
    """--comm_passes: communication rounds per step, each with an LSTM step."""
    qk_size: int = 16
    """Signature (key) and query size (hard-coded 16 in tar_comm.py)."""
    share_weights: bool = False
    comm_init: Literal["uniform", "zeros"] = "uniform"
    """"zeros" zeroes the C modules' weights."""
    comm_blocked: bool = False
    ic3net_gate: bool = True
    """--ic3net: the IC3Net talk/silent gate masks the senders."""
    comm_action_one: bool = False
    """--comm_action_one: gate forced open from t = 1 (Traffic Junction)."""
    init: Init = "torch"

    def __post_init__(self):
        check_positive(hid_size=self.hid_size, comm_passes=self.comm_passes, qk_size=self.qk_size)
        check_choice("comm_init", self.comm_init, ("uniform", "zeros"))
        check_choice("init", self.init, INITS)


def tarmac_attention(q: jax.Array, k: jax.Array, allowed: jax.Array, scale: float) -> jax.Array:
    """att [n, n]: softmax over senders j of q_i . k_j / scale, restricted to `allowed` [n, n]
    (zeros on rows with no allowed sender). q, k: [n, d]."""
    scores = (q @ k.T) / scale
    scores = jnp.where(allowed == 0, -1e9, scores)  # `scores.masked_fill(agent_mask == 0, -1e9)`
    return jax.nn.softmax(scores, axis=-1) * allowed


class TarMACNet(nn.Module):
    cfg: TarMACConfig
    action_spec: ActionSpec

    @nn.compact
    def __call__(self, obs, alive, carry, key, comm_action, link_mask, message_noise, deterministic):
        cfg = self.cfg
        n = obs.shape[0]
        init = cfg.init
        hid = cfg.hid_size
        k_gate, k_noise = jax.random.split(key)

        x = Linear(hid, init_kind=init, name="encoder")(obs)
        h, c = carry["h"], carry["c"]

        sender = alive * (0.0 if cfg.comm_blocked else 1.0)
        if cfg.ic3net_gate:
            sender = sender * carry["gate"].astype(sender.dtype)
        allowed = jnp.broadcast_to(sender[None, :], (n, n))
        if link_mask is not None:
            allowed = allowed * link_mask

        lstm = LSTMCell(hid, init_kind=init, name="f_module")
        to_q = Linear(cfg.qk_size, init_kind=init, name="state2query")
        to_k = Linear(cfg.qk_size, init_kind=init, name="state2key")
        to_v = Linear(hid, init_kind=init, name="state2value")
        zero = cfg.comm_init == "zeros"
        if cfg.share_weights:
            shared = Linear(hid, init_kind=init, zero_kernel=zero, name="C_module")
            c_modules = [shared] * cfg.comm_passes
        else:
            c_modules = [
                Linear(hid, init_kind=init, zero_kernel=zero, name=f"C_modules_{i}")
                for i in range(cfg.comm_passes)
            ]
        noise_keys = jax.random.split(k_noise, 2 * cfg.comm_passes)
        for p in range(cfg.comm_passes):  # rounds, not agents
            q, kk, v = to_q(h), to_k(h), to_v(h)
            kk = noisy(kk, noise_keys[2 * p], message_noise, sender)
            v = noisy(v, noise_keys[2 * p + 1], message_noise, sender)
            att = tarmac_attention(q, kk, allowed, math.sqrt(hid))
            self.sow("intermediates", "attention", att)
            m = (att @ v) * alive[:, None]  # dead agents receive nothing
            h, c = lstm(x + c_modules[p](m), h, c)

        dist = ActionHead(self.action_spec, init_kind=init, name="action_head")(h)
        value = ValueHead(init_kind=init, name="value_head")(h)
        graph = allowed * alive[:, None]
        graphs = jnp.broadcast_to(graph, (cfg.comm_passes, n, n))
        new_carry = {"h": h, "c": c}
        gate = None
        if cfg.ic3net_gate:
            gate_logits = jax.nn.log_softmax(Linear(2, init_kind=init, name="gate_head")(h), axis=-1)
            gate = gate_decision(gate_logits, k_gate, comm_action, deterministic)
            new_carry["gate"] = jnp.ones_like(gate[0]) if cfg.comm_action_one else gate[0]
        return output(dist, value, graphs, gate), new_carry


@dataclasses.dataclass(frozen=True)
class TarMACPolicy(ModulePolicy):
    name: str = "tarmac"

    config_type = TarMACConfig

    @property
    def gated(self) -> bool:  # type: ignore[override]
        return self.config.ic3net_gate

    @property
    def n_rounds(self) -> int:
        return self.config.comm_passes

    def _module(self) -> nn.Module:
        return TarMACNet(self.config, self.action_spec)
