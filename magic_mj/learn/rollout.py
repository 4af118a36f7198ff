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

from magic_mj.policies import heads
from magic_mj.policies.base import Policy, PolicyOutput
from magic_mj.spaces import ActionSpec
from magic_mj.tasks.base import Env, EnvState

LinkMaskFn = Callable[[jax.Array, EnvState], jax.Array]
"""(key, one env's state) -> [A, A] link mask in {0, 1} (rows receivers); vmapped over envs."""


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


def tree_where(mask: jax.Array, on_true: Any, on_false: Any) -> Any:
    """Per-env select between two pytrees whose leaves lead with the axis of `mask` [B]."""

    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim))
        return jnp.where(m, a, b)

    return jax.tree.map(pick, on_true, on_false)


def batched_initial_carry(policy: Policy, n_agents: int, num_envs: int) -> Any:
    """policy.initial_carry broadcast to [num_envs, ...]."""
    carry = policy.initial_carry(n_agents)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs, *x.shape)), carry)


def policy_step(
    policy: Policy,
    params: Any,
    obs: jax.Array,
    alive: jax.Array,
    carry: Any,
    keys: jax.Array,
    *,
    comm_action: jax.Array | None = None,
    link_mask: jax.Array | None = None,
    message_noise: float | jax.Array = 0.0,
    deterministic: bool = False,
) -> tuple[PolicyOutput, Any]:
    """policy.apply vmapped over envs: obs [B, A, O], alive [B, A], keys [B], comm_action [B, A]."""

    def one(o, a, c, k, ca, lm):
        return policy.apply(
            params,
            o,
            a,
            c,
            k,
            comm_action=ca,
            link_mask=lm,
            message_noise=message_noise,
            deterministic=deterministic,
        )

    in_axes = (0, 0, 0, 0, None if comm_action is None else 0, None if link_mask is None else 0)
    return jax.vmap(one, in_axes=in_axes)(obs, alive, carry, keys, comm_action, link_mask)


def graph_density(graphs: jax.Array, alive: jax.Array) -> jax.Array:
    """[..., R] share of possible edges between distinct alive agents present in each round.

    graphs: [..., R, A, A]; alive: [..., A]. Self-loops don't count; envs with fewer than two
    alive agents have no possible edge and get density 0.
    """
    a = alive.astype(graphs.dtype)
    n = a.shape[-1]
    pairs = a[..., :, None] * a[..., None, :] * (1.0 - jnp.eye(n, dtype=graphs.dtype))
    used = (graphs * pairs[..., None, :, :]).sum((-2, -1))
    return used / jnp.maximum(pairs.sum((-2, -1)), 1.0)[..., None]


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
) -> tuple[RolloutState, Trajectory]:
    """Run `num_steps` steps of every env with the policy; auto-reset finished envs from the pool.

    bootstrap_truncation: also record V of the pre-reset final state where an episode times out
      (`Trajectory.trunc_value`), for learners that bootstrap time-outs. It costs one more policy
      evaluation, done only at steps where some env timed out.
    bound: how continuous actions respect the action bounds (`heads` module docstring).

    The action log-prob is `heads.log_prob` of the sampled action, the same function `replay` uses,
    so a replay with unchanged params reproduces it exactly (ratio 1).
    """
    spec = env.action_spec
    num_envs = state.ep_step.shape[0]
    pool_size = jax.tree.leaves(state.reset_pool)[0].shape[0]
    init_carry = batched_initial_carry(policy, env.n_agents, num_envs)

    def link_masks(k, env_state):
        if link_mask_fn is None:
            return None
        return jax.vmap(link_mask_fn)(jax.random.split(k, num_envs), env_state)

    def step(rs: RolloutState, k):
        k_pol, k_act, k_link, k_boot = jax.random.split(k, 4)
        es = rs.env_state
        pol_keys = jax.random.split(k_pol, num_envs)
        link = link_masks(k_link, es)
        out, carry = policy_step(
            policy, params, es.obs, es.alive, rs.carry, pol_keys, link_mask=link, message_noise=message_noise
        )
        act_keys = jax.random.split(k_act, num_envs)
        action = jax.vmap(lambda d, kk: heads.sample(spec, d, kk, bound=bound))(out.dist, act_keys)
        log_prob = jax.vmap(lambda d, a: heads.log_prob(spec, d, a, bound=bound))(out.dist, action)
        log_prob = log_prob + out.comm_logp
        nxt = jax.vmap(env.step)(es, action)
        done = nxt.done

        trunc_value = None
        if bootstrap_truncation:
            time_out = jnp.logical_and(nxt.truncated, jnp.logical_not(nxt.terminated))

            def final_value():
                boot_out, _ = policy_step(
                    policy, params, nxt.obs, nxt.alive, carry, jax.random.split(k_boot, num_envs),
                    link_mask=link_masks(k_boot, nxt), message_noise=message_noise,
                )  # fmt: skip
                return boot_out.value

            trunc_value = jax.lax.cond(jnp.any(time_out), final_value, lambda: jnp.zeros_like(out.value))
            trunc_value = jnp.where(time_out[:, None], trunc_value, 0.0)

        # Finished envs take distinct unused pool entries, in env order.
        idx = (rs.pool_next + jnp.cumsum(done) - 1) % pool_size
        fresh = jax.tree.map(lambda x: x[idx], rs.reset_pool)
        new_rs = RolloutState(
            env_state=tree_where(done, fresh, nxt),
            carry=tree_where(done, init_carry, carry),
            comm_action=jnp.where(done[:, None], 1, out.comm_action).astype(jnp.int32),
            ep_step=jnp.where(done, 0, rs.ep_step + 1),
            reset_pool=rs.reset_pool,
            pool_next=(rs.pool_next + done.sum()) % pool_size,
        )
        record = dict(
            obs=es.obs,
            alive=es.alive,
            action=action,
            comm_action=out.comm_action.astype(jnp.int32),
            reward=nxt.reward,
            terminated=nxt.terminated,
            truncated=nxt.truncated,
            value=out.value,
            log_prob=log_prob,
            policy_key=pol_keys,
            ep_step=rs.ep_step,
            density=graph_density(out.graphs, es.alive),
            metrics={name: jnp.where(done, v, 0.0) for name, v in nxt.metrics.items()},
            link_mask=link,
            trunc_value=trunc_value,
        )
        return new_rs, record

    k_steps, k_last = jax.random.split(key)
    final, rec = jax.lax.scan(step, state, jax.random.split(k_steps, num_steps))
    k_last_pol, k_last_link = jax.random.split(k_last)
    last_out, _ = policy_step(
        policy, params, final.env_state.obs, final.env_state.alive, final.carry,
        jax.random.split(k_last_pol, num_envs), link_mask=link_masks(k_last_link, final.env_state),
        message_noise=message_noise,
    )  # fmt: skip
    traj = Trajectory(**rec, init_carry=state.carry, last_value=last_out.value)
    return final, traj


@struct.dataclass
class Replay:
    """Policy outputs re-computed over a trajectory, [T, B, A] each (differentiable in params)."""

    log_prob: jax.Array
    """action + gate log-probability of the recorded choices."""
    entropy: jax.Array
    """action + gate entropy."""
    value: jax.Array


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

    def step(carry, xs):
        obs, alive, action, comm_action, keys, ep_step, link = xs
        carry = tree_where(ep_step == 0, init_carry, carry)
        cut = ep_step % detach_gap == 0
        carry = tree_where(cut, jax.tree.map(jax.lax.stop_gradient, carry), carry)
        out, carry = policy_step(
            policy, params, obs, alive, carry, keys, comm_action=comm_action, link_mask=link,
            message_noise=message_noise,
        )  # fmt: skip
        log_prob = jax.vmap(lambda d, a: heads.log_prob(spec, d, a, bound=bound))(out.dist, action)
        entropy = jax.vmap(lambda d: heads.entropy(spec, d, bound=bound))(out.dist)
        log_prob, entropy = log_prob + out.comm_logp, entropy + out.comm_entropy
        return carry, Replay(log_prob=log_prob, entropy=entropy, value=out.value)

    xs = (traj.obs, traj.alive, traj.action, traj.comm_action, traj.policy_key, traj.ep_step, traj.link_mask)
    _, out = jax.lax.scan(step, jax.tree.map(jax.lax.stop_gradient, traj.init_carry), xs)
    return out
