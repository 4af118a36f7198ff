"""IC3Net's grid Predator-Prey in pure JAX, step for step the reference's rules.

Reference: `CORE-Robotics-Lab/MAGIC:envs/ic3net-envs/ic3net_envs/predator_prey_env.py` (identical to
`IC3Net/IC3Net:ic3net-envs/ic3net_envs/predator_prey_env.py`), driven by MAGIC's `trainer.py`
(`get_episode`) and `env_wrappers.py` (`GymWrapper._flatten_obs`). Citations below name methods of
`PredatorPreyEnv` as `pp.<method>`.

World: a `dim x dim` grid, `n_predators` learning agents and one fixed prey on distinct cells drawn
uniformly (`pp._get_cordinates`). Rows grow downwards: UP is row - 1, RIGHT is col + 1.

Observation of one predator (`pp._set_grid`, `pp._get_obs`): the `(2v+1) x (2v+1)` window of cells
centred on it (v = `vision`), each cell a vector of `vocab = dim² + 4` entries:
  [0, dim²)  one-hot of the cell's absolute index `row * dim + col`,
  dim²       never set (the reference reserves it: `vocab_size = 1 + 1 + BASE + 1 + 1`),
  dim² + 1   OUTSIDE: one-hot of window cells beyond the border (the padding's class),
  dim² + 2   number of prey on the cell,
  dim² + 3   number of predators on the cell (the observer included).
Flattened in (row, col, vocab) order to `(2v+1)² · (dim² + 4)` floats (936 for 10x10 v=1, 3636 for
20x20 v=1, 29 for 5x5 v=0). There is no agent id; the centre cell's one-hot gives the own position.

Actions (`pp._take_action`): 0 UP, 1 RIGHT, 2 DOWN, 3 LEFT, 4 STAY. The reference tests `act == 5`
for STAY, so action 4 falls through every branch and doesn't move: same effect. A move is taken
unless the cell the reference checks in the padded grid is OUTSIDE; with its clamping this makes
every move a move clamped to the grid for vision < dim. For vision >= dim the DOWN/RIGHT check lands
in the padding and those moves never happen; `_move` reproduces the check exactly for any vision.
Predators that have reached the prey are frozen (`reached_prey[idx] == 1`); they move first and
are frozen from the step after their arrival (the reward pass sets `reached_prey`).

Reward (`pp._get_reward`), per predator and step, after the moves:
  mixed (default, MAGIC's): -0.05, or 0 (PREY_REWARD) for predators on the prey;
  cooperative: -0.05, or +0.05 · k on the prey (k = predators on the prey);
  competitive: -0.05, or +0.05 / k on the prey.
Termination: in mixed mode only, when every predator has reached the prey (`episode_over`).
Truncation: the trainer forces `done` at `t == max_steps - 1`, so episodes last at most `max_steps`
steps; `truncated` is set only when the rules didn't end the episode on that step. The reference's
`reward_terminal()` returns zeros (re-running `_get_reward` on the same state), so nothing is added.

Metrics, valid at the step where the episode ends (`trainer.get_episode`, `pp._get_reward`):
  success      1 iff all predators are on the prey at that step (the reference records it only in
               mixed/cooperative mode; we report it in every mode),
  steps_taken  the episode length t (= max_steps on failure; `stat['steps_taken'] = t + 1`),
  return       the episode return averaged over predators (`stat['reward']`, agent-mean in plot.py),
  n_arrived    predators on the prey.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from magic_mj import spaces
from magic_mj.tasks.base import Env, EnvState, level_config

TIMESTEP_PENALTY = -0.05
"""`pp.TIMESTEP_PENALTY`."""
PREY_REWARD = 0.0
"""`pp.PREY_REWARD`: mixed mode, a predator on the prey."""
POS_PREY_REWARD = 0.05
"""`pp.POS_PREY_REWARD`: cooperative/competitive modes."""

UP, RIGHT, DOWN, LEFT, STAY = 0, 1, 2, 3, 4
MODES = ("mixed", "cooperative", "competitive")


@dataclasses.dataclass(frozen=True)
class PredatorPreyConfig:
    """One Predator-Prey level (the reference's `--dim --nagents --vision --max_steps --mode --nenemies`)."""

    dim: int = 10
    """Grid side."""
    n_predators: int = 5
    """Learning agents (`--nagents`, = `nfriendly`)."""
    vision: int = 1
    """Window half-width v: each predator sees (2v+1)² cells."""
    max_steps: int = 40
    """Episode length limit (the trainer's forced done at t == max_steps - 1)."""
    mode: Literal["mixed", "cooperative", "competitive"] = "mixed"
    n_prey: int = 1
    """Fixed prey (`--nenemies`). Only 1 is supported: the reference's on-prey test
    `all(predator_loc == prey_loc, axis=1)` only broadcasts correctly for one prey."""

    def __post_init__(self):
        if self.dim < 1 or self.n_predators < 1 or self.vision < 0 or self.max_steps < 1:
            raise ValueError(f"need dim >= 1, n_predators >= 1, vision >= 0 and max_steps >= 1, got {self}")
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; choose one of {MODES}")
        if self.n_prey != 1:
            raise ValueError(
                f"only n_prey=1 is supported (the reference's reward needs it), got {self.n_prey}"
            )
        if self.n_predators + self.n_prey > self.dim**2:
            raise ValueError(
                f"{self.n_predators} predators + {self.n_prey} prey don't fit {self.dim}x{self.dim} cells"
            )

    @property
    def vocab(self) -> int:
        """Entries per observed cell: dim² cell ids + unused + OUTSIDE + prey count + predator count."""
        return self.dim**2 + 4

    @property
    def obs_size(self) -> int:
        return (2 * self.vision + 1) ** 2 * self.vocab


def easy() -> PredatorPreyConfig:
    """3 predators, 5x5, 20 steps, vision 0: IC3Net's README "easy version" (`--nagents 3 --dim 5
    --max_steps 20 --vision 0`), repeated in the `## easy` comment of MAGIC's `train_pp_medium.sh`.
    The MAGIC paper's communication-efficiency table (PP 5x5, 3 predators) uses this level."""
    return PredatorPreyConfig(dim=5, n_predators=3, vision=0, max_steps=20)


def medium() -> PredatorPreyConfig:
    """5 predators, 10x10, 40 steps, vision 1 (`train_pp_medium.sh`)."""
    return PredatorPreyConfig(dim=10, n_predators=5, vision=1, max_steps=40)


def hard() -> PredatorPreyConfig:
    """10 predators, 20x20, 80 steps, vision 1 (`train_pp_hard.sh`)."""
    return PredatorPreyConfig(dim=20, n_predators=10, vision=1, max_steps=80)


LEVELS = {"easy": easy, "medium": medium, "hard": hard}


@struct.dataclass
class PPGrid:
    """Positions, (row, col) int32."""

    predator_pos: jax.Array
    """[n_predators, 2]"""
    prey_pos: jax.Array
    """[n_prey, 2]"""


@struct.dataclass
class PPTask:
    reached: jax.Array
    """[n_predators] bool: reached the prey, hence frozen (`pp.reached_prey`)."""
    episode_return: jax.Array
    """[n_predators] float32: rewards summed since reset."""


class GridPredatorPrey(Env):
    """IC3Net Predator-Prey. obs [n_predators, (2v+1)²(dim²+4)] float32, actions int32 [n_predators]
    in 0..4, reward [n_predators]; every agent is always alive."""

    metric_names = ("success", "steps_taken", "return", "n_arrived")

    def __init__(self, config: PredatorPreyConfig | None = None, name: str | None = None):
        self.config = cfg = config if config is not None else medium()
        self.name = name or f"grid-pp-{cfg.dim}x{cfg.dim}-{cfg.n_predators}"
        self.n_agents = cfg.n_predators
        self.obs_size = cfg.obs_size
        self.action_spec = spaces.discrete(5)
        self.max_steps = cfg.max_steps
        d, v = cfg.dim, cfg.vision
        self._base = d * d  # pp.BASE
        self._outside = self._base + 1  # pp.OUTSIDE_CLASS
        self._prey_class = self._base + 2  # pp.PREY_CLASS
        self._predator_class = self._base + 3  # pp.PREDATOR_CLASS
        # pp._set_grid: cell ids arange(dim²) padded by `vision` with OUTSIDE_CLASS; [dim+2v, dim+2v].
        self._pad_ids = np.pad(np.arange(self._base).reshape(d, d), v, constant_values=self._outside)

    # ---------------------------------------------------------------- observation
    def observe(self, grid: PPGrid) -> jax.Array:
        """[n_predators, obs_size] float32 observation of `grid` (`pp._get_obs` + `_flatten_obs`).

        Jitted once per env, so eager calls on hand-built grids are fast too."""
        return self._compiled("_observe")(grid)

    def _observe(self, grid: PPGrid) -> jax.Array:
        cfg = self.config
        w = 2 * cfg.vision + 1
        offs = jnp.arange(w)
        pos = grid.predator_pos
        # Window of predator i covers padded rows pos+0..pos+2v, i.e. grid rows pos-v..pos+v.
        rows = pos[:, 0, None] + offs  # [n, w] padded coordinates
        cols = pos[:, 1, None] + offs
        ids = jnp.asarray(self._pad_ids)[rows[:, :, None], cols[:, None, :]]  # [n, w, w]

        def count(points):  # [n, w, w]: points on each window cell (padded coords)
            pr = points[:, 0] + cfg.vision
            pc = points[:, 1] + cfg.vision
            hit = (rows[:, :, None, None] == pr) & (cols[:, None, :, None] == pc)
            return hit.sum(-1).astype(jnp.float32)

        vocab = jnp.arange(cfg.vocab)
        obs = (
            (ids[..., None] == vocab).astype(jnp.float32)
            + (vocab == self._prey_class) * count(grid.prey_pos)[..., None]
            + (vocab == self._predator_class) * count(grid.predator_pos)[..., None]
        )
        return obs.reshape(cfg.n_predators, self.obs_size)

    # ---------------------------------------------------------------- dynamics
    def _move(self, pos: jax.Array, action: jax.Array) -> jax.Array:
        """`pp._take_action` for all predators at once (they don't interact while moving).

        A move goes ahead unless the padded-grid cell the reference checks is OUTSIDE; the checked
        cell is the neighbour with its index clamped to [0, dim-1] in padded coordinates, and the new
        position is clamped to the grid. STAY (4) matches no branch and doesn't move.
        """
        d, v = self.config.dim, self.config.vision
        r, c = pos[:, 0], pos[:, 1]
        # Per action (UP, RIGHT, DOWN, LEFT, STAY): checked padded cell and resulting position.
        chk_r = jnp.stack([jnp.maximum(0, r + v - 1), r + v, jnp.minimum(d - 1, r + v + 1), r + v, r + v])
        chk_c = jnp.stack([c + v, jnp.minimum(d - 1, c + v + 1), c + v, jnp.maximum(0, c + v - 1), c + v])
        new_r = jnp.stack([jnp.maximum(0, r - 1), r, jnp.minimum(d - 1, r + 1), r, r])
        new_c = jnp.stack([c, jnp.minimum(d - 1, c + 1), c, jnp.maximum(0, c - 1), c])
        pick = action[None, :]
        chk_r, chk_c, new_r, new_c = (
            jnp.take_along_axis(x, pick, 0)[0] for x in (chk_r, chk_c, new_r, new_c)
        )
        outside = jnp.asarray(self._pad_ids == self._outside)[chk_r, chk_c]
        moves = (action != STAY) & ~outside
        return jnp.where(moves[:, None], jnp.stack([new_r, new_c], -1), pos)

    def _reset(self, key: jax.Array) -> EnvState:
        cfg = self.config
        key, k_pos = jax.random.split(key)
        # pp._get_cordinates: n_predators + n_prey distinct cells, uniformly; row-major unravel.
        idx = jax.random.choice(k_pos, cfg.dim**2, (cfg.n_predators + cfg.n_prey,), replace=False)
        cells = jnp.stack([idx // cfg.dim, idx % cfg.dim], -1).astype(jnp.int32)
        grid = PPGrid(predator_pos=cells[: cfg.n_predators], prey_pos=cells[cfg.n_predators :])
        n = cfg.n_predators
        return EnvState(
            physics=grid,
            task=PPTask(reached=jnp.zeros(n, bool), episode_return=jnp.zeros(n, jnp.float32)),
            obs=self._observe(grid),
            alive=jnp.ones(n, bool),
            reward=jnp.zeros(n, jnp.float32),
            terminated=jnp.array(False),
            truncated=jnp.array(False),
            t=jnp.array(0, jnp.int32),
            key=key,
            metrics={m: jnp.array(0.0, jnp.float32) for m in self.metric_names},
        )

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        cfg = self.config
        action = jnp.asarray(action, jnp.int32).reshape(cfg.n_predators)
        grid, task = state.physics, state.task
        # pp.step: moves first (frozen predators skip), then obs, then reward.
        moved = self._move(grid.predator_pos, action)
        pred = jnp.where(task.reached[:, None], grid.predator_pos, moved)
        grid = grid.replace(predator_pos=pred)

        # pp._get_reward
        on_prey = jnp.all(pred == grid.prey_pos[0], axis=-1)  # [n]
        k = on_prey.sum()
        if cfg.mode == "mixed":
            on_reward = jnp.float32(PREY_REWARD)
        elif cfg.mode == "cooperative":
            on_reward = POS_PREY_REWARD * k.astype(jnp.float32)
        else:  # competitive
            on_reward = POS_PREY_REWARD / jnp.maximum(k, 1).astype(jnp.float32)
        reward = jnp.where(on_prey, on_reward, TIMESTEP_PENALTY).astype(jnp.float32)
        reached = task.reached | on_prey
        terminated = jnp.all(reached) if cfg.mode == "mixed" else jnp.array(False)

        t = state.t + 1
        truncated = (t >= cfg.max_steps) & ~terminated
        episode_return = task.episode_return + reward
        metrics = {
            "success": (k == cfg.n_predators).astype(jnp.float32),
            "steps_taken": t.astype(jnp.float32),
            "return": episode_return.mean(),
            "n_arrived": k.astype(jnp.float32),
        }
        return state.replace(
            physics=grid,
            task=PPTask(reached=reached, episode_return=episode_return),
            obs=self._observe(grid),
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            t=t,
            metrics=metrics,
        )


def make_env(name: str, **overrides) -> GridPredatorPrey:
    """`grid-pp-easy`, `grid-pp-medium` or `grid-pp-hard`, with `PredatorPreyConfig` fields overridden."""
    return GridPredatorPrey(level_config(name, "grid-pp-", LEVELS, PredatorPreyConfig, overrides), name=name)
