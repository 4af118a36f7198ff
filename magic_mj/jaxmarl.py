"""A JaxMARL `MultiAgentEnv` over any magic_mj task, so JaxMARL's wrappers and baselines run on it.

    from magic_mj.jaxmarl import MagicMJEnv
    env = MagicMJEnv("soccer-3v2", kind="discrete")      # task name and magic_mj.make overrides
    obs, state = env.reset(key)                          # obs: {"agent_0": [obs_size], ...}
    obs, state, rewards, dones, infos = env.step(key, state, actions)

Needs the optional group `pip install -e ".[jaxmarl]"` (JaxMARL 0.2.0).

What it maps (built on the env's pure `reset` / `step`, so everything jits and vmaps):
- agents: the task's real agent rows, `agent_0 ... agent_{k-1}` (`magic_mj.multiagent`);
  padding rows get zero actions and are not shown. `agent_classes` groups them by role
  (`{"attackers": [...]}` for soccer, `{"predators": [...]}` for pursuit and grid-pp).
- spaces from `jaxmarl.environments.spaces`: observations `Box(-inf, inf, (obs_size,))`; actions
  `Discrete(n)` (one head), `MultiDiscrete([n] * heads)` or `Box(low, high, (dim,))`.
- actions: one per agent, of the space's shape or with an extra trailing axis of 1 (JaxMARL's
  IPPO passes discrete actions as `[1]`); cast to int32 / float32. A discrete action that is not
  an integer in [0, n) (NaN, 1.7, 99: under jit it cannot raise) is replaced by the task's safe
  action and flagged in `infos["invalid_actions"]` ([k] float32, 1 for that agent at that step).
- importing the module selects a headless OpenGL backend (MUJOCO_GL=egl) on a Linux machine
  without a display when MUJOCO_GL is unset, as the `magic-mj` command does.
- rewards `{agent: []}`; dones `{agent: [], "__all__": []}`, an episode's end whether the rules
  ended it or the time limit did. JaxMARL has no terminated/truncated split, so `infos` carries
  both, per agent: `infos["terminated"]`, `infos["truncated"]` ([k] bool).
- `infos["episode/<metric>"]` ([k] float32): the env's metric (success, steps_taken, return, ...)
  of the episode that ended at this step, 0 on every other step. Every info leaf is [k] per env, as
  JaxMARL's baselines reshape infos to `[num_agents * num_envs]`.
- auto-reset as every JaxMARL env does: the inherited `MultiAgentEnv.step` computes a reset each
  step and selects it where `dones["__all__"]` (pass `reset_state=` to reuse a precomputed reset;
  a robot task's reset costs about one decision step of MJX work).
- the task's randomness comes from its own key in the state (`EnvState.key`), seeded by `reset`'s
  key; `step`'s key seeds only the auto-reset.
"""

from __future__ import annotations

import io
import sys
from functools import partial

from magic_mj.render import ensure_headless_gl

# MuJoCo picks its OpenGL backend once, when it is first imported (JaxMARL's own environments
# import it): choose a headless one now on a machine without a display, as `magic-mj` does.
ensure_headless_gl()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import struct  # noqa: E402

from magic_mj import multiagent  # noqa: E402
from magic_mj.tasks.base import Env, EnvState  # noqa: E402


def _import_jaxmarl_quietly():
    """Import JaxMARL without the two lines its `environments/__init__.py` prints about optional
    submodules. Its mabrax module resets `sys.stdout` to `sys.__stdout__` while importing, so both
    are swapped (and restored)."""
    out, orig = sys.stdout, sys.__stdout__
    sys.stdout = sys.__stdout__ = io.StringIO()
    try:
        from jaxmarl.environments import spaces
        from jaxmarl.environments.multi_agent_env import MultiAgentEnv, State
    finally:
        sys.stdout, sys.__stdout__ = out, orig
    return spaces, MultiAgentEnv, State


spaces, MultiAgentEnv, State = _import_jaxmarl_quietly()

__all__ = ["MagicMJEnv", "MagicMJState"]


@struct.dataclass
class MagicMJState(State):
    """JaxMARL's `State` (done, step) around the magic_mj `EnvState`."""

    env_state: EnvState


class MagicMJEnv(MultiAgentEnv):
    """A magic_mj task as a JaxMARL `MultiAgentEnv`; see the module docstring.

    Args:
      task: a magic_mj task name (`soccer-3v2`, `pursuit-5`, `grid-pp-easy`, ...), or an `Env`.
      **overrides: `magic_mj.make` config overrides (only with a task name).
    """

    def __init__(self, task: str | Env = "soccer-3v2", **overrides):
        if isinstance(task, Env):
            if overrides:
                raise ValueError(f"overrides {sorted(overrides)} apply to a task name, not to a built Env")
            env = task
        else:
            from magic_mj import make

            env = make(task, **overrides)
        self.env = env
        self._rows = jnp.asarray(multiagent.agent_rows(env))
        super().__init__(num_agents=len(multiagent.agent_rows(env)))
        self.agents = multiagent.agent_names(env)
        self.observation_spaces = {a: spaces.Box(-jnp.inf, jnp.inf, (env.obs_size,)) for a in self.agents}
        self.action_spaces = {a: _action_space(env) for a in self.agents}

    @property
    def name(self) -> str:
        return self.env.name

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        return {multiagent.role(self.env): list(self.agents)}

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: jax.Array) -> tuple[dict[str, jax.Array], MagicMJState]:
        env_state = self.env.reset(key)
        state = MagicMJState(done=jnp.zeros((), bool), step=jnp.zeros((), jnp.int32), env_state=env_state)
        return self.get_obs(state), state

    def step_env(self, key: jax.Array, state: MagicMJState, actions: dict[str, jax.Array]):
        stacked, invalid = self._stack_actions(actions, with_invalid=True)
        es = self.env.step(state.env_state, stacked)
        done = es.done
        k = self.num_agents
        rewards = {a: es.reward[self._rows[i]] for i, a in enumerate(self.agents)}
        dones = {a: done for a in self.agents}
        dones["__all__"] = done
        infos = {
            "terminated": jnp.full((k,), es.terminated),
            "truncated": jnp.full((k,), es.truncated),
            "invalid_actions": invalid.astype(jnp.float32),
            **{
                f"episode/{m}": jnp.full((k,), jnp.where(done, v, 0.0), jnp.float32)
                for m, v in es.metrics.items()
            },
        }
        new = MagicMJState(done=done, step=es.t, env_state=es)
        return self.get_obs(new), new, rewards, dones, infos

    def get_obs(self, state: MagicMJState) -> dict[str, jax.Array]:
        obs = state.env_state.obs
        return {a: obs[self._rows[i]] for i, a in enumerate(self.agents)}

    def get_avail_actions(self, state: MagicMJState) -> dict[str, jax.Array]:
        """Every action is always available: `[n_actions]` (or `[heads, n_actions]`, `[dim]`) of True."""
        spec = self.env.action_spec
        shape = (*spec.shape, spec.n_actions) if spec.kind == "discrete" else spec.shape
        return {a: jnp.ones(shape, bool) for a in self.agents}

    def _stack_actions(self, actions: dict[str, jax.Array], with_invalid: bool = False):
        """{agent: action} -> [n_agents, *action_shape] with zeros in the padding rows (and, with
        `with_invalid`, [k] bool: the agents whose discrete action was not an integer in [0, n):
        NaN, a fraction such as 1.7, 99; such an action is replaced by the task's safe one)."""
        missing = [a for a in self.agents if a not in actions]
        extra = sorted(set(actions) - set(self.agents))
        if missing or extra:
            raise ValueError(
                f"{self.name}: actions need exactly the agents {self.agents}; missing {missing}, unknown {extra}"
            )
        spec = self.env.action_spec
        dtype = multiagent.action_dtype(self.env)
        rows = []
        for a in self.agents:
            x = jnp.asarray(actions[a])
            if x.size != int(np.prod(spec.shape, dtype=int)):
                raise ValueError(
                    f"{self.name}: action of {a} has shape {x.shape}, expected {spec.shape} (or with a trailing 1); "
                    "batch over environments with jax.vmap"
                )
            rows.append(x.reshape(spec.shape))
        full = jnp.zeros((self.env.n_agents, *spec.shape), dtype)
        if spec.kind == "discrete":
            x = jnp.stack(rows).astype(jnp.float32)
            ok = jnp.isfinite(x) & (x == jnp.round(x)) & (x >= 0) & (x < spec.n_actions)
            invalid = ~ok.reshape(len(rows), -1).all(-1)
            act = jnp.where(ok, jnp.where(ok, x, 0).astype(dtype), _safe_action(self.env))
        else:
            act = jnp.stack(rows).astype(dtype)
            invalid = ~jnp.isfinite(act).reshape(len(rows), -1).all(-1)  # the task counts them too
        full = full.at[self._rows].set(act)
        return (full, invalid) if with_invalid else full


def _safe_action(env: Env) -> int:
    """The discrete action an invalid one is replaced by: robot tasks take -1 (out of range: they
    command their safe action and count it in their `invalid_actions` metric); the grid worlds
    stay (predator-prey) or brake (traffic junction)."""
    from magic_mj.tasks import grid_pp, grid_tj

    if isinstance(env, grid_pp.GridPredatorPrey):
        return grid_pp.STAY
    if isinstance(env, grid_tj.GridTrafficJunction):
        return grid_tj.BRAKE
    return -1


def _action_space(env: Env):
    spec = env.action_spec
    if spec.kind == "continuous":
        return spaces.Box(spec.low, spec.high, spec.shape)
    if spec.n_heads == 1:
        return spaces.Discrete(spec.n_actions)
    return spaces.MultiDiscrete([spec.n_actions] * spec.n_heads)
