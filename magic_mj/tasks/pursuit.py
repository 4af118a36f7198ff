"""Predator-prey pursuit: N limited-vision predators search the Robotarium arena for a prey.

`pursuit-N` is MAGIC's predator-prey ("mixed" mode, stationary prey; shared/research/magic.md
3.1) moved from a grid to robots with real dynamics:
- every predator that has not reached the prey gets -0.05 per decision step, arrived ones 0;
- a predator whose centre comes within `capture_radius` of the prey has arrived: its wheels are
  stopped and it stays (it can still be pushed by others);
- the episode terminates when all predators have arrived (success) and is truncated at the time
  limit; the headline metric is steps taken (decision steps until the end).

`pursuit-evade-N`: the prey is a scripted robot under the same dynamics that flees the predators
it sees at `prey_speed` x top speed; a predator in contact (centres within `capture_radius`)
captures it, which terminates the episode with success for all.

Difficulty mapping to the thesis's grid levels (docs/tasks.md): a grid of G x G cells with vision 1
lets a predator see 9 of G^2 cells. Giving one predator the same fraction of the 3.2 x 2.0 m arena
makes its vision a disc of radius sqrt(9/G^2 * 6.4 / pi): 0.428 m for G=10 (pursuit-5) and
0.214 m for G=20 (pursuit-10). One grid cell maps to a square of the same share of the arena
(0.253 m / 0.126 m), which a robot crosses in 1.26 s / 0.63 s at top speed, so the grid's 40 and 80
step limits both become 50.6 s. Decisions are taken every 6 control steps (0.198 s), giving 256
decisions.

Observation of each predator (own frame):

| part | size | content |
|------|------|---------|
| ego | 9 | x, y, cos/sin heading, forward/left speed / v_max, yaw rate / w_max, last wheels / 12.5 |
| walls | 4 | distance to the left, right, bottom and top walls |
| arrived | 1 | this predator has reached the prey |
| prey | 4 | forward, left position, distance, visible (zeros unless within vision_radius) |
| predators | 8 x (max_predators - 1) | position, cos/sin relative heading, relative velocity / v_max, arrived, visible; nearest first, only within vision_radius |
| time | 1 | fraction of the time limit used |
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from magic_mj import actions, controllers, robot
from magic_mj import scene as scene_lib
from magic_mj.physics import PhysicsState
from magic_mj.tasks import robot_task
from magic_mj.tasks.robot_task import RobotTask, RobotTaskConfig
from magic_mj.tasks.soccer import wheels_to_action

ARENA_AREA = (robot.ARENA_BOUNDS[1] - robot.ARENA_BOUNDS[0]) * (robot.ARENA_BOUNDS[3] - robot.ARENA_BOUNDS[2])
STEP_PENALTY = 0.05
"""Reward per decision step for a predator still searching (IC3Net/MAGIC 'mixed' mode)."""
SPAWN_GRID = (6, 4)
"""Spawn cells (columns, rows): predators and prey start in distinct cells, jittered."""
SPAWN_JITTER = 0.08
"""m, largest offset of a start from its cell centre (keeps starts >= 0.37 m apart)."""


def grid_equivalent(grid: int, grid_steps: int) -> tuple[float, float]:
    """(vision radius [m], time limit [s]) that match a G x G grid level with vision 1."""
    cell_area = ARENA_AREA / grid**2
    vision = math.sqrt(9 * cell_area / math.pi)
    time_limit = grid_steps * math.sqrt(cell_area) / robot.MAX_LINEAR_SPEED
    return vision, time_limit


@dataclasses.dataclass(frozen=True)
class PursuitConfig(RobotTaskConfig):
    n_predators: int = 5
    max_predators: int | None = None
    """Agent rows and predator slots are padded to this (None: n_predators)."""
    vision_radius: float = 0.428
    """m, how far a predator sees the prey and the other predators."""
    capture_radius: float | None = None
    """m. Stationary prey: a predator's centre this close has arrived (None: room for all
    predators on a ring, max(0.25, 0.12 N / 2 pi + 0.03)). Evading prey: contact, 0.14."""
    evade: bool = False
    prey_speed: float = 0.8
    """Evading prey's top speed as a fraction of the robots' 0.2 m/s."""
    prey_vision: float = 0.6
    """m, how far the evading prey sees predators."""
    action: actions.ActionConfig = actions.ActionConfig(decision_every=6)
    max_steps: int = 256

    @property
    def n_rows(self) -> int:
        return self.max_predators if self.max_predators is not None else self.n_predators

    def radius(self) -> float:
        if self.capture_radius is not None:
            return self.capture_radius
        if self.evade:
            return robot.ROBOT_DIAMETER + 0.03
        return max(0.25, 0.12 * self.n_predators / (2 * math.pi) + 0.03)

    def validate(self) -> None:
        if not 1 <= self.n_predators <= 16:
            raise ValueError(f"n_predators must be in [1, 16], got {self.n_predators}")
        if self.n_rows < self.n_predators:
            raise ValueError(
                f"max_predators ({self.max_predators}) must be >= n_predators ({self.n_predators})"
            )
        if self.vision_radius <= 0 or self.radius() <= 0:
            raise ValueError("vision_radius and capture_radius must be positive")
        if not 0 < self.prey_speed <= 1:
            raise ValueError(f"prey_speed is a fraction of top speed in (0, 1], got {self.prey_speed}")
        if self.n_predators + 1 > SPAWN_GRID[0] * SPAWN_GRID[1]:
            raise ValueError("too many robots for the spawn grid")


def preset(n_predators: int, evade: bool = False, **overrides) -> PursuitConfig:
    """The named levels: pursuit-5 matches the 10x10 grid, pursuit-10 the 20x20 grid; other N
    interpolate the vision radius on the same area rule (grid side = 2N)."""
    grid = {5: 10, 10: 20}.get(n_predators, 2 * n_predators)
    vision, _ = grid_equivalent(grid, 1)
    fields = {"n_predators": n_predators, "vision_radius": round(vision, 3), "evade": evade}
    fields.update(overrides)
    return PursuitConfig(**fields)


@struct.dataclass
class PursuitRule:
    prey: jax.Array
    """[2] prey position (stationary prey; for an evading prey, updated from the physics)."""
    arrived: jax.Array
    """[n_rows] bool, predator has reached the prey (padding rows False)."""
    captured: jax.Array
    """[] bool (evading prey)."""


class Pursuit(RobotTask):
    """See the module docstring."""

    def __init__(self, cfg: PursuitConfig, name: str | None = None):
        cfg.validate()
        self.cfg = cfg
        scene_cfg = scene_lib.SceneConfig(
            arena="pursuit",
            n_blue=cfg.n_predators,
            n_red=1 if cfg.evade else 0,
            ball=False,
            **cfg.scene_physics(),
        )
        rows = np.full(cfg.n_rows, -1, np.int32)
        rows[: cfg.n_predators] = np.arange(cfg.n_predators)
        self.n_predators = cfg.n_predators
        self.capture_radius = cfg.radius()
        self._real = jnp.asarray(rows >= 0)
        default = f"pursuit-{'evade-' if cfg.evade else ''}{cfg.n_predators}"
        super().__init__(name or default, cfg, scene_cfg, rows)

    def extra_metrics(self):
        return ("n_arrived", "captured", "first_arrival")

    def sample_world(self, key):
        c = self.cfg
        k1, k2, k3 = jax.random.split(key, 3)
        nx, ny = SPAWN_GRID
        x0, x1, y0, y1 = robot.ARENA_BOUNDS
        cx = x0 + (jnp.arange(nx) + 0.5) * (x1 - x0) / nx
        cy = y0 + (jnp.arange(ny) + 0.5) * (y1 - y0) / ny
        centres = jnp.stack(jnp.meshgrid(cx, cy, indexing="ij"), -1).reshape(-1, 2)
        cells = jax.random.permutation(k1, centres.shape[0])[: c.n_predators + 1]
        pts = centres[cells] + jax.random.uniform(
            k2, (c.n_predators + 1, 2), minval=-SPAWN_JITTER, maxval=SPAWN_JITTER
        )
        yaw = jax.random.uniform(k3, (c.n_predators + 1,), minval=-jnp.pi, maxval=jnp.pi)
        prey = pts[-1]
        poses = jnp.concatenate([pts, yaw[:, None]], axis=1)
        if not c.evade:
            poses = poses[:-1]
        return poses, None, prey

    def initial_rule(self, poses, ball, prey):
        if self.cfg.evade:
            prey = poses[self.n_predators, :2]
        elif prey is None:
            raise ValueError(f"{self.name}: a stationary prey needs its position (prey=(x, y))")
        return PursuitRule(prey=prey, arrived=jnp.zeros(self.cfg.n_rows, bool), captured=jnp.zeros((), bool))

    def agent_alive(self, rule):
        return self._real

    def _prey_pos(self, ps, rule):
        if self.cfg.evade:
            return self.physics.robot_poses(ps)[self.n_predators, :2]
        return rule.prey

    def scripted_wheels(self, ps: PhysicsState, rule: PursuitRule, key):
        wheels = jnp.zeros((self.n_robots, 2))
        if not self.cfg.evade:
            return wheels
        poses = self.physics.robot_poses(ps)
        prey = poses[self.n_predators]
        preds = poses[: self.n_predators, :2]
        away = prey[:2] - preds
        dist = jnp.linalg.norm(away, axis=1, keepdims=True)
        seen = dist < self.cfg.prey_vision
        push = jnp.sum(jnp.where(seen, away / jnp.maximum(dist, 1e-3) ** 2, 0.0), axis=0)
        # Walls repel too, so the prey is not cornered by its own flight.
        x0, x1, y0, y1 = robot.ARENA_BOUNDS
        wall = 0.05 * jnp.array(
            [
                1 / jnp.maximum(prey[0] - x0, 0.05) ** 2 - 1 / jnp.maximum(x1 - prey[0], 0.05) ** 2,
                1 / jnp.maximum(prey[1] - y0, 0.05) ** 2 - 1 / jnp.maximum(y1 - prey[1], 0.05) ** 2,
            ]
        )
        flee = push + jnp.where(jnp.any(seen), wall, 0.0)
        norm = jnp.linalg.norm(flee)
        target = prey[:2] + 0.3 * flee / jnp.maximum(norm, 1e-6)
        target = jnp.where(norm > 1e-6, target, prey[:2])
        w = controllers.goto(prey[None], target[None], self.cfg.prey_speed)
        return wheels.at[self.n_predators].set(w[0])

    def learner_wheels(self, rule: PursuitRule, cmd):
        # Arrived predators stop and stay.
        return jnp.where(rule.arrived[:, None], 0.0, cmd)

    def control_rules(self, ps: PhysicsState, rule: PursuitRule, key):
        poses = self.physics.robot_poses(ps)
        prey = self._prey_pos(ps, rule)
        d = jnp.linalg.norm(poses[: self.n_predators, :2] - prey, axis=1)
        reach = jnp.zeros(self.cfg.n_rows, bool).at[: self.n_predators].set(d <= self.capture_radius)
        if self.cfg.evade:
            captured = rule.captured | jnp.any(reach)
            arrived = rule.arrived | (reach & captured)
            done = captured
        else:
            arrived = rule.arrived | reach
            captured = rule.captured
            done = jnp.sum(arrived) >= self.n_predators
        new = rule.replace(prey=prey, arrived=arrived, captured=captured)
        return new, done, done

    def reward(self, before, after, terminated, truncated, success):
        searching = ~after.arrived & self._real
        if self.cfg.evade:
            searching = searching & ~after.captured
        return -STEP_PENALTY * searching.astype(jnp.float32)

    def update_metrics(self, m, before, after, terminated, truncated, success):
        # Decision step of the first arrival (0 while nobody has arrived).
        first = jnp.where(
            jnp.any(after.arrived) & (m["first_arrival"] == 0), m["steps_taken"], m["first_arrival"]
        )
        return {
            "n_arrived": jnp.sum(after.arrived).astype(jnp.float32),
            "captured": after.captured.astype(jnp.float32),
            "first_arrival": first,
        }

    def observe(self, ps: PhysicsState, task: robot_task.RobotTaskState, alive, t):
        c = self.cfg
        rule: PursuitRule = task.rule
        poses = self.physics.robot_poses(ps)
        vels = self.physics.robot_velocities(ps)
        rows = jnp.asarray(self.agent_robot)
        me = poses[jnp.maximum(rows, 0)]
        ego = robot_task.ego_state(me, vels[jnp.maximum(rows, 0)], task.last_wheels)
        x0, x1, y0, y1 = robot.ARENA_BOUNDS
        walls = jnp.stack([me[:, 0] - x0, x1 - me[:, 0], me[:, 1] - y0, y1 - me[:, 1]], axis=1)
        prey = self._prey_pos(ps, rule)
        p_rel = robot_task.to_frame(me, prey[None])[:, 0]
        p_dist = jnp.linalg.norm(p_rel, axis=1, keepdims=True)
        vis = (p_dist <= c.vision_radius).astype(jnp.float32)
        prey_obs = jnp.concatenate([p_rel, p_dist, jnp.ones_like(p_dist)], axis=1) * vis
        pred_idx = jnp.arange(self.n_predators, dtype=jnp.int32)
        arrived_feat = rule.arrived[: self.n_predators, None].astype(jnp.float32)
        mates = (
            robot_task.others_slots(
                poses,
                vels,
                rows,
                pred_idx,
                jnp.ones(self.n_predators, bool),
                c.n_rows - 1,
                c.vision_radius,
                extra=arrived_feat,
            )
            if c.n_rows > 1
            else jnp.zeros((self.n_agents, 0))
        )
        time = jnp.full((self.n_agents, 1), t / self.max_steps, jnp.float32)
        obs = jnp.concatenate(
            [ego, walls, rule.arrived[:, None].astype(jnp.float32), prey_obs, mates, time], axis=1
        )
        return obs * alive[:, None]

    def prey_position(self, state) -> jax.Array:
        """[2] where the prey is."""
        return self._prey_pos(state.physics, state.task.rule)

    def render_overlays(self, state) -> dict[str, jax.Array]:
        """The prey [2] and the predators' vision radius [] (m), drawn by the video."""
        return {
            "prey": self.prey_position(state),
            "vision_radius": jnp.asarray(self.config.vision_radius, jnp.float32),
        }

    # --- the scripted search heuristic, the sanity baseline -----------------------------------
    def scripted_action(self, state) -> jax.Array:
        """Lane sweep: predators sweep horizontal lanes end to end at top speed, each pass moving two
        lanes on, so that together they cover the arena within a few passes; a predator that sees the
        prey goes to it, one that sees an arrived predator (the prey is near it) goes there. Uses only
        what each predator could see, plus its own index and the clock."""
        c = self.cfg
        poses = self.physics.robot_poses(state.physics)[: self.n_predators]
        rule: PursuitRule = state.task.rule
        prey = self._prey_pos(state.physics, rule)
        n = self.n_predators
        x0, x1, y0, y1 = robot.ARENA_BOUNDS
        idx = jnp.arange(n)
        pass_time = (x1 - x0 - 0.3) / robot.MAX_LINEAR_SPEED
        tsec = state.t * c.action.decision_every * robot.CONTROL_DT
        passes = jnp.floor(tsec / pass_time).astype(jnp.int32)
        lane = (idx + 2 * passes) % n
        lane_y = y0 + (lane + 0.5) * (y1 - y0) / n
        sweep_x = jnp.where((idx + passes) % 2 == 0, x1 - 0.15, x0 + 0.15)
        target = jnp.stack([sweep_x, lane_y], axis=1)
        sees_prey = jnp.linalg.norm(poses[:, :2] - prey, axis=1) <= c.vision_radius
        arrived = rule.arrived[:n]
        d_pp = jnp.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
        sees_arrived = (d_pp <= c.vision_radius) & arrived[None, :]
        nearest_arrived = jnp.argmin(jnp.where(sees_arrived, d_pp, jnp.inf), axis=1)
        target = jnp.where(jnp.any(sees_arrived, axis=1)[:, None], poses[nearest_arrived, :2], target)
        target = jnp.where(sees_prey[:, None], prey[None], target)
        wheels = controllers.goto(poses, target, 1.0)
        full = jnp.zeros((self.n_agents, 2)).at[:n].set(wheels)
        return wheels_to_action(c.action, full)
