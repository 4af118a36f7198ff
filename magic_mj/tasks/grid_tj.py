"""IC3Net's Traffic Junction in pure JAX, step for step the reference's rules.

Reference: `CORE-Robotics-Lab/MAGIC:envs/ic3net-envs/ic3net_envs/traffic_junction_env.py` (IC3Net's,
`IC3Net/IC3Net:ic3net-envs/ic3net_envs/traffic_junction_env.py`) with its `traffic_helper.py`
(road blocks, arrival/finish points, route search), driven by MAGIC's `trainer.py` and
`env_wrappers.py`. Methods of `TrafficJunctionEnv` are cited as `tj.<method>`, helper functions as
`helper.<function>`. Only `--vocab_type bool` (the default, used by every MAGIC script) is built.

Levels (`train_tj_{easy,medium,hard}.sh`; N_max / dim / max_steps / add rate):
  easy    5 / 6 / 20 / 0.3    one junction of two one-way roads; the grid is (dim+1)² = 7x7
  medium 10 / 14 / 40 / 0.2   one junction of two two-way roads (4 entries, 3 routes each)
  hard   20 / 18 / 80 / 0.05  four junctions of 2+2 two-way roads (8 entries, 7 routes each)
No curriculum (`--curr_start 0 --curr_end 0`): the add rate is fixed (`add_rate_min = max`).

Geometry (`tj._set_grid`, `helper.get_road_blocks`): road blocks are full rows/columns (width 1 in
easy, 2 otherwise). Cell ids are given block by block, row-major inside a block, and a later block
overwrites the earlier one's ids on shared (junction) cells. Routes (`tj._set_paths_easy`,
`helper.get_routes`) run from an arrival cell on the border to a finish cell on the border, one
cell per GAS; right-hand traffic. In medium/hard a car decides straight / right / left at its first
junction and (hard only, if it meets another junction) at its second, then goes straight: right
turns leave the junction after its first cell, left turns after three. Route ids are
`path index + entry index * paths per entry` (`tj._add_cars`), numbered in the reference's order
(decision 0 straight, 1 right, 2 left; first decision outermost). `_routes` rebuilds them with a
lane walker; tests check it equals the reference's search cell for cell.

Observation of car i (`tj._get_obs` + `_flatten_obs`): [last action / 1, route id / (npath - 1),
window], window = the (2v+1)² cells around the car (padded by `vision` with OUTSIDE) in (row, col,
vocab) order, each cell `vocab = BASE + 3` entries: one-hot of the cell's id (road ids < BASE,
OUTSIDE = BASE), and the number of cars on the cell at BASE + 2 (index BASE + 1 is never a class).
BASE = 2·dim, 4·dim, 8·dim for easy/medium/hard, so obs_size = 2 + 9·(BASE + 3) = 137 / 533 / 1325.
A dead car's row is all zeros.

Reproduced quirks:
- easy: BASE comes from the un-enlarged dim (2·6 = 12) while the 7x7 grid has 14 road cells, so
  road cell (dim-1, dim//2) gets id BASE (= OUTSIDE's class) and (dim, dim//2) gets BASE + 1.
- Car counts include dead cars, which sit at (0, 0) (`tj._get_obs` loops over all of `car_loc`);
  (0, 0) is off-road in every level and never inside a living car's window.
- A car's last action survives its death: a car that finishes with GAS keeps the action it had
  before (finishing doesn't update it), and a respawned car shows its previous life's last action.
- A car slot that finishes its route can be respawned in the same step (`is_completed` and `alive`
  both true for it then).

Dynamics (`tj.step`): (1) every living car adds 1 to its wait τ; BRAKE (1) stays and sets last act
1; GAS (0) moves one cell along its route and sets last act 0, or, past the route's end, the car
dies (alive False, τ = 0, moved to (0, 0), `is_completed`). (2) Arrivals (`tj._add_cars`): for each
entry in order, while some car is dead, with probability `add_rate` a uniformly chosen dead car
appears on the entry's cell with a uniformly chosen route of that entry. (3) obs. (4) Reward
(`tj._get_reward`): -0.01·τ, plus -10 for every car sharing its cell with another car (cells other
than (0, 0)), times alive; any collision fails the episode. The env never ends an episode itself
(terminated is always False); the trainer stops it after max_steps steps (truncated).

Metrics at the episode's end: success (1 - has_failed: no collision in the episode), steps_taken (t,
always max_steps), return (episode return averaged over the N_max car slots, like `stat['reward']`),
collisions (number of -10 penalties handed out in the episode), add_rate (`stat['add_rate']`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from magic_mj import spaces
from magic_mj.tasks.base import Env, EnvState, level_config

TIMESTEP_PENALTY = -0.01
"""`tj.TIMESTEP_PENALTY`, times the car's wait τ."""
CRASH_PENALTY = -10.0
"""`tj.CRASH_PENALTY`, per car in a collision."""
GAS, BRAKE = 0, 1
DIFFICULTIES = ("easy", "medium", "hard")


@dataclasses.dataclass(frozen=True)
class TrafficJunctionConfig:
    """One Traffic Junction level (`--difficulty --dim --nagents --max_steps --add_rate_max --vision`)."""

    difficulty: Literal["easy", "medium", "hard"] = "easy"
    dim: int = 6
    """The reference's `--dim` (easy's grid is dim + 1 wide)."""
    n_agents: int = 5
    """N_max: car slots, at most this many cars at once."""
    max_steps: int = 20
    add_rate: float = 0.3
    """p_arrive per entry and step (`add_rate_max`, fixed: no curriculum)."""
    vision: int = 1

    def __post_init__(self):
        if self.difficulty not in DIFFICULTIES:
            raise ValueError(f"unknown difficulty {self.difficulty!r}; choose one of {DIFFICULTIES}")
        if self.n_agents < 1 or self.max_steps < 1 or self.vision < 0 or not 0.0 <= self.add_rate <= 1.0:
            raise ValueError(
                f"need n_agents >= 1, max_steps >= 1, vision >= 0, 0 <= add_rate <= 1, got {self}"
            )
        # tj.multi_agent_init's asserts
        if self.difficulty in ("easy", "medium") and (self.dim % 2 or self.dim < 4 + self.vision):
            raise ValueError(f"{self.difficulty}: dim must be even and >= 4 + vision, got {self.dim}")
        if self.difficulty == "hard" and (self.dim < 9 or self.dim % 3):
            raise ValueError(f"hard: dim must be a multiple of 3 and >= 9, got {self.dim}")

    @property
    def side(self) -> int:
        """Grid side: easy enlarges dim by one to make it odd (`tj.multi_agent_init`)."""
        return self.dim + 1 if self.difficulty == "easy" else self.dim

    @property
    def base(self) -> int:
        """BASE, the number of cell-id classes, from the reference's un-enlarged dim."""
        return {"easy": 1, "medium": 2, "hard": 4}[self.difficulty] * 2 * self.dim

    @property
    def vocab(self) -> int:
        return self.base + 3

    @property
    def n_paths(self) -> int:
        """npath = nPr(nroad, 2) with nroad 2/4/8."""
        nroad = {"easy": 2, "medium": 4, "hard": 8}[self.difficulty]
        return math.perm(nroad, 2)

    @property
    def obs_size(self) -> int:
        return 2 + (2 * self.vision + 1) ** 2 * self.vocab


def easy() -> TrafficJunctionConfig:
    """`train_tj_easy.sh`: 5 cars, dim 6 (7x7 grid), 20 steps, add rate 0.3."""
    return TrafficJunctionConfig(difficulty="easy", dim=6, n_agents=5, max_steps=20, add_rate=0.3)


def medium() -> TrafficJunctionConfig:
    """`train_tj_medium.sh`: 10 cars, 14x14, 40 steps, add rate 0.2."""
    return TrafficJunctionConfig(difficulty="medium", dim=14, n_agents=10, max_steps=40, add_rate=0.2)


def hard() -> TrafficJunctionConfig:
    """`train_tj_hard.sh`: 20 cars, 18x18, 80 steps, add rate 0.05."""
    return TrafficJunctionConfig(difficulty="hard", dim=18, n_agents=20, max_steps=80, add_rate=0.05)


LEVELS = {"easy": easy, "medium": medium, "hard": hard}


# ------------------------------------------------------------------------------------------------
# Static geometry (numpy, built once per env)


def _road_blocks(side: int, difficulty: str) -> list[tuple[slice, slice]]:
    """`helper.get_road_blocks` (square grids): (rows, cols) of each road block, in id order."""
    h = w = side
    every = slice(None)
    if difficulty == "easy":
        return [(slice(h // 2, h // 2 + 1), every), (every, slice(w // 2, w // 2 + 1))]
    if difficulty == "medium":
        return [(slice(h // 2 - 1, h // 2 + 1), every), (every, slice(w // 2 - 1, w // 2 + 1))]
    return [
        (slice(h // 3 - 2, h // 3), every),
        (slice(2 * h // 3, 2 * h // 3 + 2), every),
        (every, slice(w // 3 - 2, w // 3)),
        (every, slice(2 * h // 3, 2 * h // 3 + 2)),
    ]


def cell_ids(config: TrafficJunctionConfig) -> np.ndarray:
    """[side, side] int: each cell's vocab class (`tj._set_grid`): road ids, OUTSIDE = BASE elsewhere."""
    grid = np.full((config.side, config.side), config.base, dtype=np.int64)
    start = 0
    for rows, cols in _road_blocks(config.side, config.difficulty):
        block = grid[rows, cols]
        grid[rows, cols] = np.arange(start, start + block.size).reshape(block.shape)
        start += block.size
    return grid


def _arrivals(side: int, difficulty: str) -> list[tuple[int, int]]:
    """Entry cells in the reference's entry order (`tj._set_paths_easy`, `helper.get_add_mat`)."""
    h = w = side
    if difficulty == "easy":
        return [(0, w // 2), (h // 2, 0)]  # TOP (southbound), LEFT (eastbound)
    if difficulty == "medium":
        return [(0, w // 2 - 1), (h - 1, w // 2), (h // 2, 0), (h // 2 - 1, w - 1)]  # TOP BOTTOM LEFT RIGHT
    return [
        (0, w // 3 - 2), (0, 2 * w // 3),  # TOP-left, TOP-right
        (h // 3 - 1, 0), (2 * h // 3 + 1, 0),  # LEFT-top, LEFT-bottom
        (h - 1, w // 3 - 1), (h - 1, 2 * w // 3 + 1),  # BOTTOM-left, BOTTOM-right
        (h // 3 - 2, w - 1), (2 * h // 3, w - 1),  # RIGHT-top, RIGHT-bottom
    ]  # fmt: skip


def _walk(start: tuple[int, int], side: int, junction: np.ndarray, decisions: tuple[int, ...]):
    """Drive from `start` (a border cell, heading inwards) until the next cell would leave the grid.

    At the k-th junction met, decision k (straight 0 / right 1 / left 2; straight once the decisions
    are used up) turns right after the junction's first cell or left after its second. Returns the
    cells and the number of junctions crossed.
    """
    r, c = start
    heading = (1, 0) if r == 0 else (-1, 0) if r == side - 1 else (0, 1) if c == 0 else (0, -1)
    path, met, inside = [start], 0, 0
    while True:
        nr, nc = r + heading[0], c + heading[1]
        if not (0 <= nr < side and 0 <= nc < side):
            return path, met
        r, c = nr, nc
        path.append((r, c))
        if junction[r, c]:
            if inside == 0:
                met += 1
            inside += 1
            turn = decisions[met - 1] if met <= len(decisions) else 0
            if turn == 1 and inside == 1:
                heading = (heading[1], -heading[0])  # right
            elif turn == 2 and inside == 2:
                heading = (-heading[1], heading[0])  # left
        else:
            inside = 0


def routes(config: TrafficJunctionConfig) -> list[list[np.ndarray]]:
    """Per entry, its routes as [length, 2] int arrays of (row, col), in route-id order."""
    side, diff = config.side, config.difficulty
    if diff == "easy":  # tj._set_paths_easy: TOP->DOWN along col side//2, LEFT->RIGHT along row side//2
        col = [(i, side // 2) for i in range(side)]
        row = [(side // 2, i) for i in range(side)]
        return [[np.array(col)], [np.array(row)]]
    blocks = _road_blocks(side, diff)
    horizontal, vertical = np.zeros((side, side), bool), np.zeros((side, side), bool)
    for rows, cols in blocks:
        (horizontal if cols == slice(None) else vertical)[rows, cols] = True
    junction = horizontal & vertical
    n_decisions = 1 if diff == "medium" else 2  # helper.get_routes: n_turn2 = 1 (medium) or 3 (hard)
    out = []
    for start in _arrivals(side, diff):
        paths = []
        for first in range(3):
            path, met = _walk(start, side, junction, (first,))
            if met == 1 or n_decisions == 1:  # helper.get_routes: "early stopping" after one junction
                paths.append(np.array(path))
                continue
            paths.extend(np.array(_walk(start, side, junction, (first, second))[0]) for second in range(3))
        out.append(paths)
    return out


# ------------------------------------------------------------------------------------------------
# State


@struct.dataclass
class TJCars:
    """Car slots. Dead cars sit at (0, 0) (`tj.car_loc`)."""

    loc: jax.Array
    """[n, 2] int32 (row, col)."""
    route: jax.Array
    """[n] int32 route id (-1 before a slot's first car; kept after death, like `tj.route_id`)."""
    route_pos: jax.Array
    """[n] int32 index of the car's cell along its route (`tj.car_route_loc`)."""
    last_act: jax.Array
    """[n] int32 last action while alive (`tj.car_last_act`; survives death)."""


@struct.dataclass
class TJTask:
    wait: jax.Array
    """[n] int32 τ: steps since the car entered (`tj.wait`)."""
    is_completed: jax.Array
    """[n] bool: the car finished its route in the last step (`info['is_completed']`)."""
    has_failed: jax.Array
    """[] bool: a collision happened in this episode."""
    episode_return: jax.Array
    """[n] float32."""
    collisions: jax.Array
    """[] int32: -10 penalties so far."""


class GridTrafficJunction(Env):
    """IC3Net Traffic Junction. obs [N_max, 2 + (2v+1)²(BASE+3)] float32, actions int32 [N_max] in
    {0 GAS, 1 BRAKE}, reward [N_max]; `alive` = cars in the system (`info['alive_mask']`, all False at
    reset), `task.is_completed` = cars that left in the last step (`info['is_completed']`)."""

    metric_names = ("success", "steps_taken", "return", "collisions", "add_rate")

    def __init__(self, config: TrafficJunctionConfig | None = None, name: str | None = None):
        self.config = cfg = config if config is not None else easy()
        self.name = name or f"grid-tj-{cfg.difficulty}-{cfg.dim}-{cfg.n_agents}"
        self.n_agents = cfg.n_agents
        self.obs_size = cfg.obs_size
        self.action_spec = spaces.discrete(2)
        self.max_steps = cfg.max_steps
        self.routes = routes(cfg)
        per_entry = {len(r) for r in self.routes}
        assert len(per_entry) == 1 and sum(map(len, self.routes)) == cfg.n_paths, "reference asserts"
        self.n_entries = len(self.routes)
        self.paths_per_entry = per_entry.pop()
        flat = [p for r in self.routes for p in r]
        longest = max(len(p) for p in flat)
        # [npath, longest, 2] route cells (padded with the last cell) and [npath] lengths.
        self._route_cells = np.stack(
            [np.concatenate([p, np.repeat(p[-1:], longest - len(p), 0)]) for p in flat]
        )
        self._route_len = np.array([len(p) for p in flat], np.int32)
        self._pad_ids = np.pad(cell_ids(cfg), cfg.vision, constant_values=cfg.base)  # tj.pad_grid
        self._car_class = cfg.base + 2  # tj.CAR_CLASS
        assert self._pad_ids.max() < cfg.vocab

    # ---------------------------------------------------------------- observation
    def observe(self, cars: TJCars, alive: jax.Array) -> jax.Array:
        """[n, obs_size] float32 observation (`tj._get_obs` + `_flatten_obs`); dead rows are zero.

        Jitted once per env, so eager calls on hand-built states are fast too."""
        return self._compiled("_observe")(cars, alive)

    def _observe(self, cars: TJCars, alive: jax.Array) -> jax.Array:
        cfg = self.config
        w = 2 * cfg.vision + 1
        offs = jnp.arange(w)
        rows = cars.loc[:, 0, None] + offs  # [n, w] padded coordinates of the window
        cols = cars.loc[:, 1, None] + offs
        ids = jnp.asarray(self._pad_ids)[rows[:, :, None], cols[:, None, :]]  # [n, w, w]
        # Cars (dead ones at (0, 0) included) on each window cell.
        pr, pc = cars.loc[:, 0] + cfg.vision, cars.loc[:, 1] + cfg.vision
        hit = (rows[:, :, None, None] == pr) & (cols[:, None, :, None] == pc)
        count = hit.sum(-1).astype(jnp.float32)
        vocab = jnp.arange(cfg.vocab)
        window = (ids[..., None] == vocab).astype(jnp.float32) + (vocab == self._car_class) * count[..., None]
        head = jnp.stack(
            [cars.last_act.astype(jnp.float32), cars.route.astype(jnp.float32) / (cfg.n_paths - 1)], -1
        )
        obs = jnp.concatenate([head, window.reshape(cfg.n_agents, -1)], -1)
        return obs * alive[:, None]

    def agent_end(self, state: EnvState) -> jax.Array:
        """[N_max] bool: cars that finished their route in the step (`info['is_completed']`); the
        reference stops a car's return chain there (`episode_mini_mask`)."""
        return state.task.is_completed

    # ---------------------------------------------------------------- dynamics
    def _reset(self, key: jax.Array) -> EnvState:
        n = self.config.n_agents
        cars = TJCars(
            loc=jnp.zeros((n, 2), jnp.int32),
            route=jnp.full(n, -1, jnp.int32),
            route_pos=jnp.full(n, -1, jnp.int32),
            last_act=jnp.zeros(n, jnp.int32),
        )
        alive = jnp.zeros(n, bool)
        task = TJTask(
            wait=jnp.zeros(n, jnp.int32),
            is_completed=jnp.zeros(n, bool),
            has_failed=jnp.array(False),
            episode_return=jnp.zeros(n, jnp.float32),
            collisions=jnp.array(0, jnp.int32),
        )
        metrics = {m: jnp.array(0.0, jnp.float32) for m in self.metric_names}
        metrics["success"] = jnp.array(1.0, jnp.float32)
        metrics["add_rate"] = jnp.array(self.config.add_rate, jnp.float32)
        return EnvState(
            physics=cars,
            task=task,
            obs=self._observe(cars, alive),
            alive=alive,
            reward=jnp.zeros(n, jnp.float32),
            terminated=jnp.array(False),
            truncated=jnp.array(False),
            t=jnp.array(0, jnp.int32),
            key=key,
            metrics=metrics,
        )

    def _drive(self, cars: TJCars, alive: jax.Array, wait: jax.Array, action: jax.Array):
        """`tj._take_action` for all cars: returns (cars, alive, wait, is_completed)."""
        route_cells, route_len = jnp.asarray(self._route_cells), jnp.asarray(self._route_len)
        wait = wait + alive
        gas = alive & (action == GAS)
        brake = alive & (action == BRAKE)
        route = jnp.maximum(cars.route, 0)
        pos = cars.route_pos + gas
        done = gas & (pos == route_len[route])
        moved = gas & ~done
        cell = route_cells[route, jnp.clip(pos, 0, route_cells.shape[1] - 1)]
        loc = jnp.where(moved[:, None], cell, cars.loc)
        loc = jnp.where(done[:, None], 0, loc)
        last_act = jnp.where(brake, BRAKE, jnp.where(moved, GAS, cars.last_act))
        cars = cars.replace(loc=loc, route_pos=pos, last_act=last_act)
        return cars, alive & ~done, jnp.where(done, 0, wait), done

    def _arrive(self, key: jax.Array, cars: TJCars, alive: jax.Array):
        """`tj._add_cars`: each entry in order, while a car is dead, adds one with prob add_rate.

        The reference's sequential uniform picks among the dead cars (`tj._choose_dead`) have the law
        of the first entries of a uniform shuffle of the dead cars, which is how they are drawn here.
        """
        n, n_e = self.config.n_agents, self.n_entries
        k_draw, k_shuffle, k_path = jax.random.split(key, 3)
        accept = jax.random.uniform(k_draw, (n_e,)) <= self.config.add_rate
        rank = jnp.cumsum(accept) - 1  # order among the accepted entries
        dead = ~alive
        assign = accept & (rank < dead.sum())
        # Shuffle the dead cars: random 32-bit keys, ties broken by slot; the dead ranks are 0..n_dead-1.
        bits = jax.random.bits(k_shuffle, (n,), jnp.uint32)
        slot = jnp.arange(n)
        before = (bits[None, :] < bits[:, None]) | (
            (bits[None, :] == bits[:, None]) & (slot[None, :] < slot[:, None])
        )
        car_rank = jnp.where(dead, (before & dead[None, :]).sum(1), n)  # [n]
        path = jax.random.randint(k_path, (n_e,), 0, self.paths_per_entry)
        route_id = path + jnp.arange(n_e) * self.paths_per_entry
        match = assign[:, None] & (
            rank[:, None] == car_rank[None, :]
        )  # [n_e, n], one True per column at most
        added = match.any(0)
        route = jnp.where(added, (match * route_id[:, None]).sum(0), cars.route).astype(jnp.int32)
        start = jnp.asarray(self._route_cells)[route, 0]
        cars = cars.replace(
            loc=jnp.where(added[:, None], start, cars.loc),
            route=route,
            route_pos=jnp.where(added, 0, cars.route_pos),
        )
        return cars, alive | added

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        cfg = self.config
        action = jnp.asarray(action, jnp.int32).reshape(cfg.n_agents)
        task = state.task
        key, k_arrive = jax.random.split(state.key)
        cars, alive, wait, completed = self._drive(state.physics, state.alive, task.wait, action)
        cars, alive = self._arrive(k_arrive, cars, alive)
        obs = self._observe(cars, alive)

        # tj._get_reward: -0.01 τ, -10 per car sharing a cell (other than (0, 0)) with another car.
        same = jnp.all(cars.loc[:, None, :] == cars.loc[None, :, :], -1).sum(-1)  # [n], self included
        crash = (same >= 2) & jnp.any(cars.loc != 0, -1)
        reward = ((TIMESTEP_PENALTY * wait + jnp.where(crash, CRASH_PENALTY, 0.0)) * alive).astype(
            jnp.float32
        )
        has_failed = task.has_failed | crash.any()

        t = state.t + 1
        episode_return = task.episode_return + reward
        collisions = task.collisions + (crash & alive).sum()
        metrics = {
            "success": 1.0 - has_failed.astype(jnp.float32),
            "steps_taken": t.astype(jnp.float32),
            "return": episode_return.mean(),
            "collisions": collisions.astype(jnp.float32),
            "add_rate": jnp.array(cfg.add_rate, jnp.float32),
        }
        return state.replace(
            physics=cars,
            task=TJTask(
                wait=wait,
                is_completed=completed,
                has_failed=has_failed,
                episode_return=episode_return,
                collisions=collisions,
            ),
            obs=obs,
            alive=alive,
            reward=reward,
            terminated=jnp.array(False),
            truncated=t >= cfg.max_steps,
            t=t,
            key=key,
            metrics=metrics,
        )


def make_env(name: str, **overrides) -> GridTrafficJunction:
    """`grid-tj-easy`, `grid-tj-medium` or `grid-tj-hard`, with `TrafficJunctionConfig` fields overridden."""
    return GridTrafficJunction(
        level_config(name, "grid-tj-", LEVELS, TrafficJunctionConfig, overrides), name=name
    )
