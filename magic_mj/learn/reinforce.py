"""REINFORCE with a learned baseline, as the MAGIC/IC3Net reference trains (`trainer.py`).

    R    = per-agent Monte-Carlo returns (gamma 1, team/individual mix `mean_ratio`)
    A    = R - stop_gradient(V)
    loss = [ sum alive * (-A * log pi) + value_coeff * sum alive * (V - R)^2
             - entropy_coef * sum alive * H ] / (number of env steps in the batch)

Sums run over time, envs and agents; log pi includes the gate's log-prob. Dividing by env steps
(not agent-steps) is the reference's `stat['num_steps']` normalisation over all its processes.
`alive` in the loss is the mask after the step (`info['alive_mask']` of the transition, as the
reference weights it; the policy saw the one before), and an agent's return stops where its own
episode ends (`env.agent_end`, Traffic Junction's `is_completed`). With cut="episodes" the batch
holds whole episodes (`rollout(min_steps=...)`): returns never bootstrap, as the reference's.
The reference back-propagates through the graph built while acting; here the policy is re-run over
the stored trajectory (`rollout.replay`) with the same keys and recorded gate choices, which gives
the same graphs and so the same gradients, with BPTT cut every `detach_gap` episode steps.
The optimiser (RMSprop alpha 0.97, eps 1e-6 outside the sqrt, no clipping) is built by the caller.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax

from magic_mj.learn import returns as returns_lib
from magic_mj.learn.rollout import Trajectory, replay
from magic_mj.policies import heads
from magic_mj.policies.base import Policy
from magic_mj.spaces import ActionSpec


def reinforce_loss(
    params: Any,
    policy: Policy,
    spec: ActionSpec,
    traj: Trajectory,
    *,
    gamma: float = 1.0,
    mean_ratio: float = 0.0,
    value_coeff: float = 0.01,
    entropy_coef: float = 0.0,
    detach_gap: int = 10,
    truncation: str = "terminal",
    cut: str = "bootstrap",
    message_noise: float | jax.Array = 0.0,
    bound: heads.Bound = "tanh",
    loss_alive: str = "after",
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The reference loss on one trajectory batch [T, B]; returns (loss, metrics).

    With cut="mask" the unfinished tail is left out of the sums and of the step count; with
    cut="episodes" the idle steps after each env's last episode are. loss_alive: which alive mask
    weights the loss, "after" the step (the reference's) or "before" it (what the policy saw).
    Metrics (per env step, as the reference logs them): action_loss, value_loss; entropy is the
    mean over alive agent-steps.
    """
    if loss_alive not in ("after", "before"):
        raise ValueError(f"loss_alive must be 'after' or 'before', got {loss_alive!r}")
    out = replay(policy, spec, params, traj, detach_gap=detach_gap, message_noise=message_noise, bound=bound)
    ret, valid = returns_lib.mc_returns(
        traj.reward, traj.terminated, traj.truncated, traj.alive, traj.last_value,
        gamma=gamma, mean_ratio=mean_ratio, truncation=truncation, trunc_value=traj.trunc_value,
        agent_end=traj.agent_end, cut=cut,
    )  # fmt: skip
    if traj.step_valid is not None:
        valid = valid & traj.step_valid
    alive = traj.next_alive if loss_alive == "after" and traj.next_alive is not None else traj.alive
    w = alive.astype(jnp.float32) * valid[..., None]
    n_steps = jnp.maximum(valid.sum(), 1).astype(jnp.float32)
    adv = ret - jax.lax.stop_gradient(out.value)
    action_loss = -(w * adv * out.log_prob).sum() / n_steps
    value_loss = (w * (out.value - ret) ** 2).sum() / n_steps
    entropy_sum = (w * out.entropy).sum()
    loss = action_loss + value_coeff * value_loss - entropy_coef * entropy_sum / n_steps
    metrics = {
        "loss": loss,
        "action_loss": action_loss,
        "value_loss": value_loss,
        "entropy": entropy_sum / jnp.maximum(w.sum(), 1.0),
        "mean_return_target": (w * ret).sum() / jnp.maximum(w.sum(), 1.0),
    }
    return loss, metrics


def reinforce_update(
    params: Any,
    opt_state: Any,
    traj: Trajectory,
    key: jax.Array,
    *,
    policy: Policy,
    spec: ActionSpec,
    optimizer: optax.GradientTransformation,
    **loss_kwargs,
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """One gradient step on the whole batch (the reference does one per batch). `key` is unused
    (kept for the learners' common signature); loss_kwargs go to `reinforce_loss`."""
    del key
    grad_fn = jax.value_and_grad(reinforce_loss, has_aux=True)
    (_, metrics), grads = grad_fn(params, policy, spec, traj, **loss_kwargs)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    metrics["grad_norm"] = optax.tree.norm(grads)
    return params, opt_state, metrics
