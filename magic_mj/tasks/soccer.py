"""Soccer: the Robotarium 3-vs-2 demonstration of the MAGIC thesis as a task with real dynamics.

Modelled on Google Research Football's `academy_3_vs_1_with_keeper`, the scenario MAGIC trains on
(shared/research/magic.md section 3.3): the learning attackers (blue) attack the goal at +x against
scripted defenders (red: a goalkeeper and field defenders), with the sparse scoring reward only.

Rules (each checked after every 0.033 s control step):
- goal: the whole ball is past the goal line at +x between the posts -> terminated, success,
  +1 to every attacker;
- possession lost: a defender touches the ball (hull within `touch_margin` of it) while no
  attacker does, for `possession_time` consecutive control steps -> terminated, failure (GRF ends
  on a change of possession);
- ball stuck: the ball moves slower than `stuck_speed` with no attacker touching it for
  `stuck_time` control steps -> terminated, failure (GRF ends when the ball is out of play);
- own goal: the ball enters the attackers' own goal -> terminated, failure;
- time limit: `max_steps` decisions -> truncated.

Observation of each attacker (all positions and velocities in its own frame, metres and m/s
scaled by the top speed; slots padded to the largest team sizes so that one policy runs on every
variant):

| part | size | content |
|------|------|---------|
| ego | 9 | x, y (world), cos/sin heading, forward/left speed / v_max, yaw rate / w_max, last left/right wheel / 12.5 |
| ball | 6 | forward, left position; forward, left velocity relative to the robot / v_max; distance; visible |
| teammates | 7 x (max_attackers - 1) | position, cos/sin relative heading, relative velocity / v_max, visible; nearest first |
| opponents | 7 x max_defenders | same, nearest first |
| goals | 8 | target goal centre, its left post, its right post, own goal centre |
| time | 1 | fraction of the time limit used |

Invisible or absent entities (beyond `vision_radius`, padding) are zeros with a 0 flag.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from magic_mj import controllers, feasibility, robot
from magic_mj import scene as scene_lib
from magic_mj.physics import PhysicsState
from magic_mj.tasks import robot_task
from magic_mj.tasks.robot_task import RobotTask, RobotTaskConfig

OUTCOMES = ("none", "goal", "possession_lost", "stuck", "own_goal")
SHAPING_TERMS = (
    "ball_progress",
    "ball_proximity",
    "possession",
    "collision_penalty",
    "boundary_penalty",
    "progress_refund",
)
"""Optional named shaping rewards (off by default, each logged as `reward/<name>`):
ball_progress: metres the ball moved towards the target goal this decision;
ball_proximity: metres the nearest attacker closed on the ball this decision;
possession: 1 while an attacker touches the ball at the end of the decision;
collision_penalty: minus the fraction of this decision's control steps in which an attacker failed
the Robotarium's collision check (offset centres within 0.135 m of any robot's);
boundary_penalty: the same for the boundary check (an attacker's centre outside the arena);
progress_refund: at an episode's end without a goal (possession lost, ball stuck, own goal or the
time limit), minus the metres the ball moved towards the target goal over the whole episode. At
ball_progress's scale it makes that term a loan repaid unless the attackers score: the episode's
ball_progress return then nets to 0 on every end but a goal (shaping by a potential that is 0 at
the end, Ng et al. 1999), so pushing the ball up to the keeper and losing it there earns nothing.
The penalties read the poses after each control step, the Robotarium's checks the poses before it:
the same sequence of poses, one step apart."""


START_TRIES = 64
"""Draws `SoccerConfig.start_spacing` tries before it keeps the best-spaced one."""


@dataclasses.dataclass(frozen=True)
class SoccerConfig(RobotTaskConfig):
    n_attackers: int = 3
    n_defenders: int = 2
    """The first defender is the goalkeeper; the others are field defenders."""
    max_attackers: int = 4
    """Agent rows and teammate slots are padded to this (the largest variant, 4v3)."""
    max_defenders: int = 3
    max_steps: int = 300
    """Decisions (at decision_every=3, 0.099 s each: 29.7 s)."""
    field_half_length: float = 1.5
    goal_width: float = 0.6
    defender_speed: float = 0.5
    """Difficulty knob: defenders' top speed as a fraction of the robots' 0.2 m/s."""
    defender_delay: int = 9
    """Difficulty knob: control steps of reaction delay (defenders see the ball where it was)."""
    possession_time: int = 15
    """Control steps a defender must keep the ball to itself to win it (0.5 s)."""
    touch_margin: float = 0.01
    """m between a hull and the ball that still counts as touching."""
    stuck_time: int = 90
    """Control steps (3 s) of a still, untouched ball that end the episode."""
    stuck_speed: float = 0.01
    """m/s below which the ball counts as still."""
    vision_radius: float | None = None
    """m; None: every learner sees everything (as in GRF)."""
    attacker_x: tuple[float, float] = (0.0, 0.5)
    """Spawn ranges (m). Attackers: x and y; the ball starts just in front of attacker 0."""
    attacker_y: tuple[float, float] = (-0.6, 0.6)
    defender_x: tuple[float, float] = (0.7, 1.1)
    defender_y: tuple[float, float] = (-0.4, 0.4)
    keeper_y: tuple[float, float] = (-0.1, 0.1)
    advance: float = 0.0
    """m; each episode the attackers, the ball and the field defenders start U(0, advance) further
    towards the goal (clipped at 0.3 m from its line): a start-position curriculum that puts goals
    within reach early in training. 0: the fixed spawn ranges above (evaluate with advance=0)."""
    start_spacing: float = 0.0
    """m; > 0: the start is redrawn (up to START_TRIES draws, else the best-spaced one) until every
    two robots' centres are at least this far apart, so that the Robotarium's initialization
    (which drives robots to their starts under a barrier keeping them ~0.25 m apart) reaches it.
    0: the spawn ranges above as they are (robots may start 0.16 m apart)."""
    shaping: tuple[tuple[str, float], ...] = ()
    """(term, scale) pairs from SHAPING_TERMS, e.g. (("ball_progress", 1.0),)."""

    def validate(self) -> None:
        if not 1 <= self.n_attackers <= self.max_attackers:
            raise ValueError(
                f"n_attackers must be in [1, max_attackers={self.max_attackers}], got {self.n_attackers}"
            )
        if not 0 <= self.n_defenders <= self.max_defenders:
            raise ValueError(
                f"n_defenders must be in [0, max_defenders={self.max_defenders}], got {self.n_defenders}"
            )
        if self.n_attackers + self.n_defenders > 20:
            raise ValueError("the real Robotarium runs at most 20 robots")
        if not 0 < self.defender_speed <= 1:
            raise ValueError(
                f"defender_speed is a fraction of top speed in (0, 1], got {self.defender_speed}"
            )
        if self.defender_delay < 0 or self.possession_time < 1 or self.stuck_time < 1:
            raise ValueError("defender_delay must be >= 0, possession_time and stuck_time >= 1")
        for name, _ in self.shaping:
            if name not in SHAPING_TERMS:
                raise ValueError(f"unknown shaping term {name!r}; choose from {SHAPING_TERMS}")
        if not 0 <= self.advance <= 0.5:
            raise ValueError(f"advance must be in [0, 0.5] m, got {self.advance}")
        if not 0 <= self.start_spacing <= 0.5:
            raise ValueError(f"start_spacing must be in [0, 0.5] m, got {self.start_spacing}")
        if self.vision_radius is not None and self.vision_radius <= 0:
            raise ValueError(f"vision_radius must be positive or None, got {self.vision_radius}")


@struct.dataclass
class SoccerRule:
    ball_hist: jax.Array
    """[defender_delay + 1, 2] recent ball positions, newest first (the defenders' perception)."""
    defender_touch: jax.Array
    """[] int32 consecutive control steps a defender has touched the ball."""
    still: jax.Array
    """[] int32 consecutive control steps the ball has been still and untouched by attackers."""
    outcome: jax.Array
    """[] int32 index into OUTCOMES."""
    touched: jax.Array
    """[] bool, an attacker has touched the ball this episode."""
    attacker_touch: jax.Array
    """[] bool, an attacker touches the ball now."""
    nearest_dist: jax.Array
    """[] float, distance from the nearest attacker to the ball now."""
    collision_steps: jax.Array
    """[] int32 control steps of the episode with an attacker in collision."""
    boundary_steps: jax.Array
    """[] int32 control steps of the episode with an attacker out of bounds."""
    ball_start_x: jax.Array
    """[] float, m: the ball's x at the episode's start."""


class Soccer(RobotTask):
    """N attackers (learners) against M scripted defenders. See the module docstring."""

    def __init__(self, cfg: SoccerConfig, name: str | None = None):
        cfg.validate()
        self.cfg = cfg
        scene_cfg = scene_lib.SceneConfig(
            arena="soccer",
            n_blue=cfg.n_attackers,
            n_red=cfg.n_defenders,
            ball=True,
            field_half_length=cfg.field_half_length,
            goal_width=cfg.goal_width,
            **cfg.scene_physics(),
        )
        rows = np.full(cfg.max_attackers, -1, np.int32)
        rows[: cfg.n_attackers] = np.arange(cfg.n_attackers)
        self.n_attackers, self.n_defenders = cfg.n_attackers, cfg.n_defenders
        self._att = np.arange(cfg.n_attackers)
        self._def = cfg.n_attackers + np.arange(cfg.n_defenders)
        self._goal_x = cfg.field_half_length
        self._touch_dist = robot.ROBOT_DIAMETER / 2 + cfg.params.ball_radius + cfg.touch_margin
        super().__init__(name or f"soccer-{cfg.n_attackers}v{cfg.n_defenders}", cfg, scene_cfg, rows)

    def extra_metrics(self):
        return (
            "possession_lost",
            "stuck",
            "own_goal",
            "timeout",
            "ball_touched",
            *(f"reward/{n}" for n, _ in self.cfg.shaping),
        )

    # --- world --------------------------------------------------------------------------------
    def sample_world(self, key):
        poses, ball = self._draw_world(key)
        if self.cfg.start_spacing <= 0:
            return poses, ball, None
        # Rejection sampling, jit-friendly: START_TRIES draws at once (the first is the draw above,
        # so a start that already keeps the spacing is unchanged), the first one that keeps it, or
        # else the best-spaced one.
        keys = jnp.stack([key] + [jax.random.fold_in(key, 1000 + i) for i in range(START_TRIES - 1)])
        all_poses, all_balls = jax.vmap(self._draw_world)(keys)
        xy = all_poses[:, :, :2]
        d = jnp.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1) + jnp.eye(self.n_robots) * 1e3
        gap = jnp.min(d, axis=(1, 2))
        ok = gap >= self.cfg.start_spacing
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(gap))
        return all_poses[pick], all_balls[pick], None

    def _draw_world(self, key):
        c = self.cfg
        k1, k2, k3, k4, k5 = jax.random.split(key, 5)
        na, nd = c.n_attackers, c.n_defenders
        # fold_in leaves the other draws (and so every advance=0 episode) as they were.
        shift = jax.random.uniform(jax.random.fold_in(key, 6), (), maxval=c.advance)
        ax = shift + jax.random.uniform(k1, (na,), minval=c.attacker_x[0], maxval=c.attacker_x[1])
        # Attackers in distinct lateral lanes so that they never spawn on top of each other.
        lanes = jnp.linspace(c.attacker_y[0], c.attacker_y[1], na + 1)
        perm = jax.random.permutation(k2, na)
        u = jax.random.uniform(k3, (na,), minval=0.2, maxval=0.8)
        ay = (lanes[:-1] + u * (lanes[1:] - lanes[:-1]))[perm]
        ayaw = jax.random.uniform(k4, (na,), minval=-0.4, maxval=0.4)
        att = jnp.stack([ax, ay, ayaw], axis=1)
        kd1, kd2, kd3 = jax.random.split(k5, 3)
        poses = [att]
        if nd:
            keeper = jnp.array([[self._goal_x - 0.1, 0.0, jnp.pi / 2]])
            keeper = keeper.at[0, 1].set(
                jax.random.uniform(kd1, (), minval=c.keeper_y[0], maxval=c.keeper_y[1])
            )
            poses.append(keeper)
        if nd > 1:
            nf = nd - 1
            dlanes = jnp.linspace(c.defender_y[0], c.defender_y[1], nf + 1)
            du = jax.random.uniform(kd2, (nf,), minval=0.2, maxval=0.8)
            dy = dlanes[:-1] + du * (dlanes[1:] - dlanes[:-1])
            dx = jax.random.uniform(kd3, (nf,), minval=c.defender_x[0], maxval=c.defender_x[1])
            dx = jnp.minimum(dx + shift, self._goal_x - 0.3)
            poses.append(jnp.stack([dx, dy, jnp.full((nf,), jnp.pi)], axis=1))
        poses = jnp.concatenate(poses, axis=0)
        reach = robot.ROBOT_DIAMETER / 2 + c.params.ball_radius + 0.005
        ball = att[0, :2] + reach * jnp.stack([jnp.cos(att[0, 2]), jnp.sin(att[0, 2])])
        return poses, ball

    def initial_rule(self, poses, ball, prey):
        att = poses[self._att]
        return SoccerRule(
            ball_hist=jnp.broadcast_to(ball, (self.cfg.defender_delay + 1, 2)),
            defender_touch=jnp.zeros((), jnp.int32),
            still=jnp.zeros((), jnp.int32),
            outcome=jnp.zeros((), jnp.int32),
            touched=jnp.zeros((), bool),
            attacker_touch=jnp.zeros((), bool),
            nearest_dist=jnp.min(jnp.linalg.norm(att[:, :2] - ball, axis=1)),
            collision_steps=jnp.zeros((), jnp.int32),
            boundary_steps=jnp.zeros((), jnp.int32),
            ball_start_x=jnp.asarray(ball[0], jnp.float32),
        )

    def agent_alive(self, rule):
        return jnp.asarray(self.agent_robot >= 0)

    # --- scripted defenders ------------------------------------------------------------------
    def scripted_wheels(self, ps: PhysicsState, rule: SoccerRule, key):
        poses = self.physics.robot_poses(ps)
        wheels = jnp.zeros((self.n_robots, 2))
        if not self.n_defenders:
            return wheels
        c = self.cfg
        ball = rule.ball_hist[-1]  # what the defenders perceive, defender_delay steps old
        gw = c.goal_width / 2
        goal = jnp.array([self._goal_x, 0.0])
        d_poses = poses[self._def]
        # Goalkeeper: stay on the goal line, track the ball's y; come out for a ball in the box.
        kp = d_poses[0]
        ky = jnp.clip(ball[1], -gw + 0.06, gw - 0.06)
        k_target = jnp.array([self._goal_x - 0.1, ky])
        near_box = (ball[0] > self._goal_x - 0.3) & (jnp.linalg.norm(ball - kp[:2]) < 0.15)
        k_target = jnp.where(near_box, ball, k_target)
        targets = [k_target]
        if self.n_defenders > 1:
            # Field defenders: hold a point between ball and goal, challenge a close ball.
            to_goal = goal - ball
            dist = jnp.linalg.norm(to_goal)
            unit = to_goal / jnp.maximum(dist, 1e-6)
            nf = self.n_defenders - 1
            lateral = (jnp.arange(nf) - (nf - 1) / 2) * 0.18
            normal = jnp.array([-unit[1], unit[0]])
            guard = ball + jnp.minimum(0.25, dist / 2) * unit
            guard = guard[None] + lateral[:, None] * normal[None]
            f_poses = d_poses[1:]
            close = jnp.linalg.norm(f_poses[:, :2] - ball, axis=1) < 0.2
            targets.append(jnp.where(close[:, None], ball[None], guard))
        targets = jnp.concatenate([t.reshape(-1, 2) for t in targets], axis=0)
        reverse = jnp.zeros(self.n_defenders, bool).at[0].set(True)
        fwd = controllers.goto(d_poses, targets, c.defender_speed)
        back = controllers.goto(d_poses, targets, c.defender_speed, allow_reverse=True)
        d_wheels = jnp.where(reverse[:, None], back, fwd)
        return wheels.at[self._def].set(d_wheels)

    # --- rules --------------------------------------------------------------------------------
    def _touching(self, poses, ball, idx):
        if len(idx) == 0:
            return jnp.zeros((), bool), jnp.asarray(jnp.inf)
        d = jnp.linalg.norm(poses[idx, :2] - ball, axis=1)
        return jnp.any(d <= self._touch_dist), jnp.min(d)

    def control_rules(self, ps: PhysicsState, rule: SoccerRule, key):
        c = self.cfg
        poses = self.physics.robot_poses(ps)
        ball = self.physics.ball_position(ps)
        speed = jnp.linalg.norm(self.physics.ball_velocity(ps))
        r = c.params.ball_radius
        in_mouth = jnp.abs(ball[1]) < c.goal_width / 2
        goal = (ball[0] > self._goal_x + r) & in_mouth
        own_goal = (ball[0] < -self._goal_x - r) & in_mouth
        att_touch, nearest = self._touching(poses, ball, self._att)
        def_touch, _ = self._touching(poses, ball, self._def)
        # Possession changes only when a defender has the ball to itself: a contested ball is not lost.
        defender_touch = jnp.where(def_touch & ~att_touch, rule.defender_touch + 1, 0)
        lost = defender_touch >= c.possession_time
        still = jnp.where((speed < c.stuck_speed) & ~att_touch, rule.still + 1, 0)
        stuck = still >= c.stuck_time
        outcome = jnp.select([goal, own_goal, lost, stuck], [1, 4, 2, 3], 0).astype(jnp.int32)
        hist = jnp.concatenate([ball[None], rule.ball_hist[:-1]], axis=0)
        collide = jnp.any(feasibility.collision_violations(poses)[self._att])
        out = jnp.any(feasibility.boundary_violations(poses)[self._att])
        new = SoccerRule(
            ball_hist=hist,
            defender_touch=defender_touch.astype(jnp.int32),
            still=still.astype(jnp.int32),
            outcome=outcome,
            touched=rule.touched | att_touch,
            attacker_touch=att_touch,
            nearest_dist=nearest,
            collision_steps=rule.collision_steps + collide.astype(jnp.int32),
            boundary_steps=rule.boundary_steps + out.astype(jnp.int32),
            ball_start_x=rule.ball_start_x,
        )
        return new, outcome > 0, goal

    def _shaping(self, before: SoccerRule, after: SoccerRule, terminated, truncated, success):
        ended_without_goal = (terminated | truncated) & ~success
        terms = {
            "ball_progress": after.ball_hist[0, 0] - before.ball_hist[0, 0],
            "ball_proximity": before.nearest_dist - after.nearest_dist,
            "possession": after.attacker_touch.astype(jnp.float32),
            "collision_penalty": -(after.collision_steps - before.collision_steps).astype(jnp.float32)
            / self.decision_every,
            "boundary_penalty": -(after.boundary_steps - before.boundary_steps).astype(jnp.float32)
            / self.decision_every,
            "progress_refund": -jnp.where(
                ended_without_goal, after.ball_hist[0, 0] - after.ball_start_x, 0.0
            ),
        }
        return {name: scale * terms[name] for name, scale in self.cfg.shaping}

    def reward(self, before, after, terminated, truncated, success):
        r = success.astype(jnp.float32)
        for v in self._shaping(before, after, terminated, truncated, success).values():
            r = r + v
        return jnp.full(self.n_agents, r)

    def update_metrics(self, m, before, after, terminated, truncated, success):
        out = {
            "possession_lost": (after.outcome == 2).astype(jnp.float32),
            "stuck": (after.outcome == 3).astype(jnp.float32),
            "own_goal": (after.outcome == 4).astype(jnp.float32),
            "timeout": truncated.astype(jnp.float32),
            "ball_touched": after.touched.astype(jnp.float32),
        }
        for name, v in self._shaping(before, after, terminated, truncated, success).items():
            out[f"reward/{name}"] = m[f"reward/{name}"] + v
        return out

    # --- observations ---------------------------------------------------------------------------
    def observe(self, ps: PhysicsState, task: robot_task.RobotTaskState, alive, t):
        c = self.cfg
        poses = self.physics.robot_poses(ps)
        vels = self.physics.robot_velocities(ps)
        rows = jnp.asarray(self.agent_robot)
        safe = jnp.maximum(rows, 0)
        me, my_v = poses[safe], vels[safe]
        ego = robot_task.ego_state(me, my_v, task.last_wheels)
        ball = self.physics.ball_position(ps)
        ball_v = self.physics.ball_velocity(ps)
        b_rel = robot_task.to_frame(me, ball[None])[:, 0]
        b_vel = robot_task.rotate_to_frame(me, (ball_v[None] - my_v[:, :2])[:, None])[:, 0]
        b_dist = jnp.linalg.norm(b_rel, axis=1, keepdims=True)
        b_vis = (
            jnp.ones_like(b_dist)
            if c.vision_radius is None
            else (b_dist <= c.vision_radius).astype(jnp.float32)
        )
        ball_obs = (
            jnp.concatenate([b_rel, b_vel / robot.MAX_LINEAR_SPEED, b_dist, jnp.ones_like(b_dist)], 1) * b_vis
        )
        att_idx = jnp.asarray(self._att, jnp.int32)
        def_idx = jnp.asarray(self._def, jnp.int32)
        mates = robot_task.others_slots(
            poses, vels, rows, att_idx, jnp.ones(len(self._att), bool), c.max_attackers - 1, c.vision_radius
        )
        if len(self._def):
            opps = robot_task.others_slots(
                poses, vels, rows, def_idx, jnp.ones(len(self._def), bool), c.max_defenders, c.vision_radius
            )
        else:
            opps = jnp.zeros((self.n_agents, 7 * c.max_defenders))
        gw = c.goal_width / 2
        gx = self._goal_x
        goal_pts = jnp.array([[gx, 0.0], [gx, gw], [gx, -gw], [-gx, 0.0]])
        goals = robot_task.to_frame(me, goal_pts).reshape(self.n_agents, -1)
        time = jnp.full((self.n_agents, 1), t / self.max_steps, jnp.float32)
        obs = jnp.concatenate([ego, ball_obs, mates, opps, goals, time], axis=1)
        return obs * alive[:, None]

    # --- a scripted attacker, the sanity baseline ----------------------------------------------
    def scripted_action(self, state) -> jax.Array:
        """Heuristic attackers, the sanity baseline (and a teacher for `TrainConfig.teacher_coef`).

        The striker dribbles the ball at the goal centre: from behind the ball (within a cone
        about the goal-ball line, widening with distance) it drives through a point `lead` ahead of
        the ball at full speed, steering out its lateral offset; behind the ball but outside the
        cone it goes to a staging point just behind the ball on that line; from the goal side it
        goes round the ball on its own side. The striker is the attacker nearest the ball, those
        behind it preferred by `strike_cost` m. The others hold support points behind and beside
        the ball. Speeds follow a unicycle law (full speed times cos^2 of the heading error), the
        support robots the Robotarium-style go-to-point law. Returns an action of this env's kind
        (the nearest primitive for discrete actions).

        Measured (soccer-3v2, continuous wheels, 128 episodes while it was tuned): 47.7% goals against
        the 3.1% of the previous heuristic, which re-staged after every touch; see docs/tasks.md for
        the 1,000-episode figures.
        """
        cone, lead, lat_gain, stage_gap, around_back, strike_cost = 0.6, 0.15, 1.5, 0.07, 0.04, 0.3
        poses = self.physics.robot_poses(state.physics)
        ball = self.physics.ball_position(state.physics)
        goal = jnp.array([self._goal_x + 0.05, 0.0])
        d = (goal - ball) / jnp.maximum(jnp.linalg.norm(goal - ball), 1e-6)
        n = jnp.array([-d[1], d[0]])
        att = poses[self._att]
        rel = att[:, :2] - ball
        along, lat = rel @ d, rel @ n
        contact = robot.ROBOT_DIAMETER / 2 + self.cfg.params.ball_radius
        behind = along < -contact + 0.01
        in_cone = jnp.abs(lat) < 0.02 + cone * jnp.maximum(0.0, -along - contact)
        push = ball + lead * d - lat_gain * lat[:, None] * n
        stage = ball - (contact + stage_gap) * d
        side = jnp.where(lat >= 0, 1.0, -1.0)
        around = ball - (contact + around_back) * d + side[:, None] * (contact + 0.07) * n
        striker_target = jnp.where(
            (behind & in_cone)[:, None], push, jnp.where(behind[:, None], stage[None], around)
        )
        na = self.n_attackers
        striker = jnp.argmin(jnp.linalg.norm(rel, axis=1) + strike_cost * ~behind)
        slot = (jnp.arange(na) - (jnp.arange(na) > striker)) % 3
        support = jnp.stack(
            [ball + jnp.array([-0.3, 0.4]), ball + jnp.array([-0.3, -0.4]), ball + jnp.array([-0.6, 0.0])]
        )
        x0, _, y0, y1 = robot.ARENA_BOUNDS
        support_t = jnp.clip(
            support[slot], jnp.array([x0 + 0.1, y0 + 0.1]), jnp.array([self._goal_x - 0.15, y1 - 0.1])
        )
        is_striker = (jnp.arange(na) == striker)[:, None]
        wheels = jnp.where(
            is_striker, controllers.drive_through(att, striker_target), controllers.goto(att, support_t, 1.0)
        )
        full = jnp.zeros((self.n_agents, 2)).at[:na].set(wheels)
        return wheels_to_action(self.cfg.action, full)


def wheels_to_action(action_cfg, wheels: jax.Array) -> jax.Array:
    """Wheel speeds [n, 2] -> an action of `action_cfg`'s kind (nearest primitive if discrete)."""
    if action_cfg.kind == "continuous":
        return wheels
    table = jnp.asarray(action_cfg.primitive_table())
    d = jnp.linalg.norm(wheels[:, None, :] - table[None], axis=-1)
    return jnp.argmin(d, axis=1).astype(jnp.int32)
