"""MAGIC: Multi-Agent Graph-attentIon Communication (Niu, Paleja, Gombolay, AAMAS 2021).

By default this computes exactly what the reference `magic.py::MAGIC.forward`
(CORE-Robotics-Lab/MAGIC) computes, for one environment and one time step:

    x      = obs_encoder(o)                         Linear, no activation
    h, c   = lstm_cell(x, (h, c))                   PyTorch LSTMCell (i, f, g, o; b_ih and b_hh)
    m0     = message_encoder(h) if message_encoder else h;  m0 *= alive
    G1     = complete(alive)          if first_graph_complete
             sub_scheduler(mlp1, e)   else, e = gat_encoder(m0, complete) if use_gat_encoder else m0
    m1     = ELU(sub_processor1(m0, G1))            GAT, heads concatenated
    G2     = sub_scheduler(mlp2, e)   if learn_second_graph and not second_graph_complete
                                      (e: the SAME round-0 encoding as G1's)
             G1                       elif not second_graph_complete
             complete(alive)          else
    m2     = sub_processor2(m1, G2) * alive         GAT, heads averaged, NO activation
    m      = message_decoder(m2) if message_decoder else m2
    logits = log_softmax(action_head([h, m])),  V = value_head([h, m])

sub_scheduler: X[i, j] = [e_i, e_j]; y = gumbel_softmax(mlp(X), tau, hard) (undirected:
mlp(X)/2 + mlp(X^T)/2, each (i, j) still sampled on its own, as in the reference);
G[i, j] = y[i, j, 1] * alive_i * alive_j. Straight-through: forward exactly 0/1, the soft sample's
gradient backward, so the policy and value losses train the Scheduler end to end.

`variant="paper"` switches to the thesis's equations (3.5-3.9): ELU after the GAT encoder (Eq.
3.6) and after sub-processor 2 (Eq. 3.9), and Eq. 3.8's masking (the value of -inf masking; see
`gat.py`) in every GAT layer. Everything else is shared.

Extensions beyond the reference (off or neutral by default):
- `comm_blocked` (the reference's --comm_mask_zero) zeroes the agent mask of communication:
  messages zero, every graph empty, the final message zero; the modules still run.
- link_mask [n, n] multiplies every communication graph (including the GAT encoder's complete
  graph); an agent whose link_mask row is all zero also gets the final zero message
  (per-receiver generalisation of the reference's final `comm * agent_mask`), so all-zero links
  give exactly the comm-blocked output. Self-loops forced by self_loop_type 1 are not links.
- message_noise: Gaussian noise on the messages sent in each round (m0 and m1, alive senders).
- deterministic with `deterministic_scheduler="argmax"` takes the scheduler's argmax instead of
  sampling (the reference always samples, also at test time).
"""

from __future__ import annotations

import dataclasses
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
from magic_mj.policies.gat import GraphAttention
from magic_mj.policies.heads import ActionHead, ValueHead
from magic_mj.policies.torch_init import INITS, Init, Linear, LSTMCell
from magic_mj.spaces import ActionSpec

Variant = Literal["reference", "paper"]
VARIANTS: tuple[str, ...] = ("reference", "paper")


@dataclasses.dataclass(frozen=True)
class MagicConfig:
    """Every model flag of the reference `main.py` (defaults are its argparse defaults; the
    shipped scripts are the presets `pp_medium`, `pp_hard`, `tj`, `grf`), plus this port's switches."""

    hid_size: int = 64
    """--hid_size: obs encoding, LSTM hidden and message size."""
    directed: bool = False
    """--directed: sample each G[i, j] from mlp([e_i, e_j]) (every script sets it); else from
    the symmetrised logits mlp([e_i, e_j])/2 + mlp([e_j, e_i])/2."""
    self_loop_type1: int = 2
    """--self_loop_type1 for sub-processor 1: 0 remove, 1 force, 2 as the graph says."""
    self_loop_type2: int = 2
    """--self_loop_type2 for sub-processor 2."""
    gat_num_heads: int = 1
    """--gat_num_heads: heads of sub-processor 1 (concatenated)."""
    gat_num_heads_out: int = 1
    """--gat_num_heads_out: heads of sub-processor 2 (averaged)."""
    gat_hid_size: int = 64
    """--gat_hid_size: per-head output size of sub-processor 1."""
    ge_num_heads: int = 4
    """--ge_num_heads: heads of the Scheduler's GAT encoder (averaged)."""
    first_gat_normalize: bool = False
    second_gat_normalize: bool = False
    gat_encoder_normalize: bool = False
    """--*_gat_normalize: renormalise the attention rows after the multiplicative masking."""
    use_gat_encoder: bool = False
    """--use_gat_encoder: the Scheduler encodes m0 with a GAT on the complete graph first."""
    gat_encoder_out_size: int = 64
    """--gat_encoder_out_size."""
    first_graph_complete: bool = False
    """--first_graph_complete: no sub-scheduler 1; G1 = the complete (alive-masked) graph."""
    second_graph_complete: bool = False
    """--second_graph_complete: G2 = the complete graph."""
    learn_second_graph: bool = False
    """--learn_second_graph: sub-scheduler 2 has its own MLP; else G2 = G1."""
    message_encoder: bool = False
    """--message_encoder: m0 = Linear(h) (no activation) instead of h."""
    message_decoder: bool = False
    """--message_decoder: m = Linear(m2) (no activation)."""
    comm_init: Literal["uniform", "zeros"] = "uniform"
    """--comm_init: "zeros" zeroes the message encoder/decoder weights (not biases) and the
    sub-scheduler MLPs' weights and biases, as the reference at HEAD (`if args.comm_init ==
    'zeros'`, since commit 2c0c149 of 2021-05-01; before it, only with learn_second_graph)."""
    comm_blocked: bool = False
    """--comm_mask_zero: communication blocked (messages zeroed, graphs empty)."""
    gumbel_tau: float = 1.0
    """Gumbel-softmax temperature (the reference uses F.gumbel_softmax's default 1)."""
    deterministic_scheduler: SchedulerEval = "sample"
    """What apply(deterministic=True) does with the Scheduler: "sample" (the reference: graphs
    stay stochastic at test time) or "argmax"."""
    negative_slope: float = 0.2
    """LeakyReLU slope of every GAT layer (hard-coded 0.2 in the reference)."""
    variant: Variant = "reference"
    """"reference" (the code) or "paper" (the thesis equations; see the module docstring)."""
    init: Init = "torch"
    """Parameter initialisation: "torch" (the reference's) or "flax" (see torch_init.py)."""

    def __post_init__(self):
        check_positive(
            hid_size=self.hid_size,
            gat_num_heads=self.gat_num_heads,
            gat_num_heads_out=self.gat_num_heads_out,
            gat_hid_size=self.gat_hid_size,
            ge_num_heads=self.ge_num_heads,
            gat_encoder_out_size=self.gat_encoder_out_size,
        )
        for name in ("self_loop_type1", "self_loop_type2"):
            check_choice(name, getattr(self, name), (0, 1, 2))
        check_choice("comm_init", self.comm_init, ("uniform", "zeros"))
        check_choice("deterministic_scheduler", self.deterministic_scheduler, SCHEDULER_EVALS)
        check_choice("variant", self.variant, VARIANTS)
        check_choice("init", self.init, INITS)
        if not self.gumbel_tau > 0:
            raise ValueError(f"gumbel_tau must be > 0, got {self.gumbel_tau}")
        if self.uses_scheduler:
            d = self.gat_encoder_out_size if self.use_gat_encoder else self.hid_size
            if (self.use_gat_encoder and d < 2) or (not self.use_gat_encoder and d < 8):
                raise ValueError(
                    f"the sub-scheduler MLP needs gat_encoder_out_size >= 2 (with the GAT encoder) or "
                    f"hid_size >= 8 (without), got {d}"
                )

    @property
    def uses_scheduler(self) -> bool:
        """True when at least one graph is learned."""
        return not self.first_graph_complete or (self.learn_second_graph and not self.second_graph_complete)


def pp_medium(**overrides) -> MagicConfig:
    """`train_pp_medium.sh`: Predator-Prey 10x10, 5 agents (323,114 params at obs 936, 5 actions)."""
    cfg = MagicConfig(
        hid_size=128,
        directed=True,
        gat_num_heads=4,
        gat_hid_size=32,
        gat_num_heads_out=1,
        ge_num_heads=8,
        use_gat_encoder=True,
        gat_encoder_out_size=32,
        self_loop_type1=2,
        self_loop_type2=2,
        learn_second_graph=True,
        first_gat_normalize=True,
        second_gat_normalize=True,
    )
    return dataclasses.replace(cfg, **overrides)


def pp_hard(**overrides) -> MagicConfig:
    """`train_pp_hard.sh`: Predator-Prey 20x20, 10 agents; G2 = G1, message decoder."""
    cfg = MagicConfig(
        hid_size=128,
        directed=True,
        gat_num_heads=4,
        gat_hid_size=32,
        gat_num_heads_out=1,
        use_gat_encoder=True,
        gat_encoder_out_size=32,
        self_loop_type1=2,
        self_loop_type2=2,
        first_gat_normalize=True,
        second_gat_normalize=True,
        message_decoder=True,
    )
    return dataclasses.replace(cfg, **overrides)


def tj(**overrides) -> MagicConfig:
    """`train_tj_{easy,medium,hard}.sh`: Traffic Junction; both graphs complete (no Scheduler),
    forced self-loops, no normalisation, message decoder."""
    cfg = MagicConfig(
        hid_size=128,
        directed=True,
        gat_num_heads=4,
        gat_hid_size=32,
        gat_num_heads_out=1,
        self_loop_type1=1,
        self_loop_type2=1,
        first_graph_complete=True,
        second_graph_complete=True,
        message_decoder=True,
    )
    return dataclasses.replace(cfg, **overrides)


def grf(**overrides) -> MagicConfig:
    """`train_grf.sh`: GRF 3 vs 1 + keeper (241,782 params at obs 25, 19 actions); G2 = G1,
    sub-processor 1 with one 128-wide head, message encoder and decoder."""
    cfg = MagicConfig(
        hid_size=128,
        directed=True,
        gat_num_heads=1,
        gat_hid_size=128,
        gat_num_heads_out=1,
        ge_num_heads=8,
        use_gat_encoder=True,
        gat_encoder_out_size=32,
        self_loop_type1=2,
        self_loop_type2=2,
        first_gat_normalize=True,
        second_gat_normalize=True,
        message_encoder=True,
        message_decoder=True,
    )
    return dataclasses.replace(cfg, **overrides)


PRESETS = {"pp_medium": pp_medium, "pp_hard": pp_hard, "tj": tj, "grf": grf}


class SchedulerMLP(nn.Module):
    """Linear-ReLU-Linear-ReLU-Linear (`sub_scheduler_mlp1/2`); names follow nn.Sequential's indices.

    With the GAT encoder (d = gat_encoder_out_size): 2d -> d/2 -> d/2 -> 2; without: 2h -> h/2 -> h/8 -> 2.
    """

    sizes: tuple[int, int, int]
    init_kind: Init = "torch"
    zero: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kw = {"init_kind": self.init_kind, "zero_kernel": self.zero, "zero_bias": self.zero}
        x = nn.relu(Linear(self.sizes[0], name="layers_0", **kw)(x))
        x = nn.relu(Linear(self.sizes[1], name="layers_2", **kw)(x))
        return Linear(self.sizes[2], name="layers_4", **kw)(x)


def sub_scheduler(
    mlp: nn.Module,
    e: jax.Array,
    pair_mask: jax.Array,
    key: jax.Array,
    *,
    directed: bool,
    tau: float,
    argmax: bool,
) -> jax.Array:
    """One hard-attention graph (`MAGIC.sub_scheduler`).

    e: [n, d] encoded round-0 messages; pair_mask: [n, n] = alive_i * alive_j (* links).
    Returns G [n, n] with G[i, j] = 1 when j sends to i.
    """
    n, d = e.shape
    x = jnp.concatenate(
        [jnp.broadcast_to(e[:, None, :], (n, n, d)), jnp.broadcast_to(e[None, :, :], (n, n, d))], axis=-1
    )  # x[i, j] = [e_i, e_j]
    logits = mlp(x) if directed else 0.5 * mlp(x) + 0.5 * mlp(jnp.swapaxes(x, 0, 1))
    y = gumbel_softmax_st(logits, key, tau=tau, argmax=argmax)
    return y[..., 1] * pair_mask


def _gat(cfg: MagicConfig, features: int, name: str, **kw) -> GraphAttention:
    """A GAT layer of this config (slope, masking of the variant, init); kw: heads and self-loop
    rule, average, normalize of the layer."""
    masking = "paper" if cfg.variant == "paper" else "multiply"
    return GraphAttention(features, negative_slope=cfg.negative_slope, masking=masking, init_kind=cfg.init, name=name,
                          **kw)  # fmt: skip


class MagicNet(nn.Module):
    """The MAGIC network for one environment (see the module docstring)."""

    cfg: MagicConfig
    action_spec: ActionSpec

    @nn.compact
    def __call__(self, obs, alive, carry, key, comm_action, link_mask, message_noise, deterministic):
        del comm_action  # MAGIC has no gate
        cfg = self.cfg
        hid, init = cfg.hid_size, cfg.init
        paper = cfg.variant == "paper"
        zeros = cfg.comm_init == "zeros"
        k_s1, k_s2, k_n0, k_n1 = jax.random.split(key, 4)

        x = Linear(hid, init_kind=init, name="obs_encoder")(obs)
        h, c = LSTMCell(hid, init_kind=init, name="lstm_cell")(x, carry["h"], carry["c"])

        # agent_mask of the reference (`get_agent_mask`, times 0 under --comm_mask_zero)
        mask = alive * (0.0 if cfg.comm_blocked else 1.0)
        pair = mask[:, None] * mask[None, :]  # `get_complete_graph`
        recv = mask
        if link_mask is not None:
            pair = pair * link_mask
            recv = mask * (link_mask.sum(axis=1) > 0)

        comm = h
        if cfg.message_encoder:
            comm = Linear(hid, init_kind=init, zero_kernel=zeros, name="message_encoder")(comm)
        comm = comm * mask[:, None]  # messages from dead agents are zero
        comm = noisy(comm, k_n0, message_noise, mask)
        comm_ori = comm

        argmax = bool(deterministic) and cfg.deterministic_scheduler == "argmax"
        sched = {"directed": cfg.directed, "tau": cfg.gumbel_tau, "argmax": argmax}
        if cfg.use_gat_encoder:
            d = cfg.gat_encoder_out_size
            mlp_sizes = (d // 2, d // 2, 2)
        else:
            mlp_sizes = (hid // 2, hid // 8, 2)

        encoded: list[jax.Array] = []

        def encode() -> jax.Array:
            # The Scheduler's input, computed once and shared by both sub-schedulers.
            if not encoded:
                if cfg.use_gat_encoder:
                    e = _gat(cfg, cfg.gat_encoder_out_size, "gat_encoder", num_heads=cfg.ge_num_heads,
                             self_loop_type=1, average=True, normalize=cfg.gat_encoder_normalize)(comm_ori, pair)  # fmt: skip
                    encoded.append(nn.elu(e) if paper else e)  # Eq. 3.6 has the ELU, the code not
                else:
                    encoded.append(comm_ori)
            return encoded[0]

        if not cfg.first_graph_complete:
            mlp1 = SchedulerMLP(mlp_sizes, init_kind=init, zero=zeros, name="sub_scheduler_mlp1")
            adj1 = sub_scheduler(mlp1, encode(), pair, k_s1, **sched)
        else:
            adj1 = pair

        comm = _gat(cfg, cfg.gat_hid_size, "sub_processor1", num_heads=cfg.gat_num_heads,
                    self_loop_type=cfg.self_loop_type1, average=False, normalize=cfg.first_gat_normalize)(comm, adj1)  # fmt: skip
        comm = nn.elu(comm)
        comm = noisy(comm, k_n1, message_noise, mask)

        if cfg.learn_second_graph and not cfg.second_graph_complete:
            mlp2 = SchedulerMLP(mlp_sizes, init_kind=init, zero=zeros, name="sub_scheduler_mlp2")
            adj2 = sub_scheduler(mlp2, encode(), pair, k_s2, **sched)
        elif not cfg.second_graph_complete:
            adj2 = adj1
        else:
            adj2 = pair

        comm = _gat(cfg, hid, "sub_processor2", num_heads=cfg.gat_num_heads_out, self_loop_type=cfg.self_loop_type2,
                    average=True, normalize=cfg.second_gat_normalize)(comm, adj2)  # fmt: skip
        if paper:
            comm = nn.elu(comm)  # Eq. 3.9
        comm = comm * recv[:, None]  # messages to dead (or unlinked) agents are zero
        if cfg.message_decoder:
            comm = Linear(hid, init_kind=init, zero_kernel=zeros, name="message_decoder")(comm)

        feat = jnp.concatenate([h, comm], axis=-1)
        dist = ActionHead(self.action_spec, init_kind=init, name="action_head")(feat)
        value = ValueHead(init_kind=init, name="value_head")(feat)
        out = output(dist, value, jnp.stack([adj1, adj2]))
        return out, {"h": h, "c": c}


@dataclasses.dataclass(frozen=True)
class MagicPolicy(ModulePolicy):
    """MAGIC as a `Policy`. name "nocomm" is used for the comm-blocked MAGIC of Table 3.4."""

    name: str = "magic"

    config_type = MagicConfig

    @property
    def n_rounds(self) -> int:
        return 2

    def _module(self) -> nn.Module:
        return MagicNet(self.config, self.action_spec)
