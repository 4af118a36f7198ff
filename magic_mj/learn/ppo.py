"""Recurrent PPO over the same rollouts: GAE, clipped surrogate, minibatches over envs, epochs.

Minibatches split the B envs, never time: a recurrent (and communicating) policy needs whole
sequences, so each minibatch re-runs the policy over all T steps of its envs from their stored
initial carries (`rollout.replay`, same keys and gate choices as the rollout, so the first
epoch's first ratio is exactly 1). Time-outs are not terminal: by default they bootstrap from the
value of the final state (`truncation="bootstrap"`, needs the rollout's `trunc_value`).

Loss (means over valid alive agent-steps of the minibatch):
    -min(rho * A, clip(rho, 1 - eps, 1 + eps) * A) + value_coeff * 0.5 * (V - target)^2 - entropy_coef * H
with optional value clipping around the rollout's values and advantage normalisation. With a
teacher (`Trajectory.teacher_action`, kickstarting: Schmitt et al. 2018, "Kickstarting deep
reinforcement learning") the loss adds `teacher_coef * -log pi(teacher action)` over the same
agent-steps: the policy imitates the task's scripted heuristic at the states it visits itself,
while the PPO term improves on it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax

from magic_mj import config as config_lib
from magic_mj.learn import returns as returns_lib
from magic_mj.learn.rollout import Trajectory, replay
from magic_mj.policies import heads
from magic_mj.policies.base import Policy
from magic_mj.spaces import ActionSpec


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO-only settings (the shared ones, lr, gamma, value_coeff, entropy_coef, live in TrainConfig)."""

    epochs: int = 4
    """Passes over each rollout."""
    num_minibatches: int = 4
    """Minibatches per epoch; each holds num_envs / num_minibatches whole env sequences."""
    clip_eps: float = 0.2
    gae_lambda: float = 0.95
    value_clip_eps: float | None = None
    """Clip V to within this of the rollout's value (PPO2 style); None: no value clipping."""
    normalize_advantages: bool = True
    """Standardise advantages over each minibatch's valid alive agent-steps."""

    def __post_init__(self):
        config_lib.check_fields(self)
        if self.epochs < 1 or self.num_minibatches < 1:
            raise ValueError(f"PPO needs epochs >= 1 and num_minibatches >= 1, got {self}")
        if not self.clip_eps > 0 or not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"PPO needs clip_eps > 0 and 0 <= gae_lambda <= 1, got {self}")
        if self.value_clip_eps is not None and not self.value_clip_eps > 0:
            raise ValueError(f"value_clip_eps must be > 0 or None, got {self.value_clip_eps}")


def ppo_loss(
    params: Any,
    policy: Policy,
    spec: ActionSpec,
    traj: Trajectory,
    advantages: jax.Array,
    targets: jax.Array,
    valid: jax.Array,
    *,
    config: PPOConfig,
    value_coeff: float,
    entropy_coef: float,
    detach_gap: int,
    message_noise: float | jax.Array = 0.0,
    bound: heads.Bound = "tanh",
    teacher_coef: float | jax.Array = 0.0,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Clipped PPO loss on a minibatch trajectory [T, b]; advantages, targets [T, b, A]; valid [T, b]."""
    out = replay(policy, spec, params, traj, detach_gap=detach_gap, message_noise=message_noise, bound=bound)
    w = traj.alive.astype(jnp.float32) * valid[..., None]
    n = jnp.maximum(w.sum(), 1.0)

    def mean(x):
        return (w * x).sum() / n

    adv = advantages
    if config.normalize_advantages:
        mu = mean(adv)
        adv = (adv - mu) / (jnp.sqrt(mean((adv - mu) ** 2)) + 1e-8)
    log_ratio = out.log_prob - traj.log_prob
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps)
    policy_loss = mean(-jnp.minimum(ratio * adv, clipped * adv))
    v_err = (out.value - targets) ** 2
    if config.value_clip_eps is not None:
        v_clip = traj.value + jnp.clip(out.value - traj.value, -config.value_clip_eps, config.value_clip_eps)
        v_err = jnp.maximum(v_err, (v_clip - targets) ** 2)
    value_loss = 0.5 * mean(v_err)
    entropy = mean(out.entropy)
    loss = policy_loss + value_coeff * value_loss - entropy_coef * entropy
    extra = {}
    if out.teacher_log_prob is not None:
        teacher_loss = mean(-out.teacher_log_prob)
        loss = loss + teacher_coef * teacher_loss
        extra = {"teacher_loss": teacher_loss, "teacher_coef": jnp.asarray(teacher_coef, jnp.float32)}
    metrics = {
        "loss": loss,
        "action_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        "approx_kl": mean((ratio - 1.0) - log_ratio),
        "clip_frac": mean((jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32)),
        **extra,
    }
    return loss, metrics


def ppo_update(
    params: Any,
    opt_state: Any,
    traj: Trajectory,
    key: jax.Array,
    *,
    policy: Policy,
    spec: ActionSpec,
    optimizer: optax.GradientTransformation,
    config: PPOConfig,
    gamma: float,
    value_coeff: float,
    entropy_coef: float,
    detach_gap: int,
    truncation: str = "bootstrap",
    cut: str = "bootstrap",
    message_noise: float | jax.Array = 0.0,
    bound: heads.Bound = "tanh",
    teacher_coef: float | jax.Array = 0.0,
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """`config.epochs` passes of `config.num_minibatches` gradient steps; metrics are means over them."""
    num_envs = traj.ep_step.shape[1]
    if num_envs % config.num_minibatches:
        raise ValueError(f"num_envs {num_envs} must be divisible by num_minibatches {config.num_minibatches}")
    mb = num_envs // config.num_minibatches
    adv, targets, valid = returns_lib.gae(
        traj.reward, traj.value, traj.terminated, traj.truncated, traj.last_value,
        gamma=gamma, lam=config.gae_lambda, truncation=truncation, trunc_value=traj.trunc_value, cut=cut,
    )  # fmt: skip
    grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)
    loss_kwargs = dict(
        config=config, value_coeff=value_coeff, entropy_coef=entropy_coef, detach_gap=detach_gap,
        message_noise=message_noise, bound=bound, teacher_coef=teacher_coef,
    )  # fmt: skip

    def minibatch(carry, idx):
        params, opt_state = carry
        sub = traj.take_envs(idx)
        (_, metrics), grads = grad_fn(
            params, policy, spec, sub, adv[:, idx], targets[:, idx], valid[:, idx], **loss_kwargs
        )
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        metrics["grad_norm"] = optax.tree.norm(grads)
        return (params, opt_state), metrics

    def epoch(carry, k):
        perm = jax.random.permutation(k, num_envs).reshape(config.num_minibatches, mb)
        return jax.lax.scan(minibatch, carry, perm)

    (params, opt_state), metrics = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, config.epochs)
    )
    metrics = jax.tree.map(jnp.mean, metrics)
    w = traj.alive * valid[..., None]
    metrics["mean_return_target"] = (w * targets).sum() / jnp.maximum(w.sum(), 1)
    return params, opt_state, metrics
