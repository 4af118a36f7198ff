"""Batched rollouts: `num_envs` vmapped envs driven by a policy inside one `lax.scan`.

Auto-reset without a reset per step: resetting an MJX env costs about as much as stepping it, and a
`where(done, reset(key), state)` pattern pays it for every env at every step. Instead the rollout
state holds a pool of P pre-computed reset states (`refresh_reset_pool`, once per update, from fresh
keys); the envs that finish at a step take the next unused entries of the pool in turn (a cumulative
sum over the done mask hands out distinct entries), which is a cheap gather. If more than P
episodes end within one rollout the pool wraps around and starts repeat (still with fresh policy
noise); size it to the expected number of episode ends per update.

The policy carry is put back to `policy.initial_carry` where an episode starts, and each env
counts the steps of its current episode (`ep_step`, 0 at the first step), which the learners use
to cut back-propagation every `detach_gap` steps as the reference does.

`replay` re-runs the policy over a stored trajectory with the same per-step keys and the recorded
gate choices, so it reproduces the rollout's graphs and log-probabilities exactly (same params) and
gives gradients; both learners use it.

Shapes: B = num_envs, A = n_agents, T = steps, R = policy.n_rounds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from magic_mj.acting import LinkMaskFn, graph_density, policy_step, sample_actions, tree_where  # noqa: F401  (public here too)
from magic_mj.acting import initial_carry as batched_initial_carry
from magic_mj.policies import heads
from magic_mj.policies.base import Policy
from magic_mj.spaces import ActionSpec
from magic_mj.tasks.base import Env, EnvState


@struct.dataclass
class RolloutState:
    """What persists between rollouts (and updates). Leading axis B unless noted."""

    env_state: EnvState
    carry: Any
    """Policy carry, leaves [B, A, ...]; the initial carry at an episode's first step."""
    comm_action: jax.Array
    """[B, A] int32 gate chosen at the env's previous step (ones at an episode start), for hooks
    and logging; the policy itself keeps what it needs in its carry."""
    ep_step: jax.Array
    """[B] int32 steps taken in the current episode."""
    reset_pool: EnvState
    """[P] pre-computed reset states."""
    pool_next: jax.Array
    """[] int32 index of the next unused pool entry."""


@struct.dataclass
class Trajectory:
    """One rollout, time-major: fields are [T, B, ...] unless noted.

    Step t's `obs`/`alive` are what the policy saw; `reward`, `terminated`, `truncated` and the
    finished episode's `metrics` are the result of acting at t (metrics are 0 where not done).
    """

    obs: jax.Array  # [T, B, A, obs_size]
    alive: jax.Array  # [T, B, A] bool
    action: jax.Array  # [T, B, A, *action_shape]
    comm_action: jax.Array  # [T, B, A] int32, sampled by the policy at t
    reward: jax.Array  # [T, B, A]
    terminated: jax.Array  # [T, B] bool
    truncated: jax.Array  # [T, B] bool
    value: jax.Array  # [T, B, A]
    log_prob: jax.Array  # [T, B, A] action log-prob + gate log-prob
    policy_key: jax.Array  # [T, B] typed keys passed to policy.apply
    ep_step: jax.Array  # [T, B] int32 step index within the episode
    density: jax.Array  # [T, B, R] share of possible edges between distinct alive agents used
    metrics: dict[str, jax.Array]  # name -> [T, B], the env metrics where done, else 0
    link_mask: jax.Array | None  # [T, B, A, A] when a link_mask_fn is given
    trunc_value: jax.Array | None  # [T, B, A] V(pre-reset final state) where time-outs happen
    init_carry: Any  # [B, A, ...] carry entering step 0
    last_value: jax.Array  # [B, A] V(s_T), for bootstrapping the cut at the batch end
    next_alive: jax.Array | None = None  # [T, B, A] alive after the step (pre-reset; the reference's
    #   `info['alive_mask']` that weights its loss)
    agent_end: jax.Array | None = None  # [T, B, A] the agent's own episode ended at t (`env.agent_end`)
    step_valid: jax.Array | None = None  # [T, B] the step is part of the batch (None: all are);
    #   False on the idle steps after an env's last whole episode (`rollout(min_steps=...)`)
    teacher_action: jax.Array | None = None  # [T, B, A, *action_shape] what the teacher (the task's
    #   scripted heuristic, `rollout(teacher=...)`) would have done at the states the policy visited

    @property
    def done(self) -> jax.Array:
        return jnp.logical_or(self.terminated, self.truncated)

    def take_envs(self, idx: jax.Array) -> Trajectory:
        """The sub-batch of envs `idx` [b]; time stays intact (recurrent policies need whole sequences)."""
        time_major = {
            f: jax.tree.map(lambda x: x[:, idx], getattr(self, f))
            for f in self.__dataclass_fields__
            if f not in ("init_carry", "last_value")
        }
        return Trajectory(
            **time_major,
            init_carry=jax.tree.map(lambda x: x[idx], self.init_carry),
            last_value=self.last_value[idx],
        )


def _reset_batch(env: Env, keys: jax.Array) -> EnvState:
    return jax.vmap(env.reset)(keys)


def init_rollout_state(
    env: Env, policy: Policy, key: jax.Array, num_envs: int, pool_size: int = 0
) -> RolloutState:
    """Fresh episodes in every env and a full reset pool. pool_size 0 means num_envs."""
    pool_size = pool_size or num_envs
    k_env, k_pool = jax.random.split(key)
    return RolloutState(
        env_state=_reset_batch(env, jax.random.split(k_env, num_envs)),
        carry=batched_initial_carry(policy, env.n_agents, num_envs),
        comm_action=jnp.ones((num_envs, env.n_agents), jnp.int32),
        ep_step=jnp.zeros(num_envs, jnp.int32),
        reset_pool=_reset_batch(env, jax.random.split(k_pool, pool_size)),
        pool_next=jnp.zeros((), jnp.int32),
    )


def refresh_reset_pool(env: Env, state: RolloutState, key: jax.Array) -> RolloutState:
    """Replace the whole pool by resets from fresh keys (call once per update)."""
    pool_size = jax.tree.leaves(state.reset_pool)[0].shape[0]
    pool = _reset_batch(env, jax.random.split(key, pool_size))
    return state.replace(reset_pool=pool, pool_next=jnp.zeros((), jnp.int32))


def start_episodes(env: Env, policy: Policy, state: RolloutState, key: jax.Array) -> RolloutState:
    """Fresh episodes in every env (new resets from `key`) with initial carries; the pool is kept.

    The reference's batching starts every batch with new episodes (`trainer.run_batch`); call this
    before `rollout(..., min_steps=...)`.
    """
    num_envs = state.ep_step.shape[0]
    return state.replace(
        env_state=_reset_batch(env, jax.random.split(key, num_envs)),
        carry=batched_initial_carry(policy, env.n_agents, num_envs),
        comm_action=jnp.ones_like(state.comm_action),
        ep_step=jnp.zeros_like(state.ep_step),
    )


def episodes_scan_len(min_steps: int, max_steps: int) -> int:
    """Scan length that holds whole episodes until an env has >= min_steps steps: the last episode
    may start at step min_steps - 1 and last max_steps steps."""
    return min_steps + max_steps - 1


def _advance(rs: RolloutState, nxt: EnvState, carry, comm_action, init_carry, active, draw) -> RolloutState:
    """The rollout state after one step: envs in `draw` [B] restart from distinct unused pool
    entries (in env order); inactive envs (`active` [B] False) stand still; None: all active."""
    pool_size = jax.tree.leaves(rs.reset_pool)[0].shape[0]
    idx = (rs.pool_next + jnp.cumsum(draw) - 1) % pool_size
    fresh = jax.tree.map(lambda x: x[idx], rs.reset_pool)
    ep_step = rs.ep_step + 1
    if active is not None:  # idle envs keep their state (skipped otherwise: a copy of every leaf)
        nxt, carry = tree_where(active, nxt, rs.env_state), tree_where(active, carry, rs.carry)
        comm_action, ep_step = jnp.where(active[:, None], comm_action, rs.comm_action), rs.ep_step + active
    return RolloutState(
        env_state=tree_where(draw, fresh, nxt),
        carry=tree_where(draw, init_carry, carry),
        comm_action=jnp.where(draw[:, None], 1, comm_action).astype(jnp.int32),
        ep_step=jnp.where(draw, 0, ep_step),
        reset_pool=rs.reset_pool,
        pool_next=(rs.pool_next + draw.sum()) % pool_size,
    )


def _record(env: Env, es: EnvState, nxt: EnvState, rs: RolloutState, out, action, log_prob, pol_keys, link,
            trunc_value, active, teacher=None) -> dict[str, Any]:  # fmt: skip
    """One step's Trajectory fields; with `active` [B], idle envs' steps are blanked (no reward,
    no agent alive, no episode end) and `step_valid` says which steps are real."""
    done = nxt.done
    on = jnp.ones_like(done) if active is None else active
    return dict(
        obs=es.obs,
        alive=es.alive & on[:, None],
        action=action,
        comm_action=out.comm_action.astype(jnp.int32),
        reward=jnp.where(on[:, None], nxt.reward, 0.0),
        terminated=nxt.terminated & on,
        truncated=nxt.truncated & on,
        value=out.value,
        log_prob=log_prob,
        policy_key=pol_keys,
        ep_step=rs.ep_step,
        density=graph_density(out.graphs, es.alive),
        metrics={name: jnp.where(done & on, v, 0.0) for name, v in nxt.metrics.items()},
        link_mask=link,
        trunc_value=trunc_value,
        next_alive=nxt.alive & on[:, None],
        agent_end=jax.vmap(env.agent_end)(nxt) & on[:, None],
        step_valid=None if active is None else active,
        teacher_action=None if teacher is None else teacher(es),
    )


def _acting(policy, params, spec, num_envs, link_mask_fn, message_noise, bound):
    """The rollout's two policy calls over B envs: `act(env_state, carry, keys[3])` (sample and
    score actions) and `value_at(env_state, carry, k_policy, k_link)` (V only, for bootstraps)."""

    def link_masks(k, env_state):
        if link_mask_fn is None:
            return None
        return jax.vmap(link_mask_fn)(jax.random.split(k, num_envs), env_state)

    def act(es, carry, k):
        link = link_masks(k[2], es)
        pol_keys = jax.random.split(k[0], num_envs)
        out, carry = policy_step(
            policy, params, es.obs, es.alive, carry, pol_keys, link_mask=link, message_noise=message_noise
        )
        action = sample_actions(spec, out.dist, k[1], bound=bound)  # the one sampler eval acts with too
        log_prob = jax.vmap(lambda d, a: heads.log_prob(spec, d, a, bound=bound))(out.dist, action)
        return out, carry, action, log_prob + out.comm_logp, pol_keys, link

    def value_at(es, carry, k_pol, k_link):
        out, _ = policy_step(
            policy, params, es.obs, es.alive, carry, jax.random.split(k_pol, num_envs),
            link_mask=link_masks(k_link, es), message_noise=message_noise,
        )  # fmt: skip
        return out.value

    return act, value_at


def rollout(
    env: Env,
    policy: Policy,
    params: Any,
    state: RolloutState,
    key: jax.Array,
    num_steps: int,
    *,
    link_mask_fn: LinkMaskFn | None = None,
    message_noise: float | jax.Array = 0.0,
    bootstrap_truncation: bool = False,
    bound: heads.Bound = "tanh",
    min_steps: int | None = None,
    teacher: Callable[[EnvState], jax.Array] | None = None,
) -> tuple[RolloutState, Trajectory]:
    """Run `num_steps` steps of every env with the policy; auto-reset finished envs from the pool.

    bootstrap_truncation: also record V of the pre-reset final state where an episode times out
      (`Trajectory.trunc_value`), for learners that bootstrap time-outs. It costs one more policy
      evaluation, done only at steps where some env timed out.
    bound: how continuous actions respect the action bounds (`heads` module docstring).
    min_steps: whole episodes, the reference's batching (`trainer.run_batch`): each env runs
      episodes until it has >= min_steps steps, then idles (`Trajectory.step_valid` False). Start
      from `start_episodes`; num_steps must be >= `episodes_scan_len(min_steps, env.max_steps)`.
    teacher: batched env states [B] -> actions [B, A, ...], recorded as `Trajectory.teacher_action`
      at every state the policy acted in (kickstarting; the policy's own actions drive the envs).

    The action log-prob is `heads.log_prob` of the sampled action, the same function `replay` uses,
    so a replay with unchanged params reproduces it exactly (ratio 1).
    """
    if min_steps is not None and num_steps < episodes_scan_len(min_steps, env.max_steps):
        raise ValueError(
            f"rollout: num_steps {num_steps} can cut episodes; whole episodes until {min_steps} steps "
            f"need {episodes_scan_len(min_steps, env.max_steps)} (max_steps {env.max_steps})"
        )
    num_envs = state.ep_step.shape[0]
    init_carry = batched_initial_carry(policy, env.n_agents, num_envs)
    act, value_at = _acting(policy, params, env.action_spec, num_envs, link_mask_fn, message_noise, bound)

    def trunc_values(nxt, carry, k_boot, out):
        if not bootstrap_truncation:
            return None
        time_out = jnp.logical_and(nxt.truncated, jnp.logical_not(nxt.terminated))
        value = jax.lax.cond(
            jnp.any(time_out), lambda: value_at(nxt, carry, k_boot, k_boot), lambda: jnp.zeros_like(out.value)
        )
        return jnp.where(time_out[:, None], value, 0.0)

    def step(carry_in, k):
        rs, taken, active = carry_in
        ks = jax.random.split(k, 4)
        es = rs.env_state
        out, carry, action, log_prob, pol_keys, link = act(es, rs.carry, ks)
        nxt = jax.vmap(env.step)(es, action)
        trunc_value = trunc_values(nxt, carry, ks[3], out)
        record = _record(
            env, es, nxt, rs, out, action, log_prob, pol_keys, link, trunc_value, active, teacher
        )
        if active is None:
            return (_advance(rs, nxt, carry, out.comm_action, init_carry, None, nxt.done), None, None), record
        taken = taken + active
        still = active & ~(nxt.done & (taken >= min_steps))
        new_rs = _advance(rs, nxt, carry, out.comm_action, init_carry, active, nxt.done & still)
        return (new_rs, taken, still), record

    k_steps, k_last = jax.random.split(key)
    counters = (
        (None, None) if min_steps is None else (jnp.zeros(num_envs, jnp.int32), jnp.ones(num_envs, bool))
    )
    (final, _, _), rec = jax.lax.scan(step, (state, *counters), jax.random.split(k_steps, num_steps))
    last_value = value_at(final.env_state, final.carry, *jax.random.split(k_last))
    return final, Trajectory(**rec, init_carry=state.carry, last_value=last_value)


@struct.dataclass
class Replay:
    """Policy outputs re-computed over a trajectory, [T, B, A] each (differentiable in params)."""

    log_prob: jax.Array
    """action + gate log-probability of the recorded choices."""
    entropy: jax.Array
    """action + gate entropy."""
    value: jax.Array
    teacher_log_prob: jax.Array | None = None
    """log-probability of the trajectory's `teacher_action` under the policy (None without one)."""


def replay(
    policy: Policy,
    spec: ActionSpec,
    params: Any,
    traj: Trajectory,
    *,
    detach_gap: int,
    message_noise: float | jax.Array = 0.0,
    bound: heads.Bound = "tanh",
) -> Replay:
    """Re-run the policy over `traj` from its stored initial carry, as the rollout ran it.

    Same per-step keys (so stochastic graphs are reproduced), recorded gate choices re-scored,
    carry reset where an episode starts, and `stop_gradient` on the carry entering every step whose
    episode-step index is a multiple of `detach_gap` (truncated BPTT counted from the episode
    start, as the reference's `(t+1) % detach_gap == 0` after step t).
    """
    n_agents = traj.obs.shape[2]
    num_envs = traj.obs.shape[1]
    init_carry = batched_initial_carry(policy, n_agents, num_envs)
    score = jax.vmap(lambda d, a: heads.log_prob(spec, d, a, bound=bound))

    def step(carry, xs):
        obs, alive, action, comm_action, keys, ep_step, link, teacher_action = xs
        carry = tree_where(ep_step == 0, init_carry, carry)
        cut = ep_step % detach_gap == 0
        carry = tree_where(cut, jax.tree.map(jax.lax.stop_gradient, carry), carry)
        out, carry = policy_step(
            policy, params, obs, alive, carry, keys, comm_action=comm_action, link_mask=link,
            message_noise=message_noise,
        )  # fmt: skip
        log_prob = score(out.dist, action)
        entropy = jax.vmap(lambda d: heads.entropy(spec, d, bound=bound))(out.dist)
        log_prob, entropy = log_prob + out.comm_logp, entropy + out.comm_entropy
        teacher_lp = None if teacher_action is None else score(out.dist, teacher_action)
        return carry, Replay(log_prob=log_prob, entropy=entropy, value=out.value, teacher_log_prob=teacher_lp)

    xs = (traj.obs, traj.alive, traj.action, traj.comm_action, traj.policy_key, traj.ep_step, traj.link_mask,
          traj.teacher_action)  # fmt: skip
    _, out = jax.lax.scan(step, jax.tree.map(jax.lax.stop_gradient, traj.init_carry), xs)
    return out
