"""Physics-free toy tasks with the `Env` API, for testing learners without compiling MJX.

Both are consensus games where communication is needed to reach the optimum: every agent sees
only its own private value, but the correct action depends on the values of the whole team.

toy-comm (discrete, `ToyComm`): each alive agent holds a private bit and must announce the team's
  majority bit (ties go to 1). Without communication the best an agent can do is repeat its own
  bit, which is right only when it is in the majority; the whole team is right at once only when
  all bits agree (probability 2 / 2**n for n agents). With communication the team is right at the
  first step.
toy-continuous (`ToyContinuous`): each alive agent holds x_i ~ U[-1, 1] and must output the team
  mean of x. Alone, the best guess is x_i / n.

Rules shared by both:
  reward_i = -(error_i) / max_steps for every alive agent (0 for dead/padding rows), where error is
    1 for a wrong bit (discrete) or |a_i - mean x| (continuous);
  terminated (success) as soon as every alive agent is right (continuous: error < tol);
  truncated at `max_steps`;
  known optimum: success 1, steps_taken 1, return 0.

Observation of agent i (zeros for rows that are not alive):
  toy-comm        [bit == 0, bit == 1, t / max_steps]          obs_size 3
  toy-continuous  [x_i, t / max_steps]                          obs_size 2

`min_agents < n_agents` draws the team size uniformly in [min_agents, n_agents] at every reset;
the remaining rows are padding (alive False), which exercises the learners' alive masks.

Metrics (read them where the episode ends): success (1 if all agents were right at the end),
steps_taken (episode length), return (team mean of the alive agents' summed rewards).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from magic_mj import config as config_lib
from magic_mj import spaces
from magic_mj.tasks.base import Env, EnvState

_METRICS = ("success", "steps_taken", "return")


class _ToyConsensus(Env):
    """Shared bookkeeping: team sampling, reward, termination, metrics. Subclasses define the game."""

    metric_names = _METRICS

    def __init__(self, name: str, n_agents: int, min_agents: int | None, max_steps: int):
        min_agents = n_agents if min_agents is None else min_agents
        if not 1 <= min_agents <= n_agents:
            raise ValueError(f"{name}: need 1 <= min_agents <= n_agents, got {min_agents} and {n_agents}")
        if max_steps < 1:
            raise ValueError(f"{name}: max_steps must be >= 1, got {max_steps}")
        self.name = name
        self.n_agents = n_agents
        self.min_agents = min_agents
        self.max_steps = max_steps

    # The game: private values, their observation, and each agent's error for an action.
    def _draw_private(self, key: jax.Array) -> jax.Array:
        raise NotImplementedError

    def _private_obs(self, private: jax.Array) -> jax.Array:
        raise NotImplementedError

    def _errors(self, private: jax.Array, alive: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """([n_agents] error >= 0, [n_agents] bool right) for one step's action."""
        raise NotImplementedError

    def _obs(self, private: jax.Array, alive: jax.Array, t: jax.Array) -> jax.Array:
        time = jnp.full((self.n_agents, 1), t / self.max_steps, jnp.float32)
        obs = jnp.concatenate([self._private_obs(private), time], axis=-1)
        return obs * alive[:, None]

    def _reset(self, key: jax.Array) -> EnvState:
        key, k_team, k_private = jax.random.split(key, 3)
        n_alive = jax.random.randint(k_team, (), self.min_agents, self.n_agents + 1)
        alive = jnp.arange(self.n_agents) < n_alive
        private = self._draw_private(k_private)
        t = jnp.zeros((), jnp.int32)
        zero = jnp.zeros((), jnp.float32)
        return EnvState(
            physics=private,
            task={"cum_reward": jnp.zeros(self.n_agents, jnp.float32)},
            obs=self._obs(private, alive, t),
            alive=alive,
            reward=jnp.zeros(self.n_agents, jnp.float32),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            t=t,
            key=key,
            metrics={name: zero for name in _METRICS},
        )

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        private, alive = state.physics, state.alive
        error, right = self._errors(private, alive, action)
        reward = jnp.where(alive, -error / self.max_steps, 0.0).astype(jnp.float32)
        success = jnp.all(right | ~alive)
        t = state.t + 1
        cum = state.task["cum_reward"] + reward
        n_alive = jnp.maximum(alive.sum(), 1)
        metrics = {
            "success": success.astype(jnp.float32),
            "steps_taken": t.astype(jnp.float32),
            "return": (cum * alive).sum() / n_alive,
        }
        return state.replace(
            task={"cum_reward": cum},
            obs=self._obs(private, alive, t),
            reward=reward,
            terminated=success,
            # A success on the last step is a termination, not a time-out.
            truncated=jnp.logical_and(t >= self.max_steps, ~success),
            t=t,
            metrics=metrics,
        )


class ToyComm(_ToyConsensus):
    """Majority-bit game, one discrete head with 2 actions. See the module docstring."""

    def __init__(self, n_agents: int = 3, min_agents: int | None = None, max_steps: int = 4):
        super().__init__("toy-comm", n_agents, min_agents, max_steps)
        self.obs_size = 3
        self.action_spec = spaces.discrete(2)

    def _draw_private(self, key):
        return jax.random.bernoulli(key, 0.5, (self.n_agents,)).astype(jnp.int32)

    def _private_obs(self, private):
        return jax.nn.one_hot(private, 2, dtype=jnp.float32)

    def majority(self, private: jax.Array, alive: jax.Array) -> jax.Array:
        """[] int32 the correct action: the majority bit of the alive agents, ties to 1."""
        ones = (private * alive).sum()
        return (2 * ones >= alive.sum()).astype(jnp.int32)

    def _errors(self, private, alive, action):
        right = action == self.majority(private, alive)
        return (~right).astype(jnp.float32), right


class ToyContinuous(_ToyConsensus):
    """Team-mean game, a 1-d continuous action in [-1, 1]. See the module docstring."""

    def __init__(
        self, n_agents: int = 3, min_agents: int | None = None, max_steps: int = 4, tol: float = 0.2
    ):
        super().__init__("toy-continuous", n_agents, min_agents, max_steps)
        self.obs_size = 2
        self.action_spec = spaces.continuous(1, -1.0, 1.0)
        self.tol = tol

    def _draw_private(self, key):
        return jax.random.uniform(key, (self.n_agents,), jnp.float32, -1.0, 1.0)

    def _private_obs(self, private):
        return private[:, None]

    def team_mean(self, private: jax.Array, alive: jax.Array) -> jax.Array:
        """[] the correct action: the mean private value of the alive agents."""
        return (private * alive).sum() / jnp.maximum(alive.sum(), 1)

    def _errors(self, private, alive, action):
        # Out-of-range actions are clipped, as an actuator would saturate.
        a = jnp.clip(action[:, 0], self.action_spec.low, self.action_spec.high)
        error = jnp.abs(a - self.team_mean(private, alive))
        return error, error < self.tol


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    """The toys' settings (`make_env` overrides), type-checked on construction."""

    n_agents: int = 3
    min_agents: int | None = None
    max_steps: int = 4
    tol: float = 0.2
    """toy-continuous: the error below which an agent is right."""

    def __post_init__(self) -> None:
        config_lib.check_fields(self)


def make_env(name: str, **kwargs) -> Env:
    """A toy env by name: "toy-comm" (discrete) or "toy-continuous"; kwargs are `ToyConfig` fields
    (`tol` for toy-continuous only)."""
    if name not in ("toy-comm", "toy-continuous"):
        raise ValueError(f"unknown toy env {name!r}; choose 'toy-comm' or 'toy-continuous'")
    if name == "toy-comm":
        valid = [k for k in config_lib.valid_keys(ToyConfig) if k != "tol"]  # tol is toy-continuous's
        unknown = [k for k in kwargs if str(k).replace("-", "_") not in valid]
        if unknown:
            note = " (tol is toy-continuous's)" if "tol" in unknown else ""
            raise config_lib.ConfigError(
                f"toy-comm: unknown key {unknown[0]!r}{note}; valid keys: {', '.join(valid)}"
            )
    cfg = config_lib.build(ToyConfig, kwargs, where=name)
    if name == "toy-comm":
        env = ToyComm(cfg.n_agents, cfg.min_agents, cfg.max_steps)
    else:
        env = ToyContinuous(cfg.n_agents, cfg.min_agents, cfg.max_steps, cfg.tol)
    env.config = cfg
    return env
