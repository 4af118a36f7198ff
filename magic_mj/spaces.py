"""Action specifications shared by tasks (which produce them) and policies (which consume them)."""

from __future__ import annotations

import dataclasses
from typing import Literal


@dataclasses.dataclass(frozen=True)
class ActionSpec:
    """What one agent's action is.

    discrete: `n_heads` categorical choices of `n_actions` each; an agent's action is an int32
      scalar when n_heads == 1, else an int32 vector [n_heads].
    continuous: a float32 vector [dim] bounded to [low, high] in every dimension.
    """

    kind: Literal["discrete", "continuous"]
    n_actions: int = 0
    n_heads: int = 1
    dim: int = 0
    low: float = -1.0
    high: float = 1.0

    def __post_init__(self):
        if self.kind == "discrete":
            if self.n_actions < 2 or self.n_heads < 1:
                raise ValueError(f"a discrete ActionSpec needs n_actions >= 2 and n_heads >= 1, got {self}")
        elif self.kind == "continuous":
            if self.dim < 1 or not self.low < self.high:
                raise ValueError(f"a continuous ActionSpec needs dim >= 1 and low < high, got {self}")
        else:
            raise ValueError(f"unknown action kind {self.kind!r}; choose 'discrete' or 'continuous'")

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of one agent's action."""
        if self.kind == "continuous":
            return (self.dim,)
        return () if self.n_heads == 1 else (self.n_heads,)

    @property
    def size(self) -> int:
        """`action_size`: choices per head (discrete) or dimensions (continuous)."""
        return self.n_actions if self.kind == "discrete" else self.dim


def discrete(n_actions: int, n_heads: int = 1) -> ActionSpec:
    return ActionSpec(kind="discrete", n_actions=n_actions, n_heads=n_heads)


def continuous(dim: int, low: float, high: float) -> ActionSpec:
    return ActionSpec(kind="continuous", dim=dim, low=low, high=high)
