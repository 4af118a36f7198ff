"""The environment interface every task implements, and the state it carries.

An env is a pair of pure functions over `EnvState`:

    state = env.reset(key)           # a new episode
    state = env.step(state, action)  # one decision step; no auto-reset (the rollout does that)

Both are pure and jit-able: batched code calls them under `jax.vmap` / `jax.jit` / `lax.scan`
(never the implementation hooks `_reset` / `_step`). What can be checked on the abstract value
(the key's type, the action's shape and dtype) is checked at trace time, with a ValueError that
names the problem; called on concrete arrays, `step` also checks the values (`check_action`:
NaN, out-of-range indices) and runs one cached compiled step. Under jit the values cannot raise:
an invalid action becomes the task's safe action and is counted in the `invalid_actions` metric.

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

from magic_mj import config as config_lib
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
    config: Any = None
    """The task's frozen config dataclass (every task names it `config`; None for the toys)."""
    scene: Any = None
    """The MuJoCo `magic_mj.scene.Scene` of a robot task; None for tasks without physics (grid,
    toys), which cannot be rendered or benchmarked as scenes."""
    decision_every: int = 1
    """Control steps per decision step (robot tasks; frames per decision in a video)."""
    agent_robot: Any = None
    """[n_agents] int32 numpy array of robot tasks: the robot each agent row drives, -1 for a
    padding row; None for tasks without robots (every row is an agent)."""

    # --- what callers may ask of any task (declared here so that nothing probes with hasattr) --
    @property
    def has_scripted_action(self) -> bool:
        """The task has a scripted heuristic (`scripted_action`)."""
        return type(self).scripted_action is not Env.scripted_action

    def scripted_action(self, state: EnvState) -> jax.Array:
        """The task's own heuristic action [n_agents, *action_spec.shape] for one env's state."""
        raise ValueError(f"{self.name} has no scripted heuristic; use the random actor or a trained policy")

    def step_with_trace(self, state: EnvState, action: jax.Array) -> tuple[EnvState, jax.Array | None]:
        """`step`, also returning the per-control-step qpos [decision_every, nq] of a robot task
        (for video); None for tasks without physics."""
        return self.step(state, action), None

    def render_overlays(self, state: EnvState) -> dict[str, jax.Array]:
        """Per-step values a video draws besides the scene (pursuit: the prey and vision radius)."""
        return {}

    @property
    def randomization(self):
        """The task's `magic_mj.randomize.DomainRandomization` (message dropout and noise are
        applied by the acting side from it); all off for tasks without one."""
        from magic_mj.randomize import DomainRandomization

        return getattr(self.config, "randomize", None) or DomainRandomization()

    @property
    def action_size(self) -> int:
        return self.action_spec.size

    @abc.abstractmethod
    def _reset(self, key: jax.Array) -> EnvState: ...

    @abc.abstractmethod
    def _step(self, state: EnvState, action: jax.Array) -> EnvState: ...

    def reset(self, key: jax.Array) -> EnvState:
        """A new episode from a PRNG key (`jax.random.key(seed)`, or a legacy uint32 [2] key)."""
        check_key(key, f"{self.name}: reset")
        return self._compiled("_reset")(key)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One decision step; `action` [n_agents, *action_spec.shape]."""
        self.check_action(action)
        return self._compiled("_step")(state, jnp.asarray(action))

    def _compiled(self, name: str):
        """The jitted pure hook `name`, built once per env (a jit inside a user's jit is inlined)."""
        cache = self.__dict__.setdefault("_jit_cache", {})
        if name not in cache:
            cache[name] = jax.jit(getattr(self, name))
        return cache[name]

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
        dtype = getattr(action, "dtype", None)
        dtype = np.dtype(dtype if dtype is not None else np.asarray(action).dtype)
        if self.action_spec.kind == "continuous":
            real = np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer)
            if not real or dtype == np.bool_:
                raise ValueError(f"{self.name}: continuous actions must be real numbers, got dtype {dtype}")
        elif not np.issubdtype(dtype, np.integer) or dtype == np.bool_:
            raise ValueError(f"{self.name}: discrete actions must be integers, got dtype {dtype}")
        if _is_traced(action):
            return
        arr = np.asarray(action)
        if self.action_spec.kind == "continuous":
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(arr))[:, 0]
                raise ValueError(
                    f"{self.name}: action contains NaN or inf (agents {sorted(set(bad.tolist()))})"
                )
        else:
            n = self.action_spec.n_actions
            if np.any((arr < 0) | (arr >= n)):
                raise ValueError(f"{self.name}: discrete actions must lie in [0, {n}), got {arr.tolist()}")


def _is_traced(x) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(x))


def check_key(key, what: str = "reset") -> None:
    """ValueError unless `key` is a PRNG key: a typed key of shape [] (`jax.random.key`) or a
    legacy uint32 [2] key (`jax.random.PRNGKey`). Works on abstract values (under jit / vmap)."""
    dtype = getattr(key, "dtype", None)
    shape = tuple(getattr(key, "shape", ()))
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key) and shape == ():
        return
    if dtype is not None and dtype == jnp.uint32 and shape == (2,):
        return
    got = (
        f"{type(key).__name__} {repr(key)[:40]}"
        if dtype is None
        else f"an array of dtype {dtype} and shape {shape}"
    )
    raise ValueError(f"{what} needs a PRNG key such as jax.random.key(0), got {got}")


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
    return config_lib.replace(levels[level](), overrides, where=name)
