"""The environment interface every task implements, and the state it carries.

An env is a pair of pure functions over `EnvState`:

    state = env.reset(key)           # a new episode
    state = env.step(state, action)  # one decision step; no auto-reset (the rollout does that)

Agents are an array axis: `obs` is [n_agents, obs_size], `action` is [n_agents, *action_spec.shape],
`reward` is [n_agents]. `n_agents` is the padded team size; `alive` says which rows are real
agents (padding and dead agents are False and their rows are zeros). An episode ends when
`terminated` (the task's rules ended it: success or failure) or `truncated` (the time limit) is
true; the two are never merged. Batch over environments with `jax.vmap`.

`metrics` holds scalars whose values at the step where the episode ends are that episode's
metrics (success, steps taken, return, feasibility counts, ...). Their keys are fixed at reset.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from magic_mj.spaces import ActionSpec


@struct.dataclass
class EnvState:
    physics: Any
    """The world: a `magic_mj.physics.PhysicsState` for robot tasks, grid positions for grid tasks."""
    task: Any
    """Task-specific rule state (a pytree)."""
    obs: jax.Array
    """[n_agents, obs_size] float32."""
    alive: jax.Array
    """[n_agents] bool: the agent exists now and acts."""
    reward: jax.Array
    """[n_agents] float32, reward of the last step."""
    terminated: jax.Array
    """[] bool: the rules ended the episode (goal, possession lost, all predators arrived...)."""
    truncated: jax.Array
    """[] bool: the time limit ended the episode."""
    t: jax.Array
    """[] int32, decision steps taken in this episode."""
    key: jax.Array
    """PRNG key for the task's own randomness."""
    metrics: dict[str, jax.Array]
    """Scalars; read them where the episode ends."""

    @property
    def done(self) -> jax.Array:
        return jnp.logical_or(self.terminated, self.truncated)


class Env(abc.ABC):
    """Base class of all tasks.

    Subclasses set the attributes below in `__init__` and implement the pure `_reset` and
    `_step`. The public `reset` / `step` validate their inputs and, when called on concrete
    arrays (outside any jit), run a cached jitted version, so eager calls are both checked and
    fast; under a user's `jit`/`vmap` they trace the pure functions directly.
    """

    name: str
    n_agents: int
    """Rows of obs/actions: the padded number of learning agents."""
    obs_size: int
    action_spec: ActionSpec
    max_steps: int
    """Decision steps before truncation."""
    metric_names: tuple[str, ...]

    @property
    def action_size(self) -> int:
        return self.action_spec.size

    @abc.abstractmethod
    def _reset(self, key: jax.Array) -> EnvState: ...

    @abc.abstractmethod
    def _step(self, state: EnvState, action: jax.Array) -> EnvState: ...

    def reset(self, key: jax.Array) -> EnvState:
        if _is_traced(key):
            return self._reset(key)
        if not hasattr(self, "_reset_jit"):
            self._reset_jit = jax.jit(self._reset)
        return self._reset_jit(key)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        self.check_action(action)
        if _is_traced(action) or _is_traced(state.t):
            return self._step(state, action)
        if not hasattr(self, "_step_jit"):
            self._step_jit = jax.jit(self._step)
        return self._step_jit(state, jnp.asarray(action))

    def agent_end(self, state: EnvState) -> jax.Array:
        """[n_agents] bool: agents whose own episode ended with the step that produced `state` while
        the env goes on (Traffic Junction's `info['is_completed']`); learners stop their returns
        there. Default: none."""
        return jnp.zeros(state.alive.shape, bool)

    def check_action(self, action) -> None:
        """Raise a ValueError naming the problem if `action` can't be an action of this env.

        Shapes are checked on the abstract value, so this also works under jit (at trace time);
        values (NaN, out-of-range indices) are checked on concrete arrays only.
        """
        expected = (self.n_agents, *self.action_spec.shape)
        shape = tuple(getattr(action, "shape", ()))
        if shape != expected:
            raise ValueError(
                f"{self.name}: action has shape {shape}, expected {expected} "
                f"(n_agents={self.n_agents}, one action of shape {self.action_spec.shape} per agent); "
                "batch over environments with jax.vmap"
            )
        if _is_traced(action):
            return
        arr = np.asarray(action)
        if self.action_spec.kind == "continuous":
            if not np.issubdtype(arr.dtype, np.number):
                raise ValueError(f"{self.name}: continuous actions must be numbers, got dtype {arr.dtype}")
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(arr))[:, 0]
                raise ValueError(f"{self.name}: action contains NaN or inf (agents {sorted(set(bad.tolist()))})")
        else:
            if not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"{self.name}: discrete actions must be integers, got dtype {arr.dtype}")
            n = self.action_spec.n_actions
            if np.any((arr < 0) | (arr >= n)):
                raise ValueError(f"{self.name}: discrete actions must lie in [0, {n}), got {arr.tolist()}")


def _is_traced(x) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(x))


def level_config(name: str, prefix: str, levels: dict, config_cls: type, overrides: dict):
    """The config of the level `name` (`prefix` + a key of `levels`, each a config factory) with
    `overrides` applied; a ValueError names an unknown level or unknown config fields."""
    level = name[len(prefix) :] if name.startswith(prefix) else None
    if level not in levels:
        raise ValueError(f"unknown env {name!r}; choose one of {[prefix + lv for lv in levels]}")
    fields = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"{name}: unknown config fields {unknown}; valid: {sorted(fields)}")
    return dataclasses.replace(levels[level](), **overrides)
