"""What every robot task shares: the scene, the action path, the 30 Hz control loop, feasibility.

A decision step of a robot task runs `decision_every` control steps of 0.033 s. In each one the
scripted robots choose their wheel commands, the learners' commands are the held decision, the
Robotarium's three checks read the commanded (pre-clip) wheels and the current poses, the wheels
are clipped per wheel to +-12.5 rad/s, MJX advances the physics, and the task's rules look at the
new world. Once the rules end the episode, the remaining control steps of the hold change nothing.

Subclasses (soccer, pursuit) provide the rules through the hooks at the bottom of `RobotTask`.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from magic_mj import actions, feasibility, robot
from magic_mj import config as config_lib
from magic_mj import randomize as dr_lib
from magic_mj import scene as scene_lib
from magic_mj.physics import Physics, PhysicsState
from magic_mj.robotarium import barrier as barrier_lib
from magic_mj.robotarium import safety
from magic_mj.tasks.base import Env, EnvState

FEASIBILITY_KEYS = ("boundary", "collision", "wheel_limit")
BASE_METRICS = (
    "success",
    "steps_taken",
    "return",
    "control_steps",
    "invalid_actions",
    *(f"feas/{k}_steps" for k in (*FEASIBILITY_KEYS, "any")),
    *(f"feas/{k}_count" for k in FEASIBILITY_KEYS),
)
"""Metrics of every robot task. `feas/<check>_steps`: control steps in which a learner robot
violated the check; `feas/<check>_count`: the error counts of every robot as the default
Robotarium release (`feasibility.DEFAULT_PROFILE`, V2.0.0) counts them: control steps with a robot
outside the boundary, colliding pairs summed over control steps (an isolated pair counts once per
step), control steps with a wheel command over the limit."""


@struct.dataclass
class RobotTaskState:
    rule: Any
    """The task's rule state (pytree)."""
    last_wheels: jax.Array
    """[n_agents, 2] the clipped wheel speeds the learners' robots got last control step."""
    dr: dict[str, jax.Array]
    """This episode's domain-randomization factors (`randomize.sample_scales`; empty when off)."""
    pending: jax.Array
    """[max(latency, 1), n_agents, 2] commands on their way to the motors (unused at latency 0)."""


@dataclasses.dataclass(frozen=True)
class RobotTaskConfig:
    """Settings every robot task has. Subclass configs add their own fields."""

    fidelity: scene_lib.Fidelity = "planar"
    action: actions.ActionConfig = actions.ActionConfig()
    max_steps: int = 200
    """Decision steps before truncation."""
    substeps: int | None = None
    """Physics substeps per control step (None: the scene's default for the fidelity)."""
    solver_iterations: int | None = None
    """Newton iterations per physics step (None: `scene.DEFAULT_SOLVER` for the fidelity)."""
    solver_ls_iterations: int | None = None
    """Line-search iterations per Newton iteration (None: `scene.DEFAULT_SOLVER`)."""
    params: robot.PhysicalParams = robot.PhysicalParams()
    randomize: dr_lib.DomainRandomization = dr_lib.DomainRandomization()
    """Domain randomization, noise and latency (all off by default)."""
    safety_filter: Literal["none", "cbf", "cbf-scripted"] = "none"
    """"cbf": every robot's commanded wheels pass the Robotarium's unicycle barrier certificate
    (`magic_mj.robotarium.barrier`, settings `barrier`) each control step, before the Robotarium's
    checks, the clip and the physics, as a Robotarium script filters its commands.
    "cbf-scripted": only the task's scripted robots (soccer's defenders) are filtered, and they
    take the whole of each constraint they share with a learner (the learners' commands are taken
    as given and reach the motors and the checks unfiltered), so a collision left is one the
    learners drive into."""
    barrier: barrier_lib.BarrierConfig = barrier_lib.BarrierConfig()

    def __post_init__(self) -> None:
        # Every field typed as annotated, then the checks every robot task shares, then the
        # task's own (`validate`): an invalid config cannot be built.
        config_lib.check_fields(self)
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.substeps is not None and self.substeps < 1:
            raise ValueError(f"substeps must be >= 1 or None, got {self.substeps}")
        for name in ("solver_iterations", "solver_ls_iterations"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1 or None, got {getattr(self, name)}")
        if self.randomize.dr_wheel_radius > 0 and self.fidelity != "planar":
            raise ValueError("dr_wheel_radius is only modelled in the planar fidelity")
        self.validate()

    def validate(self) -> None:
        """The task's own checks (subclass configs override it); run by `__post_init__`."""

    def scene_physics(self) -> dict[str, Any]:
        """The SceneConfig fields every robot task passes through (fidelity, substeps, solver, params)."""
        return dict(fidelity=self.fidelity, substeps=self.substeps, solver_iterations=self.solver_iterations,
                    solver_ls_iterations=self.solver_ls_iterations, params=self.params)  # fmt: skip


class RobotTask(Env, abc.ABC):
    """An `Env` over an MJX robot scene. See the module docstring for the control loop."""

    def __init__(
        self, name: str, cfg: RobotTaskConfig, scene_cfg: scene_lib.SceneConfig, agent_robot: np.ndarray
    ):
        self.name = name
        self.config = cfg
        self.scene = scene_lib.build(scene_cfg)
        self.physics = Physics(self.scene)
        self.agent_robot = np.asarray(agent_robot, np.int32)
        """[n_agents] robot index driven by each agent row; -1 for padding rows."""
        self.n_agents = int(self.agent_robot.shape[0])
        self.action_spec = cfg.action.spec()
        self.max_steps = cfg.max_steps
        self.decision_every = cfg.action.decision_every
        self._learner_rows = np.flatnonzero(self.agent_robot >= 0)
        self._learner_robots = self.agent_robot[self._learner_rows]
        present = np.zeros(self.scene.n_robots, bool)
        present[self._learner_robots] = True
        self._safety = safety.wheel_filter(cfg.safety_filter, cfg.barrier, learners=present)
        self._is_learner_robot = jnp.asarray(present)
        self._row_robot = jnp.asarray(np.maximum(self.agent_robot, 0))
        self._row_valid = jnp.asarray(self.agent_robot >= 0, jnp.float32)[:, None]
        self.metric_names = BASE_METRICS + tuple(self.extra_metrics())
        self.obs_size = int(jax.eval_shape(self._reset, jax.random.key(0)).obs.shape[-1])

    # --- the Env interface ------------------------------------------------------------------
    def _reset(self, key: jax.Array) -> EnvState:
        key, k_world = jax.random.split(key)
        poses, ball, prey = self.sample_world(k_world)
        return self._initial_state(key, poses, ball, prey)

    def place(self, key: jax.Array, poses, ball=None, prey=None) -> EnvState:
        """An episode's first state with the world set by hand: robot `poses` [n_robots, 3],
        the ball's (x, y) (soccer) and the prey's (x, y) (pursuit with a stationary prey)."""
        poses = jnp.asarray(poses, jnp.float32)
        if poses.shape != (self.n_robots, 3):
            raise ValueError(f"{self.name}: poses must have shape ({self.n_robots}, 3), got {poses.shape}")
        ball = None if ball is None else jnp.asarray(ball, jnp.float32)
        prey = None if prey is None else jnp.asarray(prey, jnp.float32)
        return self._initial_state(key, poses, ball, prey)

    def _initial_state(self, key, poses, ball, prey) -> EnvState:
        ps = self.physics.make_state(poses, ball)
        rule = self.initial_rule(poses, ball, prey)
        dr = self.config.randomize
        key, k_dr, k_obs = jax.random.split(key, 3)
        scales = dr_lib.sample_scales(dr, k_dr, self.n_robots) if dr.dynamics_active else {}
        task = RobotTaskState(
            rule=rule,
            last_wheels=jnp.zeros((self.n_agents, 2)),
            dr=scales,
            # At least one slot: checkpoints cannot store zero-size arrays (unused without latency).
            pending=jnp.zeros((max(int(dr.latency), 1), self.n_agents, 2)),
        )
        metrics = {k: jnp.zeros((), jnp.float32) for k in self.metric_names}
        alive = self.agent_alive(rule)
        return EnvState(
            physics=ps,
            task=task,
            obs=self._noisy_obs(self.observe(ps, task, alive, jnp.zeros((), jnp.int32)), alive, k_obs),
            alive=alive,
            reward=jnp.zeros(self.n_agents),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            t=jnp.zeros((), jnp.int32),
            key=key,
            metrics=metrics,
        )

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        return self.step_with_trace(state, action)[0]

    def step_with_trace(self, state: EnvState, action: jax.Array) -> tuple[EnvState, jax.Array]:
        """`step`, also returning qpos after each control step [decision_every, nq] (for video)."""
        cmd, bad = actions.wheel_commands(self.config.action, action)
        key, k_steps, k_obs = jax.random.split(state.key, 3)
        rule0 = state.task.rule
        dr = self.config.randomize
        model = self.physics.randomized_model(state.task.dr) if dr.dynamics_active else None

        def control_step(carry, k):
            ps, task, ended, success, feas_steps, feas_count = carry
            k_script, k_noise = jax.random.split(k)
            poses = self.physics.robot_poses(ps)
            wheels = self.scripted_wheels(ps, task.rule, k_script)
            learner_cmd = self.learner_wheels(task.rule, cmd)
            pending = task.pending
            if dr.latency:
                # Commands reach the motors `latency` control steps after they are issued.
                learner_cmd, pending = pending[0], jnp.concatenate([pending[1:], learner_cmd[None]], axis=0)
            wheels = wheels.at[self._learner_robots].set(learner_cmd[self._learner_rows])
            wheels = self._safety(poses, wheels)
            checks = feasibility.check(poses, wheels)
            counts = feasibility.step_counts(poses, wheels)
            if dr.actuation_noise > 0:
                noise = dr.actuation_noise * robot.MAX_WHEEL_SPEED * jax.random.normal(k_noise, wheels.shape)
                wheels = wheels + noise * self._is_learner_robot[:, None]
            clipped = robot.clip_wheels(wheels)
            new_ps = self.physics.step(ps, clipped, model)
            new_rule, term_now, succ_now = self.control_rules(new_ps, task.rule, k_script)
            new_task = task.replace(
                rule=new_rule, last_wheels=clipped[self._row_robot] * self._row_valid, pending=pending
            )
            # Once the rules have ended the episode the rest of the hold is frozen.
            keep = ended
            ps = jax.tree.map(lambda a, b: jnp.where(keep, a, b), ps, new_ps)
            task = jax.tree.map(lambda a, b: jnp.where(keep, a, b), task, new_task)
            live = ~keep
            learner_viol = {k2: jnp.any(v & self._is_learner_robot) for k2, v in checks.items()}
            learner_viol["any"] = (
                learner_viol["boundary"] | learner_viol["collision"] | learner_viol["wheel_limit"]
            )
            feas_steps = {k2: feas_steps[k2] + live * learner_viol[k2] for k2 in feas_steps}
            feas_count = {k2: feas_count[k2] + live * counts[k2] for k2 in feas_count}
            success = jnp.where(keep, success, succ_now)
            ended = ended | term_now
            return (ps, task, ended, success, feas_steps, feas_count), (live, ps.qpos)

        zeros = {k: jnp.zeros((), jnp.float32) for k in (*FEASIBILITY_KEYS, "any")}
        zc = {k: jnp.zeros((), jnp.float32) for k in FEASIBILITY_KEYS}
        init = (state.physics, state.task, jnp.zeros((), bool), jnp.zeros((), bool), zeros, zc)
        keys = jax.random.split(k_steps, self.decision_every)
        (ps, task, terminated, success, feas_steps, feas_count), (live, qpos_trace) = jax.lax.scan(
            control_step, init, keys
        )
        t = state.t + 1
        truncated = (t >= self.max_steps) & ~terminated
        alive_before = state.alive
        reward = self.reward(rule0, task.rule, terminated, truncated, success) * alive_before
        task = task.replace(rule=self.end_of_decision(task.rule))
        alive = self.agent_alive(task.rule)
        done = terminated | truncated
        m = self._base_metrics(state, reward, live, bad, feas_steps, feas_count, success & done)
        m.update(self.update_metrics(m, rule0, task.rule, terminated, truncated, success))
        new = EnvState(
            physics=ps,
            task=task,
            obs=self._noisy_obs(self.observe(ps, task, alive, t), alive, k_obs),
            alive=alive,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            t=t,
            key=key,
            metrics=m,
        )
        return new, qpos_trace

    def _base_metrics(
        self, state, reward, live, bad, feas_steps, feas_count, success
    ) -> dict[str, jax.Array]:
        """The metrics every robot task keeps, after one decision step: reward [n_agents], live
        [decision_every] control steps run, bad [n_agents] invalid actions, success [] at the end."""
        m = dict(state.metrics)
        m["return"] = m["return"] + jnp.sum(reward) / jnp.maximum(jnp.sum(state.alive), 1)
        m["steps_taken"] = (state.t + 1).astype(jnp.float32)
        m["control_steps"] = m["control_steps"] + jnp.sum(live)
        m["invalid_actions"] = m["invalid_actions"] + jnp.sum(bad & state.alive)
        for k in feas_steps:
            m[f"feas/{k}_steps"] = m[f"feas/{k}_steps"] + feas_steps[k]
        for k in feas_count:
            m[f"feas/{k}_count"] = m[f"feas/{k}_count"] + feas_count[k]
        m["success"] = success.astype(jnp.float32)
        return m

    def _noisy_obs(self, obs, alive, key):
        sigma = self.config.randomize.obs_noise
        if sigma <= 0:
            return obs
        return obs + sigma * jax.random.normal(key, obs.shape) * alive[:, None]

    # --- public helpers -----------------------------------------------------------------------
    @property
    def cfg(self) -> RobotTaskConfig:
        """Old name of `config` (every task names its config `config`)."""
        return self.config

    @cfg.setter
    def cfg(self, value: RobotTaskConfig) -> None:
        self.config = value

    def robot_poses(self, state: EnvState) -> jax.Array:
        """[n_robots, 3] (x, y, yaw) of every robot in the scene, blue team first."""
        return self.physics.robot_poses(state.physics)

    @property
    def n_robots(self) -> int:
        return self.scene.n_robots

    # --- hooks for subclasses -----------------------------------------------------------------
    def extra_metrics(self) -> tuple[str, ...]:
        return ()

    @abc.abstractmethod
    def sample_world(self, key) -> tuple[jax.Array, jax.Array | None, jax.Array | None]:
        """-> (robot poses [n_robots, 3], ball (x, y) or None, prey (x, y) or None)."""

    @abc.abstractmethod
    def initial_rule(self, poses, ball, prey) -> Any:
        """The rule state at an episode's start in this world."""

    @abc.abstractmethod
    def scripted_wheels(self, ps: PhysicsState, rule, key) -> jax.Array:
        """Commanded wheel speeds [n_robots, 2] of the scripted robots (learner rows ignored)."""

    def learner_wheels(self, rule, cmd: jax.Array) -> jax.Array:
        """The learners' commanded wheels [n_agents, 2] this control step (default: the decision)."""
        return cmd

    @abc.abstractmethod
    def control_rules(self, ps: PhysicsState, rule, key) -> tuple[Any, jax.Array, jax.Array]:
        """After each control step: -> (rule state, terminated now [], success []) ."""

    @abc.abstractmethod
    def reward(self, rule_before, rule_after, terminated, truncated, success) -> jax.Array:
        """[n_agents] reward of one decision step (terminated / truncated: this step ends the
        episode by the task's rules / by the time limit)."""

    def end_of_decision(self, rule):
        return rule

    @abc.abstractmethod
    def agent_alive(self, rule) -> jax.Array:
        """[n_agents] bool."""

    @abc.abstractmethod
    def observe(self, ps: PhysicsState, task: RobotTaskState, alive: jax.Array, t: jax.Array) -> jax.Array:
        """[n_agents, obs_size]; t is the decision step count of the episode."""

    def update_metrics(
        self, m, rule_before, rule_after, terminated, truncated, success
    ) -> dict[str, jax.Array]:
        return {}


# --- observation helpers shared by the tasks ---------------------------------------------------


def to_frame(poses: jax.Array, points: jax.Array) -> jax.Array:
    """Express world points in each robot's frame.

    poses: [n, 3]; points: [n, m, 2] (or [m, 2], broadcast) -> [n, m, 2] (forward, left) in m.
    """
    points = jnp.broadcast_to(points, (poses.shape[0], *points.shape[-2:]))
    rel = points - poses[:, None, :2]
    c, s = jnp.cos(poses[:, 2])[:, None], jnp.sin(poses[:, 2])[:, None]
    return jnp.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], axis=-1)


def rotate_to_frame(poses: jax.Array, vectors: jax.Array) -> jax.Array:
    """Rotate world vectors [n, m, 2] (or [m, 2]) into each robot's frame -> [n, m, 2]."""
    vectors = jnp.broadcast_to(vectors, (poses.shape[0], *vectors.shape[-2:]))
    c, s = jnp.cos(poses[:, 2])[:, None], jnp.sin(poses[:, 2])[:, None]
    return jnp.stack(
        [c * vectors[..., 0] + s * vectors[..., 1], -s * vectors[..., 0] + c * vectors[..., 1]], axis=-1
    )


def ego_state(poses: jax.Array, vels: jax.Array, last_wheels: jax.Array) -> jax.Array:
    """[n, 9] own pose (x, y, cos, sin), body-frame velocity (forward, left, yaw rate) and the last
    wheel speeds as fractions of the limit."""
    body_v = rotate_to_frame(poses, vels[:, None, :2])[:, 0]
    return jnp.concatenate(
        [
            poses[:, :2],
            jnp.cos(poses[:, 2:3]),
            jnp.sin(poses[:, 2:3]),
            body_v / robot.MAX_LINEAR_SPEED,
            vels[:, 2:3] / robot.MAX_TURN_RATE,
            last_wheels / robot.MAX_WHEEL_SPEED,
        ],
        axis=1,
    )


def others_slots(
    poses: jax.Array,
    vels: jax.Array,
    self_idx: jax.Array,
    other_idx: jax.Array,
    other_present: jax.Array,
    n_slots: int,
    vision_radius: float | None,
    extra: jax.Array | None = None,
) -> jax.Array:
    """Per observer, the other robots of a group in its frame, nearest first, padded to n_slots.

    poses, vels: [n_robots, 3] of the whole scene; self_idx: [n_obs] robot index of each observer
    (-1: padding observer, gets zeros); other_idx: [n_other] robot indices of the group (-1:
    absent); other_present: [n_other] bool; extra: [n_other, e] per-robot features appended.
    Each slot: (forward, left) position, (cos, sin) relative heading, (forward, left) velocity
    relative to the observer's, extra, and a flag that the slot holds a visible robot.
    Returns [n_obs, n_slots * slot_size]. Sorting by distance makes the observation the same
    function of the world for every observer: permuting robots permutes observations.
    """
    n_obs = self_idx.shape[0]
    me = poses[jnp.maximum(self_idx, 0)]
    my_v = vels[jnp.maximum(self_idx, 0)]
    them = poses[jnp.maximum(other_idx, 0)]
    their_v = vels[jnp.maximum(other_idx, 0)]
    rel_pos = to_frame(me, them[:, :2])  # [n_obs, n_other, 2]
    rel_head = them[None, :, 2] - me[:, None, 2]
    rel_vel = rotate_to_frame(me, their_v[None, :, :2] - my_v[:, None, :2])
    dist = jnp.linalg.norm(rel_pos, axis=-1)
    valid = other_present[None, :] & (other_idx[None, :] != self_idx[:, None]) & (self_idx[:, None] >= 0)
    if vision_radius is not None:
        valid = valid & (dist <= vision_radius)
    feats = [
        rel_pos,
        jnp.cos(rel_head)[..., None],
        jnp.sin(rel_head)[..., None],
        rel_vel / robot.MAX_LINEAR_SPEED,
    ]
    if extra is not None:
        feats.append(jnp.broadcast_to(extra[None], (n_obs, *extra.shape)))
    feats.append(jnp.ones_like(dist)[..., None])
    slot = jnp.concatenate(feats, axis=-1) * valid[..., None]
    order = jnp.argsort(jnp.where(valid, dist, jnp.inf), axis=1)
    slot = jnp.take_along_axis(slot, order[..., None], axis=1)
    n_other = other_idx.shape[0]
    if n_other < n_slots:
        slot = jnp.pad(slot, ((0, 0), (0, n_slots - n_other), (0, 0)))
    else:
        slot = slot[:, :n_slots]
    return slot.reshape(n_obs, -1)
