"""PyTorch-matching initialisation, and the two layers whose parameterisation must match PyTorch.

Every policy config has `init: Literal["torch", "flax"]`:

- "torch" (default) draws what the reference code (PyTorch 1.5, `CORE-Robotics-Lab/MAGIC`) draws:
  `nn.Linear`: W and b ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (kaiming_uniform with a=sqrt(5) gives
  exactly this bound for W); `nn.LSTMCell` / `nn.LSTM`: every weight and both biases ~
  U(-1/sqrt(hidden), 1/sqrt(hidden)) (no forget-gate bias trick); `GraphAttention`
  (`gnn_layers.py::reset_parameters`): W, a_i, a_j ~ xavier_normal with gain sqrt(2) under PyTorch's
  fan rules (2-D [r, c]: fan_in = c, fan_out = r; 3-D [h, o, k]: fan_in = o*k, fan_out = h*k) and a
  zero bias.
- "flax" uses Flax's conventions: lecun_normal kernels and zero biases for Linear layers; for the
  LSTM, lecun_normal input kernel, orthogonal recurrent kernel and zero biases (as
  `flax.linen.LSTMCell`); glorot_normal (gain 1) for the GAT tensors with Flax's fan rules.
  Same shapes and parameter counts, different distributions; only useful as an ablation.

Kernels are stored Flax-style as [in, out] (the transpose of PyTorch's [out, in] weight); biases
are separate so PyTorch state dicts map one to one (transpose the weights).
"""

from __future__ import annotations

import math
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

Init = Literal["torch", "flax"]
INITS: tuple[str, ...] = ("torch", "flax")


def check_init(init: str) -> None:
    if init not in INITS:
        raise ValueError(f"unknown init {init!r}; choose one of {INITS}")


def uniform(bound: float):
    """U(-bound, bound), float32."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


def torch_fans(shape: tuple[int, ...]) -> tuple[int, int]:
    """PyTorch's `_calculate_fan_in_and_fan_out` on a tensor of PyTorch shape `shape`."""
    if len(shape) < 2:
        raise ValueError(f"fans need a tensor with >= 2 dims, got shape {shape}")
    receptive = math.prod(shape[2:])
    return shape[1] * receptive, shape[0] * receptive


def torch_xavier_normal(gain: float = 1.0):
    """`torch.nn.init.xavier_normal_` on a tensor stored in PyTorch layout (same shape here).

    std = gain * sqrt(2 / (fan_in + fan_out)). The GAT tensors are stored in the reference's own
    layout (W [in, heads*out], a [heads, out, 1]), so PyTorch's fan rules apply verbatim.
    """

    def init(key, shape, dtype=jnp.float32):
        fan_in, fan_out = torch_fans(tuple(shape))
        std = gain * math.sqrt(2.0 / (fan_in + fan_out))
        return std * jax.random.normal(key, shape, dtype)

    return init


def linear_inits(fan_in: int, init: Init, *, zero_kernel: bool = False, zero_bias: bool = False):
    """(kernel_init, bias_init) for a Linear layer with `fan_in` inputs."""
    check_init(init)
    if init == "torch":
        bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
        k, b = uniform(bound), uniform(bound)
    else:
        k, b = nn.initializers.lecun_normal(), nn.initializers.zeros
    if zero_kernel:
        k = nn.initializers.zeros
    if zero_bias:
        b = nn.initializers.zeros
    return k, b


class Linear(nn.Module):
    """`torch.nn.Linear(in, features)` on the last axis: x @ kernel + bias.

    kernel [in, features], bias [features]. `zero_kernel` / `zero_bias` implement the reference's
    `--comm_init zeros` (weights filled with 0 after construction).
    """

    features: int
    init_kind: Init = "torch"
    zero_kernel: bool = False
    zero_bias: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        fan_in = x.shape[-1]
        k_init, b_init = linear_inits(
            fan_in, self.init_kind, zero_kernel=self.zero_kernel, zero_bias=self.zero_bias
        )
        kernel = self.param("kernel", k_init, (fan_in, self.features))
        bias = self.param("bias", b_init, (self.features,))
        return x @ kernel + bias


def lstm_gates(gates: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array]:
    """PyTorch LSTM cell update from pre-activations `gates` [..., 4*hid] in PyTorch's chunk
    order (input, forget, cell, output): c' = f*c + i*g, h' = o*tanh(c'). Returns (h', c')."""
    i, f, g, o = jnp.split(gates, 4, axis=-1)
    c_new = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    h_new = jax.nn.sigmoid(o) * jnp.tanh(c_new)
    return h_new, c_new


def lstm_params(module: nn.Module, suffix: str, in_size: int, hid: int, init: Init):
    """Declare one PyTorch LSTM direction's parameters on `module`:
    kernel_ih{suffix} [in, 4*hid], kernel_hh{suffix} [hid, 4*hid], bias_ih{suffix}, bias_hh{suffix}
    [4*hid] (PyTorch keeps two bias vectors; both are parameters, as in its state dict)."""
    check_init(init)
    if init == "torch":
        u = uniform(1.0 / math.sqrt(hid))
        k_ih, k_hh, b = u, u, u
    else:
        k_ih, k_hh, b = nn.initializers.lecun_normal(), nn.initializers.orthogonal(), nn.initializers.zeros
    return (
        module.param("kernel_ih" + suffix, k_ih, (in_size, 4 * hid)),
        module.param("kernel_hh" + suffix, k_hh, (hid, 4 * hid)),
        module.param("bias_ih" + suffix, b, (4 * hid,)),
        module.param("bias_hh" + suffix, b, (4 * hid,)),
    )


class LSTMCell(nn.Module):
    """`torch.nn.LSTMCell(in, hid)`: 4*hid*(in+hid) + 2*4*hid parameters (b_ih and b_hh).

    x: [..., in], h, c: [..., hid] -> (h', c'), each [..., hid].
    """

    hid: int
    init_kind: Init = "torch"

    @nn.compact
    def __call__(self, x: jax.Array, h: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array]:
        k_ih, k_hh, b_ih, b_hh = lstm_params(self, "", x.shape[-1], self.hid, self.init_kind)
        return lstm_gates(x @ k_ih + b_ih + h @ k_hh + b_hh, c)
