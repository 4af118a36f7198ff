"""Things that act in an env batch: random commands, the tasks' scripted heuristics, and trained
policies. One small interface so evaluation, rendering and benchmarks treat them alike.

    actor = random_actor(env)             # or scripted_actor(env), policy_actor(policy, params, env)
    carry = actor.init(batch)
    action, carry, info = actor.act(carry, states, key)   # states: an EnvState batched over envs

`info` holds per-env extras to record: "graphs" [B, rounds, n_agents, n_agents] for policies.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from magic_mj import robot
from magic_mj.tasks.base import Env, EnvState


@dataclasses.dataclass(frozen=True)
class Actor:
    name: str
    init: Callable[[int], Any]
    act: Callable[[Any, EnvState, jax.Array], tuple[jax.Array, Any, dict]]
    n_rounds: int = 0


def _no_graphs(env: Env, batch: int, rounds: int) -> jax.Array:
    return jnp.zeros((batch, rounds, env.n_agents, env.n_agents))


def random_actor(env: Env) -> Actor:
    """Uniform random actions: wheel speeds in [-12.5, 12.5] rad/s, or uniform primitives."""
    spec = env.action_spec

    def act(carry, states, key):
        batch = states.t.shape[0]
        if spec.kind == "continuous":
            limit = min(spec.high, robot.MAX_WHEEL_SPEED)
            a = jax.random.uniform(key, (batch, env.n_agents, *spec.shape), minval=-limit, maxval=limit)
        else:
            a = jax.random.randint(key, (batch, env.n_agents, *spec.shape), 0, spec.n_actions)
        return a, carry, {}

    return Actor("random", lambda batch: (), act)


def scripted_actor(env: Env) -> Actor:
    """The task's own heuristic (`env.scripted_action(state)`): soccer's ball-pushing attackers,
    pursuit's lane sweep."""
    if not hasattr(env, "scripted_action"):
        raise ValueError(f"{env.name} has no scripted heuristic; use the random actor or a trained policy")

    def act(carry, states, key):
        return jax.vmap(env.scripted_action)(states), carry, {}

    return Actor("scripted", lambda batch: (), act)


def policy_actor(policy, params, env: Env, deterministic: bool = False, link_mask_fn=None, message_noise=0.0) -> Actor:
    """A trained policy: samples (or takes the mode of) its action distribution per agent.

    The recurrent carry is reset where an episode starts (state.t == 0).
    link_mask_fn(key, one env's state) -> [n, n] optional communication-link mask (message dropout),
    as `randomize.link_mask_fn` makes.
    """
    from magic_mj.policies import heads

    spec = env.action_spec
    n = env.n_agents

    def init(batch):
        c = policy.initial_carry(n)
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), c)

    def act(carry, states, key):
        batch = states.t.shape[0]
        fresh = init(batch)
        start = states.t == 0
        carry = jax.tree.map(
            lambda f, c: jnp.where(start.reshape((-1,) + (1,) * (c.ndim - 1)), f, c), fresh, carry
        )
        k_pol, k_act, k_link = jax.random.split(key, 3)
        link = None if link_mask_fn is None else jax.vmap(link_mask_fn)(jax.random.split(k_link, batch), states)

        def one(obs, alive, c, k, lm):
            return policy.apply(
                params, obs, alive, c, k, link_mask=lm, message_noise=message_noise, deterministic=deterministic
            )

        pkeys = jax.random.split(k_pol, batch)
        if link is None:
            out, carry = jax.vmap(lambda o, a, c, k: one(o, a, c, k, None))(states.obs, states.alive, carry, pkeys)
        else:
            out, carry = jax.vmap(one)(states.obs, states.alive, carry, pkeys, link)
        akeys = jax.random.split(k_act, batch)
        if deterministic:
            action = jax.vmap(lambda d: heads.mode(spec, d))(out.dist)
        else:
            action = jax.vmap(lambda d, k: heads.sample(spec, d, k))(out.dist, akeys)
        return action, carry, {"graphs": out.graphs, "comm_action": out.comm_action}

    return Actor(getattr(policy, "name", "policy"), init, act, n_rounds=getattr(policy, "n_rounds", 0))
