"""GA-Comm (Liu et al., "Multi-Agent Game Abstraction via Graph Attention Neural Network", AAAI 2020)
as the reference runs it: `baselines/ga_comm.py::GACommNetMLP` with --gacomm --recurrent.

One step for one environment, one communication round:

    x    = encoder(o);  h, c = LSTMCell(x, (h, c))          (no message enters the LSTM)
    hard attention (the graph): for each receiver i, a bidirectional LSTM (2h -> 2h per
        direction, zero initial state every step) runs over the sequence of the OTHER agents j
        in index order with inputs [h_i, h_j]; Linear(4h, 2) on its outputs, hard Gumbel-softmax
        (straight-through), class 1 = "j sends to i":  hard[i, j] in {0, 1}, hard[i, i] = 0
    soft attention: w[i, j] = softmax_{j != i}((q_i . k_j / sqrt(qk)) * hard[i, j]) * hard[i, j]
        (q = wq(h), k = wk(h), qk = qk_hid_size; the multiplicative masking of the reference:
        a masked entry adds exp(0) to the denominator)
    m_i  = alive_i * sum_j w[i, j] alive_j h_j
    logits = log_softmax(action_head([h, m])); V = value_head([h, m])

Differences from the reference, so that dead/padding agents are invisible (the reference never
masks the hard attention by alive): the bi-LSTM skips (carries its state through) dead senders,
and hard[i, j] is multiplied by alive_i * alive_j. With everyone alive this is the reference.
The unused `hidd_encoder` and `C_modules` of the reference are not allocated. GA-Comm is not
permutation-equivariant: the bi-LSTM reads the other agents in index order (as in the reference).
`comm_action_one` (the reference's TJ setting) replaces the hard attention by the complete graph.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from magic_mj.policies.common import (
    SCHEDULER_EVALS,
    ModulePolicy,
    SchedulerEval,
    check_choice,
    check_positive,
    gumbel_softmax_st,
    noisy,
    output,
)
from magic_mj.policies.heads import ActionHead, ValueHead
from magic_mj.policies.torch_init import INITS, Init, Linear, LSTMCell, lstm_gates, lstm_params
from magic_mj.spaces import ActionSpec


@dataclasses.dataclass(frozen=True)
class GACommConfig:
    hid_size: int = 128
    qk_hid_size: int = 16
    """--qk_hid_size: query/key size of the soft attention."""
    comm_action_one: bool = False
    """--comm_action_one: hard attention all ones (the complete graph), as for Traffic Junction."""
    comm_blocked: bool = False
    """--comm_mask_zero: the message is zero."""
    gumbel_tau: float = 1.0
    deterministic_scheduler: SchedulerEval = "sample"
    """apply(deterministic=True): keep sampling the hard attention ("sample", the reference) or argmax."""
    init: Init = "torch"
    comm_init: Literal["uniform"] = "uniform"
    """GA-Comm has no C module, so --comm_init has nothing to zero."""

    def __post_init__(self):
        check_positive(hid_size=self.hid_size, qk_hid_size=self.qk_hid_size)
        check_choice("deterministic_scheduler", self.deterministic_scheduler, SCHEDULER_EVALS)
        check_choice("init", self.init, INITS)
        check_choice("comm_init", self.comm_init, ("uniform",))
        if not self.gumbel_tau > 0:
            raise ValueError(f"gumbel_tau must be > 0, got {self.gumbel_tau}")


class MaskedBiLSTM(nn.Module):
    """A one-layer bidirectional `torch.nn.LSTM(in, hid, bidirectional=True)` over axis 1 that
    skips masked steps (their state passes through unchanged).

    xs: [B, T, in], valid: [B, T] bool -> [B, T, 2*hid] (forward then backward outputs).
    Parameters as PyTorch's (two biases per direction): kernel_ih_l0 [in, 4*hid], kernel_hh_l0
    [hid, 4*hid], bias_ih_l0, bias_hh_l0, and the same with suffix _reverse.
    """

    hid: int
    init_kind: Init = "torch"

    @nn.compact
    def __call__(self, xs: jax.Array, valid: jax.Array) -> jax.Array:
        b = xs.shape[0]
        outs = []
        for suffix, reverse in (("_l0", False), ("_l0_reverse", True)):
            k_ih, k_hh, b_ih, b_hh = lstm_params(self, suffix, xs.shape[-1], self.hid, self.init_kind)
            proj = jnp.swapaxes(xs @ k_ih + (b_ih + b_hh), 0, 1)  # [T, B, 4*hid], time-major

            def step(carry, inp, k_hh=k_hh):
                h, c = carry
                p, v = inp
                h_new, c_new = lstm_gates(p + h @ k_hh, c)
                h = jnp.where(v[:, None], h_new, h)
                c = jnp.where(v[:, None], c_new, c)
                return (h, c), h

            zero = jnp.zeros((b, self.hid), xs.dtype)
            _, hs = jax.lax.scan(step, (zero, zero), (proj, jnp.swapaxes(valid, 0, 1)), reverse=reverse)
            outs.append(jnp.swapaxes(hs, 0, 1))
        return jnp.concatenate(outs, axis=-1)


def soft_attention(scores: jax.Array, hard: jax.Array) -> jax.Array:
    """w [n, n] = softmax over j != i of scores * hard, times hard (diagonal excluded from the
    softmax, as the reference drops it before the softmax). scores, hard: [n, n]."""
    n = scores.shape[0]
    if n == 1:
        return jnp.zeros_like(scores)
    off = ~jnp.eye(n, dtype=bool)
    logits = jnp.where(off, scores * hard, -jnp.inf)
    return jax.nn.softmax(logits, axis=-1) * hard


class GACommNet(nn.Module):
    cfg: GACommConfig
    action_spec: ActionSpec

    @nn.compact
    def __call__(self, obs, alive, carry, key, comm_action, link_mask, message_noise, deterministic):
        del comm_action  # GA-Comm has no gate
        cfg = self.cfg
        n = obs.shape[0]
        hid, init = cfg.hid_size, cfg.init
        k_hard, k_noise = jax.random.split(key)

        x = Linear(hid, init_kind=init, name="encoder")(obs)
        h, c = LSTMCell(hid, init_kind=init, name="f_module")(x, carry["h"], carry["c"])

        mask = alive * (0.0 if cfg.comm_blocked else 1.0)
        off = 1.0 - jnp.eye(n, dtype=mask.dtype)
        pair = off * mask[:, None] * mask[None, :]
        if link_mask is not None:
            pair = pair * link_mask
        if cfg.comm_action_one:
            hard = pair  # `get_hard_attn_one`
        else:
            pairs = jnp.concatenate(
                [jnp.broadcast_to(h[:, None, :], (n, n, hid)), jnp.broadcast_to(h[None, :, :], (n, n, hid))],
                -1,
            )  # pairs[i, j] = [h_i, h_j]: receiver i's sequence over senders j
            valid = (off * mask[None, :]) > 0  # skip self and dead senders
            seq = MaskedBiLSTM(2 * hid, init_kind=init, name="hard_attn_lstm")(pairs, valid)  # [n, n, 4*hid]
            logits = Linear(2, init_kind=init, name="hard_attn_linear")(seq)
            argmax = bool(deterministic) and cfg.deterministic_scheduler == "argmax"
            hard = gumbel_softmax_st(logits, k_hard, tau=cfg.gumbel_tau, argmax=argmax)[..., 1] * pair

        q = Linear(cfg.qk_hid_size, init_kind=init, name="wq")(h)
        k = Linear(cfg.qk_hid_size, init_kind=init, name="wk")(h)
        w = soft_attention((q @ k.T) / math.sqrt(cfg.qk_hid_size), hard)
        self.sow("intermediates", "attention", w)
        msg = noisy(h * mask[:, None], k_noise, message_noise, mask)
        m = (w @ msg) * mask[:, None]

        feat = jnp.concatenate([h, m], axis=-1)
        dist = ActionHead(self.action_spec, init_kind=init, name="action_head")(feat)
        value = ValueHead(init_kind=init, name="value_head")(feat)
        return output(dist, value, hard[None]), {"h": h, "c": c}


@dataclasses.dataclass(frozen=True)
class GACommPolicy(ModulePolicy):
    name: str = "gacomm"

    config_type = GACommConfig

    @property
    def n_rounds(self) -> int:
        return 1

    def _module(self) -> nn.Module:
        return GACommNet(self.config, self.action_spec)
