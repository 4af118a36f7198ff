"""The acting layer: how anything acts in a batch of envs, and one episode runner.

    actor = policy_actor(policy, params, env)    # or random_actor(env), scripted_actor(env)
    carry = actor.init(batch)
    action, carry, info = actor.act(carry, states, key)   # states: an EnvState batched over envs
    results = run_episodes(env, actor, n_episodes=200)    # evaluation, video, robustness, bench

The building blocks are shared with training (after Brax's `training/acting.py`):
`policy_step` (policy.apply vmapped over envs), `tree_where` (per-env select between pytrees),
`initial_carry` / `reset_carry` (the recurrent carry, put back where an episode starts),
`link_masks` (message dropout) and `graph_density`. Shapes: B = envs in the batch, A = agents,
R = communication rounds. `info` holds per-env extras: "graphs" [B, R, A, A] and "comm_action"
[B, A] for policies.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj import robot
from magic_mj.tasks.base import Env, EnvState

LinkMaskFn = Callable[[jax.Array, EnvState], jax.Array]
"""(key, one env's state) -> [A, A] link mask in {0, 1} (rows receivers); vmapped over envs."""


# --- building blocks ---------------------------------------------------------------------------


def tree_where(mask: jax.Array, on_true: Any, on_false: Any) -> Any:
    """Per-env select between two pytrees whose leaves lead with the axis of `mask` [B]."""

    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim))
        return jnp.where(m, a, b)

    return jax.tree.map(pick, on_true, on_false)


def initial_carry(policy, n_agents: int, batch: int) -> Any:
    """policy.initial_carry(n_agents) broadcast to [batch, ...]."""
    carry = policy.initial_carry(n_agents)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), carry)


def reset_carry(policy, n_agents: int, carry: Any, start: jax.Array) -> Any:
    """`carry` [B, ...] with the policy's initial carry where `start` [B] (an episode begins)."""
    return tree_where(start, initial_carry(policy, n_agents, start.shape[0]), carry)


def policy_step(
    policy,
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
):
    """policy.apply vmapped over envs: obs [B, A, O], alive [B, A], keys [B], comm_action [B, A],
    link_mask [B, A, A] -> (PolicyOutput with a leading B axis, carry)."""

    def one(o, a, c, k, ca, lm):
        return policy.apply(params, o, a, c, k, comm_action=ca, link_mask=lm, message_noise=message_noise,
                            deterministic=deterministic)  # fmt: skip

    in_axes = (0, 0, 0, 0, None if comm_action is None else 0, None if link_mask is None else 0)
    return jax.vmap(one, in_axes=in_axes)(obs, alive, carry, keys, comm_action, link_mask)


def link_masks(link_mask_fn: LinkMaskFn | None, key: jax.Array, states: EnvState) -> jax.Array | None:
    """[B, A, A] link masks of a batch of states (one key per env), or None without a function."""
    if link_mask_fn is None:
        return None
    batch = states.t.shape[0]
    return jax.vmap(link_mask_fn)(jax.random.split(key, batch), states)


def graph_density(graphs: jax.Array, alive: jax.Array) -> jax.Array:
    """[..., R] share of possible directed edges between distinct alive agents present in each
    round. graphs: [..., R, A, A]; alive: [..., A]. Self-loops don't count; with fewer than two
    alive agents there is no possible edge and the density is 0."""
    a = alive.astype(graphs.dtype)
    n = a.shape[-1]
    pairs = a[..., :, None] * a[..., None, :] * (1.0 - jnp.eye(n, dtype=graphs.dtype))
    used = (graphs * pairs[..., None, :, :]).sum((-2, -1))
    return used / jnp.maximum(pairs.sum((-2, -1)), 1.0)[..., None]


# --- actors ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Actor:
    name: str
    init: Callable[[int], Any]
    """batch -> carry."""
    act: Callable[[Any, EnvState, jax.Array], tuple[jax.Array, Any, dict]]
    """(carry, states [B], key) -> (actions [B, A, ...], carry, info)."""
    n_rounds: int = 0


def random_actions(env: Env, key: jax.Array, batch: int) -> jax.Array:
    """[batch, n_agents, ...] uniform random actions: wheel speeds in +-12.5 rad/s (robot tasks,
    continuous), or uniform indices (discrete)."""
    spec = env.action_spec
    if spec.kind == "continuous":
        limit = min(spec.high, robot.MAX_WHEEL_SPEED)
        return jax.random.uniform(key, (batch, env.n_agents, *spec.shape), minval=-limit, maxval=limit)
    return jax.random.randint(key, (batch, env.n_agents, *spec.shape), 0, spec.n_actions)


def random_actor(env: Env) -> Actor:
    """Uniform random actions (`random_actions`)."""

    def act(carry, states, key):
        return random_actions(env, key, states.t.shape[0]), carry, {}

    return Actor("random", lambda batch: (), act)


def scripted_actor(env: Env) -> Actor:
    """The task's own heuristic (`env.scripted_action`): soccer's ball-pushing attackers,
    pursuit's lane sweep. ValueError for tasks without one."""
    if not env.has_scripted_action:
        raise ValueError(f"{env.name} has no scripted heuristic; use the random actor or a trained policy")

    def act(carry, states, key):
        return jax.vmap(env.scripted_action)(states), carry, {}

    return Actor("scripted", lambda batch: (), act)


def sample_actions(
    spec, dists: Any, key: jax.Array, *, bound: str = "tanh", deterministic: bool = False
) -> jax.Array:
    """Actions [B, A, ...] of a batch of action distributions (`dists` leaves [B, A, ...], as
    `policy_step` returns them): per env `heads.sample(spec, d, k, bound=bound)` with the B keys of
    `jax.random.split(key, B)`, or `heads.mode(spec, d, bound=bound)` when `deterministic`.

    The one sampler of the project: training's rollout and every actor (eval, render,
    select-checkpoint, robustness, zeroshot, the Robotarium check) act through it, with the
    recipe's `train.action_bound`, so a policy is evaluated with the action distribution it was
    trained with."""
    from magic_mj.policies import heads

    if deterministic:
        return jax.vmap(lambda d: heads.mode(spec, d, bound=bound))(dists)
    batch = jax.tree.leaves(dists)[0].shape[0]
    return jax.vmap(lambda d, k: heads.sample(spec, d, k, bound=bound))(dists, jax.random.split(key, batch))


def recipe_bound(recipe: Any) -> str:
    """The action bound a recipe (single- or multi-task) trained with: `recipe.train.action_bound`
    ("tanh" when the recipe has no train table, TrainConfig's default)."""
    train = getattr(recipe, "train", None)
    return getattr(train, "action_bound", "tanh") if train is not None else "tanh"


def policy_actor(policy, params, env: Env, deterministic: bool = False, link_mask_fn: LinkMaskFn | None = None,
                 message_noise: float = 0.0, *, bound: str = "tanh") -> Actor:  # fmt: skip
    """A trained policy: samples (or takes the mode of) its action distribution per agent
    (`sample_actions`, with the `bound` of continuous actions the policy was trained with: pass
    the recipe's `train.action_bound`, e.g. through `recipe_bound`); the carry is reset where an
    episode starts (state.t == 0). `link_mask_fn` (message dropout, as `randomize.link_mask_fn`
    makes) and `message_noise` perturb its messages."""
    from magic_mj.policies import heads

    if bound not in heads.BOUNDS:
        raise ValueError(f"unknown action bound {bound!r}; choose one of {heads.BOUNDS}")
    spec = env.action_spec
    n = env.n_agents

    def act(carry, states, key):
        batch = states.t.shape[0]
        carry = reset_carry(policy, n, carry, states.t == 0)
        k_pol, k_act, k_link = jax.random.split(key, 3)
        out, carry = policy_step(policy, params, states.obs, states.alive, carry, jax.random.split(k_pol, batch),
                                 link_mask=link_masks(link_mask_fn, k_link, states), message_noise=message_noise,
                                 deterministic=deterministic)  # fmt: skip
        action = sample_actions(spec, out.dist, k_act, bound=bound, deterministic=deterministic)
        return action, carry, {"graphs": out.graphs, "comm_action": out.comm_action}

    return Actor(getattr(policy, "name", "policy"), lambda batch: initial_carry(policy, n, batch), act,
                 n_rounds=policy.n_rounds)  # fmt: skip


# --- episodes ----------------------------------------------------------------------------------


@dataclasses.dataclass
class EpisodeResults:
    metrics: dict[str, np.ndarray]
    """metric name -> [n_episodes] values at each episode's end."""
    density: np.ndarray
    """[n_episodes, rounds] mean communication-graph density over the episode's steps."""
    graphs: np.ndarray | None = None
    """[n_episodes, T, rounds, n, n] per-step graphs (record=True), zeros after the end."""
    alive: np.ndarray | None = None
    """[n_episodes, T, n] alive masks (record=True)."""
    qpos: np.ndarray | None = None
    """[n_episodes, T_control, nq] per-control-step qpos (record=True, robot tasks)."""
    lengths: np.ndarray | None = None
    """[n_episodes] decision steps of each episode."""
    extras: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Per-step extras when recording, [n_episodes, T, ...]: the metrics "first_arrival",
    "ball_touched", "n_arrived" where the task has them, and the task's `render_overlays`."""


RECORDED_METRICS = ("first_arrival", "ball_touched", "n_arrived")


def _wave_fn(env: Env, actor: Actor, batch: int, record: bool):
    """One jit-able wave: `batch` episodes from reset to their end (env.max_steps decisions; a
    finished env is frozen, so its metrics are those of its last step)."""
    rounds = max(actor.n_rounds, 1)

    def body(c, k):
        states, carry, finished, dens_sum, steps = c
        action, carry, info = actor.act(carry, states, k)
        new, qpos = (
            jax.vmap(env.step_with_trace)(states, action)
            if record
            else (jax.vmap(env.step)(states, action), None)
        )
        graphs = info.get("graphs", jnp.zeros((batch, rounds, env.n_agents, env.n_agents)))
        live = ~finished
        dens_sum = dens_sum + graph_density(graphs, states.alive) * live[:, None]
        new = tree_where(finished, states, new)
        out = {}
        if record:
            out = {"graphs": graphs * live[:, None, None, None], "alive": states.alive & live[:, None]}
            if qpos is not None:
                out["qpos"] = jnp.where(live[:, None, None], qpos, new.physics.qpos[:, None])
            out.update({name: new.metrics[name] for name in RECORDED_METRICS if name in new.metrics})
            out.update(jax.vmap(env.render_overlays)(new))
        return (new, carry, finished | new.done, dens_sum, steps + live), out

    def wave(key):
        k_reset, k_run = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, batch))
        init = (
            states,
            actor.init(batch),
            jnp.zeros(batch, bool),
            jnp.zeros((batch, rounds)),
            jnp.zeros(batch),
        )
        (states, _, _, dens_sum, steps), trace = jax.lax.scan(
            body, init, jax.random.split(k_run, env.max_steps)
        )
        return states.metrics, dens_sum / jnp.maximum(steps, 1)[:, None], steps, trace

    return wave


def run_episodes(env: Env, actor: Actor, n_episodes: int, batch: int | None = None, seed: int = 0,
                 record: bool = False, progress: bool = False) -> EpisodeResults:  # fmt: skip
    """Run `n_episodes` full episodes, `batch` (default 256) at a time, and collect their
    metrics; each episode counts exactly once. record=True also keeps per-step graphs, alive
    masks, robot-task qpos and the task's overlays."""
    return episode_runner(env, lambda _: actor, n_episodes, batch, record, progress)(None, seed)


def episode_runner(env: Env, make_actor: Callable[[Any], Actor], n_episodes: int, batch: int | None = None,
                   record: bool = False, progress: bool = False) -> Callable[[Any, int], EpisodeResults]:  # fmt: skip
    """`run(params, seed)`: `run_episodes` for the actor `make_actor(params)` builds, compiled once
    for every `params` of one structure (checkpoint selection evaluates many parameter sets; an
    actor that closes over its parameters would compile again for each)."""
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int) or batch < 1):
        raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
    batch = min(n_episodes, batch if batch is not None else 256)
    waves = math.ceil(n_episodes / batch)
    wave = jax.jit(lambda params, key: _wave_fn(env, make_actor(params), batch, record)(key))
    ahead: dict[str, Any] = {}

    def run(params: Any, seed: int = 0) -> EpisodeResults:
        keys = jax.random.split(jax.random.key(seed), waves)
        iterator = range(waves)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc=f"episodes {env.name}", unit="wave")
        fn = ahead.get("wave", wave)
        parts = []
        for w in iterator:
            try:
                out = fn(params, keys[w])
            except (TypeError, ValueError):
                if fn is wave:
                    raise
                fn = wave  # the executable compiled ahead takes parameters of exactly its structure
                out = fn(params, keys[w])
            parts.append(jax.device_get(out))
        return _collect(parts, n_episodes, record)

    def compile_ahead(params_like: Any) -> None:
        """Compile the episode wave now for parameters shaped like `params_like` (arrays or
        `jax.ShapeDtypeStruct`s); later runs with parameters of that structure skip the compile."""
        ahead["wave"] = wave.lower(params_like, jax.random.key(0)).compile()

    run.compile_ahead = compile_ahead
    return run


def _collect(parts: list, n_episodes: int, record: bool) -> EpisodeResults:
    """The waves' outputs as one EpisodeResults of the first `n_episodes` episodes."""

    def cat(arrays):
        return np.concatenate(arrays)[:n_episodes]

    res = EpisodeResults(metrics={k: cat([p[0][k] for p in parts]) for k in parts[0][0]},
                         density=cat([p[1] for p in parts]), lengths=cat([p[2] for p in parts]))  # fmt: skip
    if record:
        trace = {name: cat([np.swapaxes(p[3][name], 0, 1) for p in parts]) for name in parts[0][3]}
        res.graphs, res.alive = trace.pop("graphs"), trace.pop("alive")
        if "qpos" in trace:
            q = trace.pop("qpos")  # [E, T, decision_every, nq]
            res.qpos = q.reshape(q.shape[0], -1, q.shape[-1])
        res.extras = trace
    return res
