"""The graph-attention layer of MAGIC's Scheduler encoder and Message Processor.

Reference: `gnn_layers.py::GraphAttention` (CORE-Robotics-Lab/MAGIC). Per head k, with rows i the
receivers and columns j the senders (`adj[i, j] = 1`: j sends to i):

    h          = x @ W                                   [N, heads, out]
    adj        <- self-loop rule (0: remove, 1: force, 2: keep what the scheduler chose)
    e[i, j, k] = LeakyReLU_0.2(a_i[k] . h[i, k] + a_j[k] . h[j, k])
    "multiply" (reference): att = softmax_j(e * adj) * adj
        masked logits become 0 rather than -inf, so without `normalize` every masked entry still
        adds exp(0) to the denominator and rows sum to < 1; the products keep d/d adj.
    "paper" (Eq. 3.8 of the thesis): att = adj * exp(e) / sum_j adj * exp(e)
        the value of -inf masking, with the gradient w.r.t. adj that Eq. 3.8 keeps; rows with no
        edge give zeros.
    normalize: att += 1e-15 (unless self_loop_type == 1), att /= sum_j att, att *= adj
    out[i] = concat_k (average=False) or mean_k (average=True) of sum_j att[i, j, k] h[j, k]; + bias

A row without any incoming edge outputs just the bias. Dropout is 0 in every MAGIC run, so it is
not implemented. LeakyReLU's derivative at exactly 0 is torch's (the slope), not JAX's (1): it is
hit whenever two rows of x are zero (an agent that got no round-1 edge enters round 2 as ELU(0)).
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from magic_mj.policies.torch_init import Init, check_init, torch_xavier_normal

Masking = Literal["multiply", "paper"]
MASKINGS: tuple[str, ...] = ("multiply", "paper")


def _check(self_loop_type: int, masking: str) -> None:
    if self_loop_type not in (0, 1, 2):
        raise ValueError(f"self_loop_type must be 0 (remove), 1 (force) or 2 (keep), got {self_loop_type!r}")
    if masking not in MASKINGS:
        raise ValueError(f"unknown masking {masking!r}; choose one of {MASKINGS}")


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def leaky_relu(x: jax.Array, negative_slope: float = 0.2) -> jax.Array:
    """torch.nn.functional.leaky_relu: x for x > 0, else slope * x, with torch's derivative
    (1 for x > 0, `negative_slope` for x <= 0; `jax.nn.leaky_relu` gives 1 at x == 0)."""
    return jnp.where(x > 0, x, negative_slope * x)


@leaky_relu.defjvp
def _leaky_relu_jvp(negative_slope, primals, tangents):
    (x,), (t,) = primals, tangents
    return leaky_relu(x, negative_slope), jnp.where(x > 0, 1.0, negative_slope).astype(t.dtype) * t


def apply_self_loops(adj: jax.Array, self_loop_type: int) -> jax.Array:
    """adj [N, N] -> adj with the reference's self-loop rule.

    The reference's comments on these branches are swapped; the code (followed here) does:
    0 -> adj * (1 - I); 1 -> I + adj * (1 - I) (a self-loop even for dead agents); 2 -> adj.
    """
    n = adj.shape[-1]
    eye = jnp.eye(n, dtype=adj.dtype)
    if self_loop_type == 0:
        return adj * (1.0 - eye)
    if self_loop_type == 1:
        return eye + adj * (1.0 - eye)
    return adj


def attention_weights(
    h: jax.Array,
    adj: jax.Array,
    a_i: jax.Array,
    a_j: jax.Array,
    *,
    self_loop_type: int = 2,
    normalize: bool = False,
    negative_slope: float = 0.2,
    masking: Masking = "multiply",
) -> jax.Array:
    """Attention coefficients att [N, N, heads] (receiver i, sender j, head k).

    h: [N, heads, out] transformed features; adj: [N, N] (before the self-loop rule);
    a_i, a_j: [heads, out, 1].
    """
    _check(self_loop_type, masking)
    adj = apply_self_loops(adj.astype(h.dtype), self_loop_type)
    coeff_i = jnp.einsum("nho,ho->nh", h, a_i[..., 0])  # receiver term, [N, heads]
    coeff_j = jnp.einsum("nho,ho->nh", h, a_j[..., 0])  # sender term
    e = leaky_relu(coeff_i[:, None, :] + coeff_j[None, :, :], negative_slope)  # [N, N, heads]
    adj3 = adj[:, :, None]
    if masking == "multiply":
        att = jax.nn.softmax(e * adj3, axis=1) * adj3
    else:
        # Shift by the row max over the edges (cancels in the ratio). Masked entries still need
        # exp(e) for d/d adj; capping their exponent at 30 avoids inf * 0 without touching values.
        edge = adj3 > 0
        shift = jnp.max(jnp.where(edge, e, -jnp.inf), axis=1, keepdims=True)
        shift = jax.lax.stop_gradient(jnp.where(jnp.isfinite(shift), shift, 0.0))
        num = adj3 * jnp.exp(jnp.where(edge, e - shift, jnp.minimum(e - shift, 30.0)))
        den = jnp.sum(num, axis=1, keepdims=True)
        att = num / jnp.where(den > 0, den, 1.0)
    if normalize:
        if self_loop_type != 1:
            att = att + 1e-15  # the reference's guard; with forced self-loops no row is empty
        att = att / jnp.sum(att, axis=1, keepdims=True)
        att = att * adj3
    return att


def graph_attention(
    params: dict[str, jax.Array],
    x: jax.Array,
    adj: jax.Array,
    *,
    num_heads: int,
    out_features: int,
    self_loop_type: int = 2,
    average: bool = False,
    normalize: bool = False,
    negative_slope: float = 0.2,
    masking: Masking = "multiply",
    return_attention: bool = False,
):
    """The layer as a pure function.

    params: {"W": [in, heads*out], "a_i": [heads, out, 1], "a_j": [heads, out, 1],
             "bias": [out] if average else [heads*out] (optional)}
    x: [N, in]; adj: [N, N] in [0, 1], adj[i, j] = 1 means j sends to i.
    Returns out: [N, out] (average) or [N, heads*out] (concat); with return_attention also
    att [N, N, heads].
    """
    n = x.shape[0]
    h = (x @ params["W"]).reshape(n, num_heads, out_features)
    att = attention_weights(
        h,
        adj,
        params["a_i"],
        params["a_j"],
        self_loop_type=self_loop_type,
        normalize=normalize,
        negative_slope=negative_slope,
        masking=masking,
    )
    out = jnp.einsum("ijk,jko->iko", att, h)  # [N, heads, out]
    out = out.mean(axis=1) if average else out.reshape(n, num_heads * out_features)
    if "bias" in params:
        out = out + params["bias"]
    return (out, att) if return_attention else out


class GraphAttention(nn.Module):
    """Flax wrapper of `graph_attention` with the reference's parameters and initialisation.

    Parameters: W [in, heads*out], a_i and a_j [heads, out, 1], bias [out] (average) or
    [heads*out] (concat). "torch" init: xavier_normal, gain = calculate_gain('relu') = sqrt(2),
    PyTorch fan rules; bias zeros (`gnn_layers.py::reset_parameters`).
    Call: x [N, in], adj [N, N] -> [N, out] or [N, heads*out].
    """

    out_features: int
    num_heads: int = 1
    self_loop_type: int = 2
    average: bool = False
    normalize: bool = False
    negative_slope: float = 0.2
    masking: Masking = "multiply"
    use_bias: bool = True
    init_kind: Init = "torch"

    @nn.compact
    def __call__(self, x: jax.Array, adj: jax.Array) -> jax.Array:
        check_init(self.init_kind)
        _check(self.self_loop_type, self.masking)
        in_features = x.shape[-1]
        if self.init_kind == "torch":
            w_init = a_init = torch_xavier_normal(math.sqrt(2.0))
        else:
            w_init = a_init = nn.initializers.glorot_normal()
        heads, out = self.num_heads, self.out_features
        params = {
            "W": self.param("W", w_init, (in_features, heads * out)),
            "a_i": self.param("a_i", a_init, (heads, out, 1)),
            "a_j": self.param("a_j", a_init, (heads, out, 1)),
        }
        if self.use_bias:
            params["bias"] = self.param(
                "bias", nn.initializers.zeros, (out if self.average else heads * out,)
            )
        y, att = graph_attention(
            params,
            x,
            adj,
            num_heads=heads,
            out_features=out,
            self_loop_type=self.self_loop_type,
            average=self.average,
            normalize=self.normalize,
            negative_slope=self.negative_slope,
            masking=self.masking,
            return_attention=True,
        )
        self.sow("intermediates", "attention", att)
        return y
