"""Action and value heads, and the action-distribution math the learners use.

All functions act on one agent-row batch (`dist` leaves have leading axis n_agents); vmap over
environments and time as needed.

Discrete (`ActionSpec.kind == "discrete"`): dist = {"logits": [n, n_heads, n_actions]}, log-softmax
normalised per head (`magic.py`: `F.log_softmax(action_head(...))`, one Linear per head). The
action is int32 [n] (n_heads == 1) or [n, n_heads]; its log-prob is the sum of the heads'
log-probs (`utils.multinomials_log_density` in the reference).

Continuous: dist = {"mean": [n, dim], "log_std": [n, dim]} of a Gaussian over the pre-bound
variable u; the log-std is a state-independent parameter initialised to 0 (as the reference's
`action_log_std = nn.Parameter(torch.zeros(1, dim))`). Two ways to respect [low, high]:
- bound="tanh" (default): a = c + s * tanh(u), c = (high+low)/2, s = (high-low)/2. log_prob applies
  the change of variables log p(a) = log N(u) - sum_d log(s * (1 - tanh(u)^2)), with the stable
  log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)). `entropy` is an approximation (the exact
  one has no closed form): H(u) + sum_d log(s (1 - tanh(mean)^2)), the log-Jacobian taken at the
  mean; by Jensen (log sech^2 is concave) it upper-bounds the true entropy.
  log_prob inverts tanh (atanh of the action clipped to +-(1 - 1e-6)), which loses precision for
  |u| >~ 7; `sample_and_log_prob` returns the exact log-prob of a fresh sample.
- bound="clip": a = clip(u, low, high), scored as the clipped Gaussian (Fujita & Maeda 2018):
  an action on a bound gets the log of the Gaussian tail mass beyond it, an interior action the
  Gaussian log-density. `entropy` returns the Gaussian's (an approximation).
"""

from __future__ import annotations

import math
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr

from magic_mj.policies.torch_init import Init, Linear
from magic_mj.spaces import ActionSpec

Bound = Literal["tanh", "clip"]
BOUNDS: tuple[str, ...] = ("tanh", "clip")
_LOG_2PI = math.log(2.0 * math.pi)
_TANH_EDGE = 1.0 - 1e-6


class ActionHead(nn.Module):
    """features [n, in] -> dist (see the module docstring).

    Discrete: one Linear(in, n_heads * n_actions) (the same parameters and PyTorch init as the
    reference's n_heads separate Linear(in, n_actions)), reshaped and log-softmaxed.
    Continuous: Linear(in, dim) for the mean and a learned log-std [dim] initialised to 0.
    """

    spec: ActionSpec
    init_kind: Init = "torch"

    @nn.compact
    def __call__(self, x: jax.Array) -> dict[str, jax.Array]:
        spec = self.spec
        n = x.shape[0]
        if spec.kind == "discrete":
            logits = Linear(spec.n_heads * spec.n_actions, init_kind=self.init_kind, name="linear")(x)
            logits = logits.reshape(n, spec.n_heads, spec.n_actions)
            return {"logits": jax.nn.log_softmax(logits, axis=-1)}
        mean = Linear(spec.dim, init_kind=self.init_kind, name="mean")(x)
        log_std = self.param("log_std", nn.initializers.zeros, (spec.dim,))
        return {"mean": mean, "log_std": jnp.broadcast_to(log_std, mean.shape)}


class ValueHead(nn.Module):
    """features [n, in] -> values [n]: Linear(in, 1) (`magic.py::value_head`)."""

    init_kind: Init = "torch"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        return Linear(1, init_kind=self.init_kind, name="linear")(x)[..., 0]


def _check(spec: ActionSpec, dist: dict[str, jax.Array], bound: str) -> None:
    if bound not in BOUNDS:
        raise ValueError(f"unknown bound {bound!r}; choose one of {BOUNDS}")
    need = ("logits",) if spec.kind == "discrete" else ("mean", "log_std")
    missing = [k for k in need if k not in dist]
    if missing:
        raise ValueError(f"a {spec.kind} dist needs keys {need}, missing {missing} (got {sorted(dist)})")
    if spec.kind == "discrete":
        shp = dist["logits"].shape
        if len(shp) != 3 or shp[1:] != (spec.n_heads, spec.n_actions):
            raise ValueError(f"logits must be [n_agents, {spec.n_heads}, {spec.n_actions}], got {shp}")
    else:
        shp = dist["mean"].shape
        if len(shp) != 2 or shp[1] != spec.dim or dist["log_std"].shape != shp:
            raise ValueError(
                f"mean and log_std must be [n_agents, {spec.dim}], got {shp} and {dist['log_std'].shape}"
            )


def _scale_center(spec: ActionSpec) -> tuple[float, float]:
    return 0.5 * (spec.high - spec.low), 0.5 * (spec.high + spec.low)


def _gauss_logpdf(x, mean, log_std):
    z = (x - mean) * jnp.exp(-log_std)
    return -0.5 * z * z - log_std - 0.5 * _LOG_2PI


def _log_one_minus_tanh2(u):
    return 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))


def _tanh_log_prob_u(spec: ActionSpec, dist, u):
    scale, _ = _scale_center(spec)
    lp = _gauss_logpdf(u, dist["mean"], dist["log_std"]) - math.log(scale) - _log_one_minus_tanh2(u)
    return lp.sum(-1)


def sample_and_log_prob(
    spec: ActionSpec, dist: dict[str, jax.Array], key: jax.Array, *, bound: Bound = "tanh"
) -> tuple[jax.Array, jax.Array]:
    """(action [n, *spec.shape], log_prob [n]) of one sample; exact for the tanh bound."""
    _check(spec, dist, bound)
    if spec.kind == "continuous" and bound == "tanh":
        mean, log_std = dist["mean"], dist["log_std"]
        u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
        scale, center = _scale_center(spec)
        return center + scale * jnp.tanh(u), _tanh_log_prob_u(spec, dist, u)
    a = sample(spec, dist, key, bound=bound)
    return a, log_prob(spec, dist, a, bound=bound)


def sample(
    spec: ActionSpec, dist: dict[str, jax.Array], key: jax.Array, *, bound: Bound = "tanh"
) -> jax.Array:
    """A sampled action [n, *spec.shape] (int32 for discrete, float32 in [low, high] for continuous)."""
    _check(spec, dist, bound)
    if spec.kind == "discrete":
        a = jax.random.categorical(key, dist["logits"], axis=-1).astype(jnp.int32)  # [n, n_heads]
        return a[:, 0] if spec.n_heads == 1 else a
    mean, log_std = dist["mean"], dist["log_std"]
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    if bound == "clip":
        return jnp.clip(u, spec.low, spec.high)
    scale, center = _scale_center(spec)
    return center + scale * jnp.tanh(u)


def log_prob(
    spec: ActionSpec, dist: dict[str, jax.Array], action: jax.Array, *, bound: Bound = "tanh"
) -> jax.Array:
    """log pi(action) [n]; multi-head discrete actions sum their heads' log-probs."""
    _check(spec, dist, bound)
    n = next(iter(dist.values())).shape[0]
    if spec.kind == "discrete":
        a = jnp.asarray(action).astype(jnp.int32).reshape(n, spec.n_heads)
        logp = jax.nn.log_softmax(dist["logits"], axis=-1)  # idempotent on normalised logits
        return jnp.take_along_axis(logp, a[..., None], axis=-1)[..., 0].sum(-1)
    a = jnp.asarray(action, jnp.float32).reshape(n, spec.dim)
    mean, log_std = dist["mean"], dist["log_std"]
    if bound == "tanh":
        scale, center = _scale_center(spec)
        u = jnp.arctanh(jnp.clip((a - center) / scale, -_TANH_EDGE, _TANH_EDGE))
        return _tanh_log_prob_u(spec, dist, u)
    z_low = (spec.low - mean) * jnp.exp(-log_std)
    z_high = (spec.high - mean) * jnp.exp(-log_std)
    lp = jnp.where(
        a >= spec.high,
        log_ndtr(-z_high),  # P(u >= high)
        jnp.where(a <= spec.low, log_ndtr(z_low), _gauss_logpdf(a, mean, log_std)),
    )
    return lp.sum(-1)


def entropy(spec: ActionSpec, dist: dict[str, jax.Array], *, bound: Bound = "tanh") -> jax.Array:
    """Entropy [n]: exact for discrete (summed over heads); see the module docstring for continuous."""
    _check(spec, dist, bound)
    if spec.kind == "discrete":
        logp = jax.nn.log_softmax(dist["logits"], axis=-1)
        return -(jnp.exp(logp) * logp).sum((-1, -2))
    log_std = dist["log_std"]
    h = 0.5 + 0.5 * _LOG_2PI + log_std
    if bound == "tanh":
        scale, _ = _scale_center(spec)
        h = h + math.log(scale) + _log_one_minus_tanh2(dist["mean"])
    return h.sum(-1)


def mode(spec: ActionSpec, dist: dict[str, jax.Array], *, bound: Bound = "tanh") -> jax.Array:
    """The greedy action [n, *spec.shape]: argmax per head, or the bounded mean."""
    _check(spec, dist, bound)
    if spec.kind == "discrete":
        a = jnp.argmax(dist["logits"], axis=-1).astype(jnp.int32)
        return a[:, 0] if spec.n_heads == 1 else a
    mean = dist["mean"]
    if bound == "clip":
        return jnp.clip(mean, spec.low, spec.high)
    scale, center = _scale_center(spec)
    return center + scale * jnp.tanh(mean)
