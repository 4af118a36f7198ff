"""Env wrappers for one policy across team sizes: meta-episodes (Meta-MAGIC) and padded agent rows.

MetaEnv (thesis section 4.3.2, eq. 4.7-4.8; RL^2-style black-box adaptation): one episode of the
wrapper is a *meta-episode* of consecutive episodes of the wrapped task. Inner episodes reset
inside the wrapper, which reports an end (`terminated`) only when the meta-episode ends, so a
rollout keeps the policy's recurrent carry across inner-episode boundaries and resets it only
between meta-episodes, and the learners' returns run over the whole meta-episode (eq. 4.4), or,
with returns="episode", stop at each inner episode's end as in the reference code.

    meta-state of agent i at step t = Concat(o_i^t, a_i^{t-1}, r_i^{t-1}, d^{t-1})      (eq. 4.8)

a^{t-1} is one-hot per head for discrete actions ([n_heads * n_actions]) and action / max(|low|,
|high|) for continuous ones ([dim]); r^{t-1} is the agent's reward of the previous step; d^{t-1} is
1 when that step ended an inner episode (so the first step of inner episode k > 1 sees the last
action and reward of episode k - 1, and d = 1). All three are zeros at a meta-episode's start and
on rows that are not alive. `meta_state=False` chains the episodes without adding the inputs (the
zero-shot test of MT policies uses it).

A meta-episode ends at the end of inner episode `episodes` (k-shot), or at the first inner-episode
end at or after `steps` steps (the reference's 1,000-step meta-episode batches: complete episodes
until the batch holds >= 1,000 steps). Its end is `terminated` (the meta-task's own rule; nothing
follows it), never `truncated`. Metrics at the meta-episode's end: each inner metric averaged over
the meta-episode's inner episodes, and `inner_episodes`.

Inner resets: under `vmap` the reset of the wrapped task is computed at every step and selected
where an inner episode ends; a grid reset costs a fraction of a step, an MJX reset about one step.

Differences from the reference (`chrisyrniu/Meta-MAGIC`, `trainer.py`): it zeroes the previous
action and reward at every inner episode start and has no done flag (the thesis's eq. 4.8 has it),
and its returns stop at each inner episode's end (`episode_mask`) while eq. 4.4 sums over the
meta-episode; `returns` chooses ("meta_episode", eq. 4.4, or "episode", the code). Measured on
10x10 predator-prey with 4/5/6 agents (train/meta-magic-pp10-456.toml, seed 0, this CPU): with
meta-episode returns (gamma 1 over ~25 inner episodes, returns ~25 times an episode's) the policy
collapsed in its first update (entropy 1.59 -> 0.002 nats, every episode a time-out through round
11); the recipe uses "episode".

PaddedEnv: the wrapped task's agent rows padded to `n_agents` rows (obs zeros, alive False, reward
0; the padding rows' actions are dropped), so tasks of different team sizes share array shapes
(the all-tasks-in-one-batch multi-task mode).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from magic_mj.spaces import ActionSpec
from magic_mj.tasks.base import Env, EnvState

META_RETURNS = ("meta_episode", "episode")


@dataclasses.dataclass(frozen=True)
class MetaConfig:
    """How long a meta-episode is: `episodes` inner episodes, or the first inner-episode end at or
    after `steps` steps (exactly one of them > 0)."""

    episodes: int = 0
    steps: int = 0
    meta_state: bool = True
    """Append the previous action, reward and done flag to the observation (eq. 4.8)."""
    returns: str = "meta_episode"
    """"meta_episode": the learners' returns run over the whole meta-episode (the thesis's eq. 4.4);
    "episode": they stop at each inner episode's end, as the reference code's `episode_mask` does
    (`agent_end` is True for every agent at an inner episode's end; the hidden state still runs
    on). Only REINFORCE's individual return chain is cut, so "episode" needs the REINFORCE learner
    with mean_ratio 0 (the multi-task recipe checks both)."""

    def __post_init__(self):
        if self.returns not in META_RETURNS:
            raise ValueError(f"MetaConfig: returns must be one of {META_RETURNS}, got {self.returns!r}")
        if self.episodes < 0 or self.steps < 0 or (self.episodes > 0) == (self.steps > 0):
            raise ValueError(
                f"MetaConfig: give exactly one of episodes > 0 or steps > 0, got episodes={self.episodes} "
                f"steps={self.steps}"
            )


def action_features_size(spec: ActionSpec) -> int:
    """Entries of a^{t-1} in the meta-state."""
    return spec.n_heads * spec.n_actions if spec.kind == "discrete" else spec.dim


def action_features(spec: ActionSpec, action: jax.Array) -> jax.Array:
    """[n, action_features_size]: one-hot per head (discrete) or action / max(|low|, |high|)."""
    n = action.shape[0]
    if spec.kind == "discrete":
        return jax.nn.one_hot(action.reshape(n, spec.n_heads), spec.n_actions, dtype=jnp.float32).reshape(
            n, -1
        )
    return action.astype(jnp.float32).reshape(n, spec.dim) / max(abs(spec.low), abs(spec.high))


@struct.dataclass
class MetaTask:
    inner: EnvState
    """The wrapped task's state; its physics lives in the wrapper's `physics` (stored once)."""
    episodes: jax.Array
    """[] int32 inner episodes finished in this meta-episode."""
    sums: dict[str, jax.Array]
    """Inner metrics summed over the finished inner episodes."""
    inner_end: jax.Array
    """[] bool, the last step ended an inner episode (the meta-state's d)."""


def _select(pred: jax.Array, a: Any, b: Any) -> Any:
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


class MetaEnv(Env):
    """Meta-episodes of `env` (see the module docstring). obs [n_agents, env.obs_size + extra]
    with extra = action_features_size + 2 (0 with meta_state=False); actions as `env`'s."""

    def __init__(self, env: Env, config: MetaConfig):
        if not isinstance(config, MetaConfig):
            raise ValueError(f"MetaEnv needs a MetaConfig, got {type(config).__name__}")
        self.env, self.config = env, config
        self.name = f"meta-{env.name}"
        self.inner_name = env.name
        self.n_agents = env.n_agents
        self.action_spec = env.action_spec
        self.extra = action_features_size(env.action_spec) + 2 if config.meta_state else 0
        self.obs_size = env.obs_size + self.extra
        if config.episodes:
            self.max_steps = config.episodes * env.max_steps
        else:
            self.max_steps = config.steps + env.max_steps - 1
        self.metric_names = (*env.metric_names, "inner_episodes")

    def inner_state(self, state: EnvState) -> EnvState:
        """The wrapped task's current state."""
        return state.task.inner.replace(physics=state.physics)

    @property
    def randomization(self):
        return self.env.randomization

    def agent_end(self, state: EnvState) -> jax.Array:
        own = self.env.agent_end(self.inner_state(state))
        if self.config.returns == "episode":
            return jnp.logical_or(own, state.task.inner_end)
        return own

    def _meta_obs(self, inner: EnvState, action=None, reward=None, done=None) -> jax.Array:
        """inner.obs with [a^{t-1}, r^{t-1}, d^{t-1}] appended (zeros when action is None)."""
        if not self.config.meta_state:
            return inner.obs
        if action is None:
            extra = jnp.zeros((self.n_agents, self.extra), jnp.float32)
        else:
            flags = jnp.broadcast_to(done.astype(jnp.float32), reward.shape)
            extra = jnp.concatenate(
                [action_features(self.action_spec, action), reward[:, None], flags[:, None]], -1
            )
        return jnp.concatenate([inner.obs, extra * inner.alive.astype(jnp.float32)[:, None]], -1)

    def _wrap(self, inner: EnvState, obs, reward, terminated, t, key, episodes, sums, inner_end) -> EnvState:
        metrics = {m: s / jnp.maximum(episodes, 1).astype(jnp.float32) for m, s in sums.items()}
        return EnvState(
            physics=inner.physics,
            task=MetaTask(inner=inner.replace(physics=()), episodes=episodes, sums=sums, inner_end=inner_end),
            obs=obs,
            alive=inner.alive,
            reward=reward,
            terminated=terminated,
            truncated=jnp.array(False),
            t=t,
            key=key,
            metrics={**metrics, "inner_episodes": episodes.astype(jnp.float32)},
        )

    def _reset(self, key: jax.Array) -> EnvState:
        key, k_inner = jax.random.split(key)
        inner = self.env.reset(k_inner)
        obs = self._meta_obs(inner)
        sums = {m: jnp.zeros((), jnp.float32) for m in self.env.metric_names}
        return self._wrap(inner, obs, jnp.zeros(self.n_agents), jnp.array(False), jnp.array(0, jnp.int32), key,
                          jnp.array(0, jnp.int32), sums, jnp.array(False))  # fmt: skip

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        cfg = self.config
        nxt = self.env.step(self.inner_state(state), action)
        ended = nxt.done
        episodes = state.task.episodes + ended.astype(jnp.int32)
        t = state.t + 1
        reached = episodes >= cfg.episodes if cfg.episodes else t >= cfg.steps
        meta_end = jnp.logical_and(ended, reached)
        sums = {m: s + jnp.where(ended, nxt.metrics[m], 0.0) for m, s in state.task.sums.items()}
        key, k_reset = jax.random.split(state.key)
        # The final inner state is kept at the meta-episode's end: the rollout resets the wrapper.
        inner = _select(jnp.logical_and(ended, ~meta_end), self.env.reset(k_reset), nxt)
        obs = self._meta_obs(inner, action, nxt.reward, ended)
        return self._wrap(inner, obs, nxt.reward, meta_end, t, key, episodes, sums, ended)


class PaddedEnv(Env):
    """`env` with its agent rows padded to `n_agents` (see the module docstring).

    obs [n_agents, env.obs_size], alive [n_agents] (False on rows >= env.n_agents), reward
    [n_agents]; an action [n_agents, ...] whose rows >= env.n_agents are ignored."""

    def __init__(self, env: Env, n_agents: int):
        if n_agents < env.n_agents:
            raise ValueError(
                f"PaddedEnv: cannot pad {env.name}'s {env.n_agents} agent rows to fewer ({n_agents})"
            )
        self.env, self.config = env, env.config
        self.name = env.name
        self.inner_name = env.name
        self.n_agents = n_agents
        self.n_real = env.n_agents
        self.obs_size = env.obs_size
        self.action_spec = env.action_spec
        self.max_steps = env.max_steps
        self.metric_names = env.metric_names

    def _pad(self, x: jax.Array) -> jax.Array:
        return jnp.pad(x, [(0, self.n_agents - self.n_real)] + [(0, 0)] * (x.ndim - 1))

    def _padded(self, inner: EnvState) -> EnvState:
        return inner.replace(
            obs=self._pad(inner.obs), alive=self._pad(inner.alive), reward=self._pad(inner.reward)
        )

    def inner_state(self, state: EnvState) -> EnvState:
        """The wrapped task's state (its own rows)."""
        n = self.n_real
        return state.replace(obs=state.obs[:n], alive=state.alive[:n], reward=state.reward[:n])

    @property
    def randomization(self):
        return self.env.randomization

    def agent_end(self, state: EnvState) -> jax.Array:
        return self._pad(self.env.agent_end(self.inner_state(state)))

    def _reset(self, key: jax.Array) -> EnvState:
        return self._padded(self.env.reset(key))

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        return self._padded(self.env.step(self.inner_state(state), action[: self.n_real]))
