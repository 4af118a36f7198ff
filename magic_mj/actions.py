"""From a policy's action to the wheel commands that go out at 30 Hz.

Two action kinds, one path:

- continuous: an agent's action is its (left, right) wheel speeds in rad/s, bounded by the policy
  to +-`command_limit` (default 1.2 x the wheel limit so that a policy *can* ask for too much and
  the actuator-limit check measures it);
- discrete: an index into a fixed set of wheel primitives (MAGIC's heads are categorical).

Either way the command is held for `decision_every` control steps, the Robotarium's actuator check
reads it before clipping, and the Robotarium's per-wheel clipping (`robot.clip_wheels`) produces
what the motors get.

An action that cannot be carried out (a NaN or infinite wheel speed, a primitive index outside
[0, n_primitives)) becomes the declared safe command, `SAFE_ACTION` ("stop": both wheels at 0),
and is counted: `wheel_commands` returns the per-agent invalid flags, the same under jit as eagerly.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj import config, robot, spaces

# Wheel primitives as fractions of the wheel limit (left, right): forward, two arcs each way,
# turning in place both ways, reverse, stop. Arcs keep the outer wheel at full speed.
PRIMITIVES = {
    "forward": (1.0, 1.0),
    "arc_left": (0.5, 1.0),
    "arc_right": (1.0, 0.5),
    "sharp_left": (0.0, 1.0),
    "sharp_right": (1.0, 0.0),
    "turn_left": (-0.5, 0.5),
    "turn_right": (0.5, -0.5),
    "reverse": (-0.6, -0.6),
    "stop": (0.0, 0.0),
}
"""Discrete wheel primitives: (left, right) as fractions of MAX_WHEEL_SPEED. 'turn_*' spin in place
at half speed (1.9 rad/s, so a 0.1 s decision turns 11 degrees); 'arc_*' turn with a radius of
0.16 m, 'sharp_*' pivot about one wheel."""

SAFE_ACTION = "stop"
"""What an invalid action becomes: the primitive whose wheel speeds are (0, 0)."""


@dataclasses.dataclass(frozen=True)
class ActionConfig:
    kind: Literal["continuous", "discrete"] = "continuous"
    decision_every: int = 3
    """Control steps (of 0.033 s) each decision is held for; wheel commands always go out every
    control step."""
    primitives: tuple[str, ...] = tuple(PRIMITIVES)
    """Names from PRIMITIVES, in action-index order (discrete kind)."""
    command_limit: float = 1.2 * robot.MAX_WHEEL_SPEED
    """rad/s, bound of the continuous action space (above the wheel limit on purpose)."""

    def __post_init__(self) -> None:
        config.check_fields(self)
        self.validate()

    def validate(self) -> None:
        if self.kind not in ("continuous", "discrete"):
            raise ValueError(f"unknown action kind {self.kind!r}; choose 'continuous' or 'discrete'")
        if self.decision_every < 1:
            raise ValueError(f"decision_every must be >= 1, got {self.decision_every}")
        unknown = [p for p in self.primitives if p not in PRIMITIVES]
        if unknown:
            raise ValueError(f"unknown wheel primitives {unknown}; known: {sorted(PRIMITIVES)}")
        if self.kind == "discrete" and len(self.primitives) < 2:
            raise ValueError("the discrete action set needs at least two primitives")
        if self.command_limit <= 0:
            raise ValueError(f"command_limit must be positive, got {self.command_limit}")

    def spec(self) -> spaces.ActionSpec:
        if self.kind == "discrete":
            return spaces.discrete(len(self.primitives))
        return spaces.continuous(2, -self.command_limit, self.command_limit)

    def primitive_table(self) -> np.ndarray:
        """[n_primitives, 2] wheel speeds in rad/s."""
        return np.array([PRIMITIVES[p] for p in self.primitives], np.float32) * robot.MAX_WHEEL_SPEED


def wheel_commands(cfg: ActionConfig, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Policy action [n_agents, *spec.shape] -> (commanded wheel speeds [n_agents, 2] rad/s,
    pre-clip; invalid [n_agents] bool). Invalid actions (NaN/inf speeds, indices out of range)
    command `SAFE_ACTION`, whatever their value, under jit and eagerly alike."""
    safe = jnp.asarray(PRIMITIVES[SAFE_ACTION], jnp.float32) * robot.MAX_WHEEL_SPEED
    if cfg.kind == "discrete":
        table = jnp.asarray(cfg.primitive_table())
        index = jnp.asarray(action)
        invalid = (index < 0) | (index >= table.shape[0])
        cmd = table[jnp.clip(index, 0, table.shape[0] - 1)]
    else:
        cmd = jnp.asarray(action).astype(jnp.float32)
        invalid = ~jnp.all(jnp.isfinite(cmd), axis=-1)
    return jnp.where(invalid[:, None], safe, cmd), invalid


def to_wheel_commands(cfg: ActionConfig, action: jax.Array) -> jax.Array:
    """Policy action [n_agents, *spec.shape] -> commanded wheel speeds [n_agents, 2] rad/s (pre-clip;
    invalid actions give `SAFE_ACTION`, see `wheel_commands`)."""
    return wheel_commands(cfg, action)[0]
