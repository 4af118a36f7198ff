"""CommNet (Sukhbaatar et al. 2016) as the reference runs it: `baselines/comm.py::CommNetMLP` with
--recurrent (LSTM), which is IC3Net's `comm.py`. IC3Net is the same network with a gate
(`ic3net.py`); this module implements both (`gated`).

One step for one environment, `comm_passes` passes (default 1):

    x = encoder(o)                                   Linear, no activation
    repeat comm_passes times:
        s_i  = sum_{j != i} g[i, j] h_j              h: the hidden state BEFORE this pass (for the
                                                      first pass, the previous step's)
        s_i /= (n_alive - 1) if comm_mode == "avg" and n_alive > 1
        h, c = LSTMCell(x + C_pass(s), (h, c))       C: Linear with bias
    logits = log_softmax(action_head(h)); V = value_head(h)

g[i, j] = mask_i * mask_j (i != j), mask = alive (times the IC3Net gate): the reference masks
both "communication from" and "to" dead (or silent) agents, so a silent IC3Net agent neither
sends nor receives. n_alive counts alive agents, whether or not they talk (`num_agents_alive`).
`comm_blocked` (--comm_mask_zero) zeroes g; link_mask multiplies it.

Not reproduced: the reference also allocates `hidd_encoder = Linear(hid, hid)` under
--recurrent but never uses it (16,512 unused parameters at hid 128).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from magic_mj.policies.common import ModulePolicy, check_choice, check_positive, gate_decision, noisy, output
from magic_mj.policies.heads import ActionHead, ValueHead
from magic_mj.policies.torch_init import INITS, Init, Linear, LSTMCell
from magic_mj.spaces import ActionSpec


@dataclasses.dataclass(frozen=True)
class CommNetConfig:
    """Flags of `baselines/run_baselines.py` that shape CommNet (hid_size as in every script)."""

    hid_size: int = 128
    comm_passes: int = 1
    """--comm_passes: communication passes per step, each with an LSTM step (default 1)."""
    comm_mode: Literal["avg", "sum"] = "avg"
    """--comm_mode: average the received hidden states over the other alive agents, or sum."""
    share_weights: bool = False
    """--share_weights: one C module for all passes."""
    comm_init: Literal["uniform", "zeros"] = "uniform"
    """--comm_init: "zeros" zeroes the C modules' weights (not their biases)."""
    comm_blocked: bool = False
    """--comm_mask_zero: no messages (C gets zeros)."""
    init: Init = "torch"

    def __post_init__(self):
        check_positive(hid_size=self.hid_size, comm_passes=self.comm_passes)
        check_choice("comm_mode", self.comm_mode, ("avg", "sum"))
        check_choice("comm_init", self.comm_init, ("uniform", "zeros"))
        check_choice("init", self.init, INITS)


class CommNetNet(nn.Module):
    cfg: CommNetConfig
    action_spec: ActionSpec
    gated: bool = False
    comm_action_one: bool = False

    @nn.compact
    def __call__(self, obs, alive, carry, key, comm_action, link_mask, message_noise, deterministic):
        cfg = self.cfg
        n = obs.shape[0]
        init = cfg.init
        k_gate, k_noise = jax.random.split(key)

        x = Linear(cfg.hid_size, init_kind=init, name="encoder")(obs)
        h, c = carry["h"], carry["c"]

        mask = alive * (0.0 if cfg.comm_blocked else 1.0)
        if self.gated:
            mask = mask * carry["gate"].astype(mask.dtype)  # `agent_mask *= comm_action_mask`
        graph = (1.0 - jnp.eye(n, dtype=mask.dtype)) * mask[:, None] * mask[None, :]
        if link_mask is not None:
            graph = graph * link_mask
        n_alive = alive.sum()

        lstm = LSTMCell(cfg.hid_size, init_kind=init, name="f_module")
        zero = cfg.comm_init == "zeros"
        if cfg.share_weights:
            shared = Linear(cfg.hid_size, init_kind=init, zero_kernel=zero, name="C_module")
            c_modules = [shared] * cfg.comm_passes
        else:
            c_modules = [
                Linear(cfg.hid_size, init_kind=init, zero_kernel=zero, name=f"C_modules_{i}")
                for i in range(cfg.comm_passes)
            ]
        noise_keys = jax.random.split(k_noise, cfg.comm_passes)
        for p in range(cfg.comm_passes):  # passes, not agents: a small static loop
            msg = noisy(h, noise_keys[p], message_noise, mask)
            s = graph @ msg
            if cfg.comm_mode == "avg":
                s = jnp.where(n_alive > 1, s / jnp.maximum(n_alive - 1.0, 1.0), s)
            self.sow("intermediates", "comm_in", s)  # what C receives, [n, hid]
            h, c = lstm(x + c_modules[p](s), h, c)

        dist = ActionHead(self.action_spec, init_kind=init, name="action_head")(h)
        value = ValueHead(init_kind=init, name="value_head")(h)
        graphs = jnp.broadcast_to(graph, (cfg.comm_passes, n, n))
        new_carry = {"h": h, "c": c}
        gate = None
        if self.gated:
            gate_logits = jax.nn.log_softmax(Linear(2, init_kind=init, name="gate_head")(h), axis=-1)
            gate = gate_decision(gate_logits, k_gate, comm_action, deterministic)
            # The gate chosen now is used at the next step (trainer.py: info['comm_action']);
            # --comm_action_one (TJ) forces it to 1 from the second step on, but the sampled gate
            # is still what is scored (it stays in the stored action).
            new_carry["gate"] = jnp.ones_like(gate[0]) if self.comm_action_one else gate[0]
        return output(dist, value, graphs, gate), new_carry


@dataclasses.dataclass(frozen=True)
class CommNetPolicy(ModulePolicy):
    name: str = "commnet"

    config_type = CommNetConfig

    @property
    def n_rounds(self) -> int:
        return self.config.comm_passes

    def _module(self) -> nn.Module:
        return CommNetNet(self.config, self.action_spec)
