"""Returns and advantages over a batch of trajectories, as reverse `lax.scan`s.

Shapes: time leads, agents trail. `reward`, `value`, `alive` are [T, *batch, A] (usually
[T, B, A]); episode flags `terminated`, `truncated`, `done` are [T, *batch] and apply to every agent
of the env. Step t's flags say whether the episode ended with the transition taken at step t, so
step t+1 of the same env belongs to a new episode: nothing flows from t+1 back to t then.

Two choices about where episodes stop are explicit:

truncation (the time limit ended the episode, `truncated & ~terminated`):
  "terminal": treat it like a termination (the MAGIC/IC3Net reference does: no bootstrap).
  "bootstrap": add gamma * V(s_{t+1}) of the pre-reset final state, given as `trunc_value`.
  "drop" (GAE only): Brax's convention: the truncated transition gets zero TD error and is marked
    invalid, so it is left out of the loss (its stored next observation is the reset one).
cut (the batch ends mid-episode at T-1):
  "bootstrap": the tail bootstraps from `last_value` = V(s_T) (default);
  "mask": steps of episodes that don't end inside the batch are marked invalid for the loss;
  "episodes": the batch holds whole episodes (the reference's batching, `rollout(min_steps=...)`):
    computed as "mask", which then only drops the idle steps after each env's last episode.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

Truncation = Literal["terminal", "bootstrap", "drop"]
Cut = Literal["bootstrap", "mask", "episodes"]
CUTS: tuple[str, ...] = ("bootstrap", "mask", "episodes")


def _check_modes(truncation: str, cut: str, allowed_truncation: tuple[str, ...]) -> None:
    if truncation not in allowed_truncation:
        raise ValueError(f"truncation must be one of {allowed_truncation}, got {truncation!r}")
    if cut not in CUTS:
        raise ValueError(f"cut must be one of {CUTS}, got {cut!r}")


def _agent_axis(flag: jax.Array) -> jax.Array:
    """[T, *batch] -> [T, *batch, 1] float, to broadcast episode flags over agents."""
    return flag[..., None].astype(jnp.float32)


def episode_ends_in_batch(done: jax.Array) -> jax.Array:
    """[T, *batch] bool: the episode that step t belongs to ends at some step t' >= t of the batch."""

    def back(ended_next, done_t):
        ended = jnp.logical_or(done_t, ended_next)
        return ended, ended

    _, ended = jax.lax.scan(back, jnp.zeros(done.shape[1:], bool), done, reverse=True)
    return ended


def _truncation_bootstrap(terminated, truncated, trunc_value, truncation, like):
    """[T, *batch, A]: the value added at a step where the time limit (not the rules) ended it."""
    if truncation != "bootstrap":
        return jnp.zeros_like(like)
    if trunc_value is None:
        raise ValueError("truncation='bootstrap' needs trunc_value, V of the final state before the reset")
    time_out = jnp.logical_and(truncated, jnp.logical_not(terminated))
    return _agent_axis(time_out) * trunc_value


def mc_returns(
    reward: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    alive: jax.Array,
    last_value: jax.Array | None = None,
    *,
    gamma: float = 1.0,
    mean_ratio: float = 0.0,
    truncation: Literal["terminal", "bootstrap"] = "terminal",
    trunc_value: jax.Array | None = None,
    agent_end: jax.Array | None = None,
    cut: Cut = "bootstrap",
) -> tuple[jax.Array, jax.Array]:
    """Monte-Carlo returns with the reference's team/individual mixing (`trainer.py::compute_grad`).

        coop_R[t]  = r[t] + gamma * coop_R[t+1]  * (1 - done[t])
        ncoop_R[t] = r[t] + gamma * ncoop_R[t+1] * (1 - done[t]) * (1 - agent_end[t])
        R[t]       = mean_ratio * mean_alive_agents(coop_R[t]) + (1 - mean_ratio) * ncoop_R[t]

    The team mean is over the agents alive at step t (the reference averages over all rows; the
    two agree when every row is a live agent, and padding rows must not dilute the team return).
    `agent_end` [T, *batch, A] is the reference's `is_completed` (an agent's own episode ended
    while the env goes on); None means never. With truncation="bootstrap" a time-out adds
    gamma * trunc_value to both chains; cut="bootstrap" starts both chains from last_value.

    Args:
      reward: [T, *batch, A]. terminated, truncated: [T, *batch] bool. alive: [T, *batch, A] bool.
      last_value: [*batch, A] V(s_T); needed for cut="bootstrap".
    Returns:
      returns [T, *batch, A] float32 and valid [T, *batch] bool (False only on the unfinished tail
      with cut="mask" or "episodes"; the returns there are partial sums and must not be used).
    """
    _check_modes(truncation, cut, ("terminal", "bootstrap"))
    reward = reward.astype(jnp.float32)
    done = jnp.logical_or(terminated, truncated)
    if cut == "bootstrap":
        if last_value is None:
            raise ValueError("cut='bootstrap' needs last_value, V of the state after the batch's last step")
        start = last_value.astype(jnp.float32)
        valid = jnp.ones(done.shape, bool)
    else:
        start = jnp.zeros(reward.shape[1:], jnp.float32)
        valid = episode_ends_in_batch(done)
    boot = _truncation_bootstrap(terminated, truncated, trunc_value, truncation, reward)
    cont = 1.0 - _agent_axis(done)
    cont_agent = cont if agent_end is None else cont * (1.0 - agent_end.astype(jnp.float32))
    alive_f = alive.astype(jnp.float32)

    def back(carry, xs):
        coop_next, ncoop_next = carry
        r, c, ca, b, a = xs
        coop = r + gamma * (coop_next * c + b)
        ncoop = r + gamma * (ncoop_next * ca + b)
        team = (coop * a).sum(-1, keepdims=True) / jnp.maximum(a.sum(-1, keepdims=True), 1.0)
        ret = mean_ratio * team + (1.0 - mean_ratio) * ncoop
        return (coop, ncoop), ret

    _, returns = jax.lax.scan(back, (start, start), (reward, cont, cont_agent, boot, alive_f), reverse=True)
    return returns, valid


def gae(
    reward: jax.Array,
    value: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    last_value: jax.Array | None = None,
    *,
    gamma: float = 0.99,
    lam: float = 0.95,
    truncation: Truncation = "bootstrap",
    trunc_value: jax.Array | None = None,
    cut: Cut = "bootstrap",
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Generalised advantage estimation with terminations and time-outs kept apart.

        delta[t] = r[t] + gamma * next[t] - V[t]
        A[t]     = delta[t] + gamma * lam * (1 - done[t]) * A[t+1]
    with next[t] = V[t+1] inside an episode, 0 after a termination, and after a time-out
    trunc_value[t] ("bootstrap"), 0 ("terminal"), or the step dropped ("drop": delta 0, invalid).
    At the batch end next[T-1] = last_value (cut="bootstrap") or the unfinished tail is invalid.

    Args:
      reward, value: [T, *batch, A]. terminated, truncated: [T, *batch] bool.
      last_value: [*batch, A] V(s_T); needed for cut="bootstrap".
      trunc_value: [T, *batch, A] V of the pre-reset final state; read where truncated.
    Returns:
      advantages [T, *batch, A], value targets (advantages + value) [T, *batch, A], and
      valid [T, *batch] bool (steps the loss may use).
    """
    _check_modes(truncation, cut, ("terminal", "bootstrap", "drop"))
    reward = reward.astype(jnp.float32)
    value = value.astype(jnp.float32)
    done = jnp.logical_or(terminated, truncated)
    time_out = jnp.logical_and(truncated, jnp.logical_not(terminated))
    if cut == "bootstrap":
        if last_value is None:
            raise ValueError("cut='bootstrap' needs last_value, V of the state after the batch's last step")
        tail = last_value.astype(jnp.float32)
        valid = jnp.ones(done.shape, bool)
    else:
        tail = jnp.zeros(value.shape[1:], jnp.float32)
        valid = episode_ends_in_batch(done)
    next_value = jnp.concatenate([value[1:], tail[None]], axis=0)
    cont = 1.0 - _agent_axis(done)
    boot = _truncation_bootstrap(terminated, truncated, trunc_value, truncation, reward)
    delta = reward + gamma * (cont * next_value + boot) - value
    if truncation == "drop":
        delta = delta * (1.0 - _agent_axis(time_out))
        valid = jnp.logical_and(valid, jnp.logical_not(time_out))

    def back(adv_next, xs):
        d, c = xs
        adv = d + gamma * lam * c * adv_next
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(tail), (delta, cont), reverse=True)
    return adv, adv + value, valid
