"""DeepMind `dm_env.Environment` over one magic_mj env (batch 1, the env's cached jitted step),
so Acme agents and dm_control tooling can drive every task:

    from magic_mj.interop.dmenv import environment
    env = environment("soccer-3v2", seed=0)            # + any magic_mj.make override
    ts = env.reset()                                   # TimeStep(FIRST, reward None, discount None)
    while not ts.last():
        ts = env.step(env.action_spec().generate_value())
    env.last_metrics                                   # the episode's success, steps_taken, ...

What it maps:
- the team is one dm_env agent: observations [k, obs_size] float32, rewards [k] float32, actions
  [k] int32 (one discrete head), [k, n_heads] int32 or [k, dim] float32 (wheel speeds, bounded),
  for the task's k real agents in row order (`magic_mj.multiagent`; padding rows get zero actions);
- step types: a rules end (goal, capture, lost ball...) is `termination` (discount 0), the time
  limit is `truncation` (discount 1: a learner bootstraps from the final observation); the step
  after a LAST one starts a new episode, as the dm_env contract says;
- seeding: `seed` starts the key stream `jax.random.key(seed)`; each reset draws the next key.
- bad actions (wrong shape, NaN, out-of-range indices) raise a ValueError naming the problem.
"""

from __future__ import annotations

from typing import Any

import dm_env
import jax
import numpy as np
from dm_env import specs

from magic_mj import multiagent
from magic_mj.tasks.base import Env

__all__ = ["MagicMJDmEnv", "environment"]


def environment(task: str = "soccer-3v2", *, seed: int | None = None, **overrides) -> MagicMJDmEnv:
    """A dm_env Environment of the magic_mj task `task` with `magic_mj.make` config `overrides`."""
    from magic_mj import make

    return MagicMJDmEnv(make(task, **overrides), seed=seed)


class MagicMJDmEnv(dm_env.Environment):
    """dm_env Environment over a built magic_mj `Env` (see the module docstring)."""

    def __init__(self, env: Env, seed: int | None = None):
        if not isinstance(env, Env):
            raise ValueError(
                f"MagicMJDmEnv wraps a magic_mj Env (magic_mj.make(...)), got {type(env).__name__}"
            )
        self.env = env
        self._rows = multiagent.agent_rows(env)
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._key = jax.random.key(int(seed))
        self._state = None
        self._needs_reset = True
        self.last_metrics: dict[str, float] | None = None
        """The metrics of the last episode that ended (None before the first end)."""
        k, spec = len(self._rows), env.action_spec
        if spec.kind == "discrete":
            shape = (k,) if spec.n_heads == 1 else (k, spec.n_heads)
            self._action_spec = specs.BoundedArray(shape, np.int32, 0, spec.n_actions - 1, name="action")
        else:
            self._action_spec = specs.BoundedArray(
                (k, spec.dim), np.float32, spec.low, spec.high, name="action"
            )
        self._obs_spec = specs.Array((k, env.obs_size), np.float32, name="observation")
        self._reward_spec = specs.Array((k,), np.float32, name="reward")
        self._discount_spec = specs.BoundedArray((), np.float32, 0.0, 1.0, name="discount")

    def reset(self) -> dm_env.TimeStep:
        self._key, k = jax.random.split(self._key)
        self._state = self.env.reset(k)
        self._needs_reset = False
        return dm_env.restart(self._observation(np.asarray(jax.device_get(self._state.obs))))

    def step(self, action: Any) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        self._state = self.env.step(self._state, self._full_action(action))
        s = jax.device_get(
            {k: getattr(self._state, k) for k in ("obs", "reward", "terminated", "truncated", "metrics")}
        )
        obs = self._observation(np.asarray(s["obs"]))
        reward = np.asarray(s["reward"], np.float32)[self._rows]
        if bool(s["terminated"]) or bool(s["truncated"]):
            self._needs_reset = True
            self.last_metrics = {k: float(v) for k, v in s["metrics"].items()}
            discount = np.float32(0.0 if bool(s["terminated"]) else 1.0)
            return dm_env.TimeStep(dm_env.StepType.LAST, reward, discount, obs)
        return dm_env.transition(reward, obs, discount=np.float32(1.0))

    def observation_spec(self) -> specs.Array:
        return self._obs_spec

    def action_spec(self) -> specs.BoundedArray:
        return self._action_spec

    def reward_spec(self) -> specs.Array:
        return self._reward_spec

    def discount_spec(self) -> specs.BoundedArray:
        return self._discount_spec

    def _observation(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs[self._rows], np.float32)

    def _full_action(self, action: Any) -> np.ndarray:
        """[k, ...] actions of the real agents -> the env's [n_agents, ...], zeros in padding rows."""
        a = np.asarray(action)
        want = self._action_spec.shape
        if a.shape != want:
            raise ValueError(
                f"{self.env.name}: action has shape {a.shape}, expected {want} (one row per agent)"
            )
        dtype = multiagent.action_dtype(self.env)
        fractional = np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a) & (a == np.round(a)))
        if dtype == np.int32 and fractional:
            raise ValueError(f"{self.env.name}: discrete actions are integers, got {a.tolist()!r}")
        full = np.zeros((self.env.n_agents, *self.env.action_spec.shape), dtype)
        full[self._rows] = a.reshape((len(self._rows), *self.env.action_spec.shape)).astype(dtype)
        return full
