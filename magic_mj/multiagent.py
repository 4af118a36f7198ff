"""Per-agent naming shared by the PettingZoo and JaxMARL adapters (`magic_mj.pettingzoo`, `magic_mj.jaxmarl`).

magic_mj envs carry agents as an array axis padded to the largest team (`soccer-3v2` has 4 rows,
the fourth a padding row that drives no robot). The adapters expose only the real rows, named
`agent_0 ... agent_{k-1}` in row order, and group them by role (`agent_classes`).
"""

from __future__ import annotations

import numpy as np

from magic_mj.tasks.base import Env

_ROLES = (
    ("soccer-", "attackers"),
    ("pursuit-", "predators"),
    ("grid-pp-", "predators"),
    ("grid-tj-", "cars"),
)


def agent_rows(env: Env) -> np.ndarray:
    """[k] int: the rows of `env`'s agent axis that are real agents (robot tasks: rows that drive a
    robot; grid and toy tasks: every row)."""
    robots = env.agent_robot
    if robots is None:
        return np.arange(env.n_agents)
    return np.flatnonzero(np.asarray(robots) >= 0)


def agent_names(env: Env) -> list[str]:
    """`agent_i` for each real row, in row order."""
    return [f"agent_{i}" for i in range(len(agent_rows(env)))]


def role(env: Env) -> str:
    """The learners' role in this task: attackers, predators, cars or agents."""
    for prefix, name in _ROLES:
        if env.name.startswith(prefix):
            return name
    return "agents"


def action_dtype(env: Env):
    """numpy dtype of one agent's action: int32 (discrete) or float32 (continuous)."""
    return np.int32 if env.action_spec.kind == "discrete" else np.float32
