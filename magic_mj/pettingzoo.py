"""PettingZoo Parallel API over one magic_mj env (MJX, batch 1, jitted), for RLlib, TorchRL, BenchMARL...

    from magic_mj.pettingzoo import parallel_env
    env = parallel_env("soccer-3v2", render_mode="rgb_array")   # + any magic_mj.make override
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
    frame = env.render()                                           # [480, 640, 3] uint8

Needs the optional group `pip install -e ".[pettingzoo]"` (PettingZoo 1.27.0, Gymnasium 1.3.0).

What it maps:
- agents: the task's real agent rows, `agent_0 ... agent_{k-1}` (`magic_mj.multiagent`); padding
  rows get zero actions. All agents leave `agents` together when the episode ends (magic_mj
  episodes end for the whole team: an arrived pursuit predator stays, frozen, until the end).
- spaces (gymnasium): observations `Box(-inf, inf, (obs_size,), float32)`; actions `Discrete(n)`,
  `MultiDiscrete([n] * heads)` or `Box(low, high, (dim,), float32)` (wheel speeds, rad/s).
- `terminations` (the rules ended the episode) and `truncations` (the time limit) apart.
- infos per agent: `{"alive": bool}`, plus `"metrics"` (the episode's success, steps_taken,
  return, ...; floats) on the step that ends the episode.
- seeding: `reset(seed=s)` starts from `jax.random.key(s)`; `reset()` continues a seeded stream
  (a fresh random seed the first time).
- `render()` (render_mode="rgb_array", robot tasks only): the current world from the scene's top
  camera through `magic_mj.render.EpisodeRenderer`, with the pursuit prey and vision rings.
  Importing this module selects a headless OpenGL backend (MUJOCO_GL=egl) on a Linux machine
  without a display when MUJOCO_GL is unset, as the `magic-mj` command does.
- discrete actions must be integers in [0, n) (a float with an integral value is taken); 1.7,
  NaN or 99 raise a ValueError naming the agent and the value.

Each step calls the env's cached jitted `step` on one env and copies the results to the host; see
docs/results/peer-learner.md for the measured steps per second.
"""

from __future__ import annotations

from typing import Any

from magic_mj.render import ensure_headless_gl

# MuJoCo picks its OpenGL backend once, when it is first imported (by gymnasium's MuJoCo envs or
# by render()): choose a headless one now on a machine without a display, as `magic-mj` does.
ensure_headless_gl()

import gymnasium  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402
from pettingzoo import ParallelEnv  # noqa: E402

from magic_mj import multiagent, robot  # noqa: E402
from magic_mj.tasks.base import Env  # noqa: E402

__all__ = ["MagicMJParallelEnv", "parallel_env"]

RENDER_MODES = ("rgb_array",)


def parallel_env(
    task: str = "soccer-3v2", *, render_mode: str | None = None, **overrides
) -> MagicMJParallelEnv:
    """A PettingZoo ParallelEnv of the magic_mj task `task` with `magic_mj.make` config `overrides`."""
    from magic_mj import make

    return MagicMJParallelEnv(make(task, **overrides), render_mode=render_mode)


class MagicMJParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv over a built magic_mj `Env` (see the module docstring).

    Several adapters may share one `Env` (its functions are pure; compiled code is shared).
    render_size: (width, height) of `render()` frames in pixels.
    """

    def __init__(self, env: Env, render_mode: str | None = None, render_size: tuple[int, int] = (640, 480)):
        if not isinstance(env, Env):
            raise ValueError(
                f"MagicMJParallelEnv wraps a magic_mj Env (magic_mj.make(...)), got {type(env).__name__}"
            )
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
        if render_mode is not None and env.scene is None:
            raise ValueError(
                f"{env.name} has no robot scene to render; rendering covers soccer and pursuit tasks"
            )
        self.env = env
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self._rows = multiagent.agent_rows(env)
        self.possible_agents = multiagent.agent_names(env)
        self.agents: list[str] = []
        self.observation_spaces = {a: _obs_space(env) for a in self.possible_agents}
        self.action_spaces = {a: _action_space(env) for a in self.possible_agents}
        decision_dt = env.decision_every * robot.CONTROL_DT
        self.metadata = {
            "name": f"magic_mj/{env.name}",
            "render_modes": list(RENDER_MODES),
            "render_fps": round(1.0 / decision_dt, 3),
            "is_parallelizable": True,
        }
        self._state = None
        self._key = None
        self._renderer = None

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: (observations, infos), dicts keyed by agent."""
        if seed is not None:
            self._key = jax.random.key(int(seed))
        elif self._key is None:
            self._key = jax.random.key(int(np.random.SeedSequence().generate_state(1)[0]))
        self._key, k = jax.random.split(self._key)
        self._state = self.env.reset(k)
        self.agents = list(self.possible_agents)
        obs, alive = jax.device_get((self._state.obs, self._state.alive))
        return self._per_agent(obs), {
            a: {"alive": bool(alive[r])} for a, r in zip(self.agents, self._rows, strict=True)
        }

    def step(self, actions: dict[str, Any]):
        """One decision step: (observations, rewards, terminations, truncations, infos)."""
        if self._state is None or not self.agents:
            raise ValueError(f"{self.env.name}: call reset() before step() (no episode is running)")
        self._state = self.env.step(self._state, self._stack_actions(actions))
        s = jax.device_get(
            {
                k: getattr(self._state, k)
                for k in ("obs", "reward", "alive", "terminated", "truncated", "metrics")
            }
        )
        term, trunc = bool(s["terminated"]), bool(s["truncated"])
        agents = self.agents
        infos = {a: {"alive": bool(s["alive"][r])} for a, r in zip(agents, self._rows, strict=True)}
        if term or trunc:
            metrics = {k: float(v) for k, v in s["metrics"].items()}
            for a in agents:
                infos[a]["metrics"] = metrics
            self.agents = []
        obs = self._per_agent(s["obs"], agents)
        rewards = {a: float(s["reward"][r]) for a, r in zip(agents, self._rows, strict=True)}
        return obs, rewards, dict.fromkeys(agents, term), dict.fromkeys(agents, trunc), infos

    def _per_agent(self, obs: np.ndarray, agents: list[str] | None = None) -> dict[str, np.ndarray]:
        agents = self.agents if agents is None else agents
        return {a: np.asarray(obs[r], np.float32) for a, r in zip(agents, self._rows, strict=True)}

    def _stack_actions(self, actions: dict[str, Any]) -> np.ndarray:
        """{agent: action} for every live agent -> [n_agents, *action_shape], zeros in padding rows."""
        if not isinstance(actions, dict):
            raise ValueError(
                f"{self.env.name}: actions must be a dict keyed by agent, got {type(actions).__name__}"
            )
        missing = [a for a in self.agents if a not in actions]
        extra = sorted(set(actions) - set(self.agents))
        if missing or extra:
            raise ValueError(
                f"{self.env.name}: actions need exactly the live agents; missing {missing}, unknown {extra}"
            )
        spec = self.env.action_spec
        full = np.zeros((self.env.n_agents, *spec.shape), multiagent.action_dtype(self.env))
        for a, r in zip(self.agents, self._rows, strict=True):
            x = np.asarray(actions[a])
            if x.size != full[r].size:
                raise ValueError(f"{self.env.name}: action of {a} has shape {x.shape}, expected {spec.shape}")
            if spec.kind == "discrete":
                _check_discrete(self.env.name, a, x, spec.n_actions)
            full[r] = x.reshape(spec.shape)
        return full

    def render(self) -> np.ndarray | None:
        """The current world as [height, width, 3] uint8 (render_mode="rgb_array"); None without a render_mode."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise ValueError(f"{self.env.name}: call reset() before render()")
        from magic_mj import render

        if self._renderer is None:
            w, h = self.render_size
            self._renderer = render.EpisodeRenderer(
                self.env.scene, width=w, height=h, text=False, edges=False
            )
        return self._renderer.render_frame(self._recording(), 0)

    def _recording(self):
        from magic_mj import render

        over = jax.device_get(self.env.render_overlays(self._state))  # pursuit: the prey and vision radius
        prey = over.get("prey")
        vision = float(over["vision_radius"]) if "vision_radius" in over else None
        qpos = np.asarray(self._state.physics.qpos)[None]
        return render.Recording(qpos=qpos, task=self.env.name, vision_radius=vision, prey_xy=prey)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _check_discrete(name: str, agent: str, x: np.ndarray, n: int) -> None:
    """ValueError naming the agent and its value unless `x` holds integers in [0, n): a float such
    as 1.7 is refused rather than truncated (2.0 is taken as 2), NaN is named as NaN."""
    if x.dtype == np.bool_ or not (np.issubdtype(x.dtype, np.integer) or np.issubdtype(x.dtype, np.floating)):
        raise ValueError(
            f"{name}: action of {agent} is {x.tolist()!r}: discrete actions are integers in [0, {n})"
        )
    if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x) & (x == np.round(x))):
        raise ValueError(f"{name}: action of {agent} is {x.tolist()!r}: discrete actions are integers in [0, {n}), "
                         "not NaN, inf or fractions (they are not rounded)")  # fmt: skip
    if np.any((x < 0) | (x >= n)):
        raise ValueError(
            f"{name}: action of {agent} is {x.tolist()!r}: discrete actions are integers in [0, {n})"
        )


def _obs_space(env: Env) -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-np.inf, np.inf, (env.obs_size,), np.float32)


def _action_space(env: Env) -> gymnasium.spaces.Space:
    spec = env.action_spec
    if spec.kind == "continuous":
        return gymnasium.spaces.Box(spec.low, spec.high, spec.shape, np.float32)
    if spec.n_heads == 1:
        return gymnasium.spaces.Discrete(spec.n_actions)
    return gymnasium.spaces.MultiDiscrete([spec.n_actions] * spec.n_heads)
