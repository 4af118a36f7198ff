"""The task around the robots of an exported Robotarium experiment, in numpy alone.

Copied verbatim into every exported experiment (`magic-mj export-robotarium`): it imports numpy
and nothing else. The Robotarium moves the robots (kinematic unicycles in its simulator, real
GRITSbots on the testbed); this module supplies what magic_mj's MJX task adds around them:

- the rules, observations and scripted robots of `magic_mj.tasks.soccer` and `.pursuit`, ported
  line for line (same spawn distributions, same observation layout, same termination rules);
- soccer's ball, which the Robotarium does not have: a virtual ball simulated here and drawn on the
  Robotarium figure (the testbed projects the figure on the arena floor). The ball is a point mass
  of radius `ball.radius` with viscous rolling resistance (speed time constant mass / damping,
  0.9 s by default, as the MuJoCo ball); robots are discs of the hull radius that push it: at
  contact the ball is moved out of the hull and loses its velocity into the hull relative to the
  hull's contact point (restitution `robot_restitution`, 0: in C MuJoCo a robot at 0.2 m/s drives
  a resting ball off at 0.21 m/s and then pushes it at its own speed), tangential motion is kept
  (the hull is frictionless, condim 1, as in the scene); the ball bounces off the scene's ball walls
  (capsules, restitution `wall_restitution`, 0.14 measured in C MuJoCo). Robots are not pushed
  back by the ball (its mass is a fifth of theirs; the real robots cannot be pushed by a virtual
  ball). Each 0.033 s control step is `substeps` ball steps with the robots moving linearly
  between the poses the Robotarium reports;
- pursuit's prey: a stationary point drawn on the figure (`pursuit-N`), or a scripted Robotarium
  robot that flees (`pursuit-evade-N`);
- the response of magic_mj's robots (`motor_step`): the MJX robots the policy was trained on reach
  a new wheel command with their motors' lag (time constants about 31 ms forward, 17 ms in yaw);
  the Robotarium simulator's unicycles follow a command at once. main.py sends the speeds the MJX
  robot would have and observes them as MJX observes its robots' velocities.

Shapes: poses [n_robots, 3] (x, y, yaw); vels [n_robots, 3] world-frame (vx, vy, yaw rate);
wheels [n, 2] (left, right) rad/s; observations [n_agents, obs_size].
"""

from __future__ import annotations

import math

import numpy as np


def make(cfg: dict):
    """The world of an exported task config (`experiment_config.CONFIG["task"]`)."""
    family = cfg["family"]
    if family == "soccer":
        return Soccer(cfg)
    if family == "pursuit":
        return Pursuit(cfg)
    raise ValueError(f"unknown task family {family!r}")


# --- geometry and the robots' own helpers (magic_mj.tasks.robot_task, magic_mj.controllers) -------


START_TRIES = 64
"""Draws a spacing rule tries before it keeps the best-spaced one (`magic_mj.tasks.soccer`)."""


def min_gap(poses) -> float:
    """Smallest distance between two robot centres of poses [n, 3] (inf for one robot)."""
    xy = np.asarray(poses, np.float64)[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d[np.diag_indices(len(xy))] = np.inf
    return float(d.min()) if len(xy) > 1 else math.inf


def wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def to_frame(poses, points):
    """World points [n, m, 2] (or [m, 2]) in each robot's frame -> [n, m, 2] (forward, left)."""
    points = np.broadcast_to(points, (poses.shape[0], *points.shape[-2:]))
    rel = points - poses[:, None, :2]
    return rotate_to_frame(poses, rel)


def rotate_to_frame(poses, vectors):
    vectors = np.broadcast_to(vectors, (poses.shape[0], *vectors.shape[-2:]))
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    return np.stack(
        [c * vectors[..., 0] + s * vectors[..., 1], -s * vectors[..., 0] + c * vectors[..., 1]], axis=-1
    )


MOTOR_FIELDS = ("mass", "inertia_z", "gain", "force_limit", "substeps")
"""Keys of CONFIG["task"]["robot"]["motor"]: the planar MJX robot's mass [kg], yaw inertia
[kg m^2], wheel motor gain [N/(m/s)] and traction limit [N] per wheel, physics substeps per
control step."""


def motor_step(state, wheels, motor, wheel_radius, axle_length, dt):
    """The body speeds of magic_mj's planar MJX robot (`magic_mj.scene`: per wheel a velocity servo
    on its ground speed, traction = gain x (r x wheel - ground speed), capped at the traction
    limit; MJX's implicitfast substeps) over one control step of `dt` s holding `wheels` [n, 2]
    (left, right) rad/s.

    state: [n, 2] (forward speed [m/s], yaw rate [rad/s]) at the step's start (the robot's side
    slip, damped in ~3 ms by its tyres, is taken as 0). Returns (state at the step's end [n, 2],
    the unicycle command [n, 2] (v [m/s], w [rad/s]) that moves a kinematic unicycle as far and
    turns it as much in `dt` as the MJX robot: the mean of the substeps' speeds, since MuJoCo
    moves each substep at its new speed)."""
    k = int(motor["substeps"])
    h = dt / k
    m, inertia, g, f_max = motor["mass"], motor["inertia_z"], motor["gain"], motor["force_limit"]
    half = axle_length / 2
    target = wheel_radius * np.asarray(wheels, np.float64)  # [n, 2] wheel ground speeds commanded
    u, w = np.asarray(state, np.float64)[:, 0].copy(), np.asarray(state, np.float64)[:, 1].copy()
    u_sum, w_sum = np.zeros_like(u), np.zeros_like(w)
    for _ in range(k):
        # MJX's implicitfast substep: the wheel forces at the substep's start, capped at the
        # traction limit, accelerate the robot through its mass and inertia plus h x the servos'
        # damping (gain per wheel; MJX keeps it where the cap binds, and keeps the full matrix,
        # where C MuJoCo 4.0.1 keeps only its diagonal, so this matches MJX, not C MuJoCo, at
        # headings off the axes).
        force = np.clip(g * (target - np.stack([u - half * w, u + half * w], axis=1)), -f_max, f_max)
        u = u + h * (force[:, 0] + force[:, 1]) / (m + 2 * h * g)
        w = w + h * half * (force[:, 1] - force[:, 0]) / (inertia + 2 * h * g * half * half)
        u_sum, w_sum = u_sum + u, w_sum + w
    return np.stack([u, w], axis=1), np.stack([u_sum / k, w_sum / k], axis=1)


class World:
    """What both tasks share: robot constants, agent rows, ego state, slots, the go-to controller."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        rb = cfg["robot"]
        self.r, self.axle = rb["wheel_radius"], rb["axle_length"]
        self.max_wheel, self.v_max, self.w_max = (
            rb["max_wheel_speed"],
            rb["max_linear_speed"],
            rb["max_turn_rate"],
        )
        self.radius = rb["diameter"] / 2
        self.bounds = tuple(rb["arena_bounds"])
        self.max_steps = cfg["max_steps"]
        self.agent_robot = np.asarray(cfg["agent_robot"], np.int64)
        self.n_agents = self.agent_robot.shape[0]
        self.n_robots = int(cfg["n_robots"])
        self.rows = np.flatnonzero(self.agent_robot >= 0)
        self.learners = self.agent_robot[self.rows]
        self.done, self.success = False, False

    def alive(self):
        return (self.agent_robot >= 0).astype(np.float32)

    def ego(self, me, my_v, last_wheels):
        """[n, 9] as `robot_task.ego_state`."""
        body_v = rotate_to_frame(me, my_v[:, None, :2])[:, 0]
        return np.concatenate(
            [me[:, :2], np.cos(me[:, 2:3]), np.sin(me[:, 2:3]), body_v / self.v_max, my_v[:, 2:3] / self.w_max,
             last_wheels / self.max_wheel], axis=1,
        )  # fmt: skip

    def slots(self, poses, vels, self_idx, other_idx, n_slots, vision, extra=None):
        """`robot_task.others_slots` (all others present)."""
        n_obs = self_idx.shape[0]
        me, my_v = poses[np.maximum(self_idx, 0)], vels[np.maximum(self_idx, 0)]
        them, their_v = poses[np.maximum(other_idx, 0)], vels[np.maximum(other_idx, 0)]
        rel_pos = to_frame(me, them[:, :2])
        rel_head = them[None, :, 2] - me[:, None, 2]
        rel_vel = rotate_to_frame(me, their_v[None, :, :2] - my_v[:, None, :2])
        dist = np.linalg.norm(rel_pos, axis=-1)
        valid = (other_idx[None, :] != self_idx[:, None]) & (self_idx[:, None] >= 0)
        if vision is not None:
            valid = valid & (dist <= vision)
        feats = [rel_pos, np.cos(rel_head)[..., None], np.sin(rel_head)[..., None], rel_vel / self.v_max]
        if extra is not None:
            feats.append(np.broadcast_to(extra[None], (n_obs, *extra.shape)))
        feats.append(np.ones_like(dist)[..., None])
        slot = np.concatenate(feats, axis=-1) * valid[..., None]
        order = np.argsort(np.where(valid, dist, np.inf), axis=1, kind="stable")
        slot = np.take_along_axis(slot, order[..., None], axis=1)
        n_other = other_idx.shape[0]
        if n_other < n_slots:
            slot = np.pad(slot, ((0, 0), (0, n_slots - n_other), (0, 0)))
        else:
            slot = slot[:, :n_slots]
        return slot.reshape(n_obs, -1)

    def goto(self, poses, targets, speed_fraction, allow_reverse=False, k_v=1.5, k_w=4.0, arrive=0.01):
        """`controllers.goto`: wheel speeds [n, 2] driving `poses` to `targets` [n, 2], the faster
        wheel capped at speed_fraction x the wheel limit (arc preserved)."""
        delta = targets - poses[:, :2]
        dist = np.linalg.norm(delta, axis=-1)
        err = wrap(np.arctan2(delta[:, 1], delta[:, 0]) - poses[:, 2])
        sign = 1.0
        if allow_reverse:
            back = np.abs(err) > np.pi / 2
            err = np.where(back, wrap(err + np.pi), err)
            sign = np.where(back, -1.0, 1.0)
        v = np.where(dist < arrive, 0.0, sign * k_v * dist * np.clip(np.cos(err), 0.0, 1.0))
        w = np.where(dist < arrive, 0.0, k_w * err)
        wheels = np.stack(
            [(2 * v - self.axle * w) / (2 * self.r), (2 * v + self.axle * w) / (2 * self.r)], axis=-1
        )
        limit = speed_fraction * self.max_wheel
        peak = np.max(np.abs(wheels), axis=-1, keepdims=True)
        return np.clip(wheels * np.minimum(1.0, limit / np.maximum(peak, 1e-9)), -limit, limit)

    def learner_wheels(self, cmd):
        return cmd

    def start(self, poses) -> None:
        """The episode starts with the robots at `poses` [n, 3], where the Robotarium's
        initialization left them (soccer puts its ball in front of attacker 0 there)."""

    def metrics(self) -> dict:
        return {"success": float(self.success)}

    def draw(self, axes) -> None:
        """Add the task's drawings to the Robotarium figure's axes (the testbed projects them)."""

    def update_drawing(self) -> None:
        pass


# --- soccer ---------------------------------------------------------------------------------------

OUTCOMES = ("none", "goal", "possession_lost", "stuck", "own_goal")


class Soccer(World):
    """`magic_mj.tasks.soccer.Soccer` around Robotarium robots, with a virtual ball."""

    def __init__(self, cfg: dict):
        super().__init__(cfg)
        s, b = cfg["soccer"], cfg["ball"]
        self.s, self.b = s, b
        self.att = np.arange(s["n_attackers"])
        self.defs = s["n_attackers"] + np.arange(s["n_defenders"])
        self.goal_x = s["field_half_length"]
        self.touch_dist = self.radius + b["radius"] + s["touch_margin"]
        self.walls = np.asarray(b["walls"], np.float64).reshape(-1, 5)
        self.tau = b["mass"] / b["damping"]
        self.patches = {}

    def reset(self, rng):
        """The episode's intended start poses [n, 3] (the task's spawn distribution, redrawn until
        `start_spacing` holds, as `Soccer.sample_world`), with the ball placed in front of
        attacker 0 (`place_ball`; call it again with the poses the robots reach)."""
        spacing = float(self.s.get("start_spacing", 0.0))
        poses = self._draw(rng)
        if spacing > 0:
            best, best_gap = poses, min_gap(poses)
            for _ in range(START_TRIES - 1):
                if best_gap >= spacing:
                    break
                poses = self._draw(rng)
                if min_gap(poses) > best_gap:
                    best, best_gap = poses, min_gap(poses)
            poses = best
        self.place_ball(poses)
        return poses

    def _draw(self, rng):
        s = self.s
        na, nd = s["n_attackers"], s["n_defenders"]
        shift = (
            rng.uniform(0.0, s.get("advance", 0.0)) if s.get("advance", 0.0) > 0 else 0.0
        )  # the curriculum
        ax = shift + rng.uniform(*s["attacker_x"], size=na)
        lanes = np.linspace(s["attacker_y"][0], s["attacker_y"][1], na + 1)
        perm = rng.permutation(na)
        u = rng.uniform(0.2, 0.8, size=na)
        ay = (lanes[:-1] + u * (lanes[1:] - lanes[:-1]))[perm]
        att = np.stack([ax, ay, rng.uniform(-0.4, 0.4, size=na)], axis=1)
        poses = [att]
        if nd:
            poses.append(np.array([[self.goal_x - 0.1, rng.uniform(*s["keeper_y"]), np.pi / 2]]))
        if nd > 1:
            nf = nd - 1
            dlanes = np.linspace(s["defender_y"][0], s["defender_y"][1], nf + 1)
            dy = dlanes[:-1] + rng.uniform(0.2, 0.8, size=nf) * (dlanes[1:] - dlanes[:-1])
            dx = np.minimum(rng.uniform(*s["defender_x"], size=nf) + shift, self.goal_x - 0.3)
            poses.append(np.stack([dx, dy, np.full(nf, np.pi)], axis=1))
        return np.concatenate(poses, axis=0)

    def place_ball(self, poses):
        """Put the ball just in front of attacker 0 at `poses` [n, 3] (as the task's spawn does) and
        reset the rules' state: call it with the poses the robots actually start from."""
        s = self.s
        att = np.asarray(poses, np.float64)[self.att]
        reach = self.radius + self.b["radius"] + 0.005
        self.ball = att[0, :2] + reach * np.array([np.cos(att[0, 2]), np.sin(att[0, 2])])
        self.ball_start = self.ball.tolist()
        self.ball_v = np.zeros(2)
        self.hist = np.broadcast_to(self.ball, (s["defender_delay"] + 1, 2)).copy()
        self.defender_touch, self.still, self.outcome = 0, 0, 0
        self.touched, self.att_touch = False, False
        self.done, self.success = False, False
        return self.ball.copy()

    def start(self, poses) -> None:
        self.place_ball(poses)

    # --- scripted defenders (Soccer.scripted_wheels) -------------------------------------------
    def scripted_wheels(self, poses):
        wheels = np.zeros((self.n_robots, 2))
        nd = self.s["n_defenders"]
        if not nd:
            return wheels
        ball = self.hist[-1]
        gw = self.s["goal_width"] / 2
        goal = np.array([self.goal_x, 0.0])
        d_poses = poses[self.defs]
        k_target = np.array([self.goal_x - 0.1, np.clip(ball[1], -gw + 0.06, gw - 0.06)])
        if (ball[0] > self.goal_x - 0.3) and np.linalg.norm(ball - d_poses[0, :2]) < 0.15:
            k_target = ball.copy()
        targets = [k_target[None]]
        if nd > 1:
            to_goal = goal - ball
            dist = np.linalg.norm(to_goal)
            unit = to_goal / max(dist, 1e-6)
            nf = nd - 1
            lateral = (np.arange(nf) - (nf - 1) / 2) * 0.18
            normal = np.array([-unit[1], unit[0]])
            guard = (ball + min(0.25, dist / 2) * unit)[None] + lateral[:, None] * normal[None]
            close = np.linalg.norm(d_poses[1:, :2] - ball, axis=1) < 0.2
            targets.append(np.where(close[:, None], ball[None], guard))
        targets = np.concatenate(targets, axis=0)
        reverse = np.zeros(nd, bool)
        reverse[0] = True
        fwd = self.goto(d_poses, targets, self.s["defender_speed"])
        back = self.goto(d_poses, targets, self.s["defender_speed"], allow_reverse=True)
        wheels[self.defs] = np.where(reverse[:, None], back, fwd)
        return wheels

    # --- the virtual ball ----------------------------------------------------------------------
    def _ball_substep(self, centres, robot_v, robot_w, dt):
        b = self.b
        self.ball_v = self.ball_v * math.exp(-dt / self.tau)
        self.ball = self.ball + dt * self.ball_v
        reach = self.radius + b["radius"]
        for i in range(centres.shape[0]):  # a handful of robots, each a separate contact
            off = self.ball - centres[i]
            d = float(np.hypot(*off))
            if d >= reach or d < 1e-9:
                continue
            n = off / d
            self.ball = centres[i] + reach * n
            contact_v = robot_v[i] + robot_w[i] * self.radius * np.array([-n[1], n[0]])
            vn = float((self.ball_v - contact_v) @ n)
            if vn < 0:
                self.ball_v = self.ball_v - (1.0 + b["robot_restitution"]) * vn * n
        for x0, y0, x1, y1, wr in self.walls:
            seg = np.array([x1 - x0, y1 - y0])
            frac = np.clip((self.ball - (x0, y0)) @ seg / max(seg @ seg, 1e-12), 0.0, 1.0)
            off = self.ball - (np.array([x0, y0]) + frac * seg)
            d = float(np.hypot(*off))
            if d >= wr + b["radius"] or d < 1e-9:
                continue
            n = off / d
            self.ball = self.ball + (wr + b["radius"] - d) * n
            vn = float(self.ball_v @ n)
            if vn < 0:
                self.ball_v = self.ball_v - (1.0 + b["wall_restitution"]) * vn * n

    def advance(self, prev, poses, uni):
        """After one control step: the ball over the 0.033 s in which the robots went from `prev`
        to `poses` [n, 3] under unicycle commands `uni` [n, 2]; then the rules. -> (done, success)."""
        k = int(self.b["substeps"])
        dt = self.cfg["robot"]["control_dt"] / k
        robot_v = uni[:, :1] * np.stack([np.cos(prev[:, 2]), np.sin(prev[:, 2])], axis=1)
        for j in range(1, k + 1):
            centres = prev[:, :2] + (j / k) * (poses[:, :2] - prev[:, :2])
            self._ball_substep(centres, robot_v, uni[:, 1], dt)
        return self._rules(poses)

    def _rules(self, poses):
        s, r = self.s, self.b["radius"]
        ball, speed = self.ball, float(np.hypot(*self.ball_v))
        in_mouth = abs(ball[1]) < s["goal_width"] / 2
        goal = ball[0] > self.goal_x + r and in_mouth
        own_goal = ball[0] < -self.goal_x - r and in_mouth
        d_att = np.linalg.norm(poses[self.att, :2] - ball, axis=1)
        att_touch = bool(np.any(d_att <= self.touch_dist))
        def_touch = bool(len(self.defs)) and bool(
            np.any(np.linalg.norm(poses[self.defs, :2] - ball, axis=1) <= self.touch_dist)
        )
        self.defender_touch = self.defender_touch + 1 if (def_touch and not att_touch) else 0
        lost = self.defender_touch >= s["possession_time"]
        self.still = self.still + 1 if (speed < s["stuck_speed"] and not att_touch) else 0
        stuck = self.still >= s["stuck_time"]
        self.outcome = 1 if goal else 4 if own_goal else 2 if lost else 3 if stuck else 0
        self.hist = np.concatenate([ball[None], self.hist[:-1]], axis=0)
        self.touched = self.touched or att_touch
        self.att_touch = att_touch
        self.done, self.success = self.outcome > 0, bool(goal)
        return self.done, self.success

    # --- observations (Soccer.observe) ---------------------------------------------------------
    def observe(self, poses, vels, last_wheels, t):
        s = self.s
        rows = self.agent_robot
        safe = np.maximum(rows, 0)
        me, my_v = poses[safe], vels[safe]
        ego = self.ego(me, my_v, last_wheels)
        b_rel = to_frame(me, self.ball[None])[:, 0]
        b_vel = rotate_to_frame(me, (self.ball_v[None] - my_v[:, :2])[:, None])[:, 0]
        b_dist = np.linalg.norm(b_rel, axis=1, keepdims=True)
        vision = s["vision_radius"]
        b_vis = np.ones_like(b_dist) if vision is None else (b_dist <= vision).astype(np.float64)
        ball_obs = np.concatenate([b_rel, b_vel / self.v_max, b_dist, np.ones_like(b_dist)], 1) * b_vis
        mates = self.slots(poses, vels, rows, self.att, s["max_attackers"] - 1, vision)
        if len(self.defs):
            opps = self.slots(poses, vels, rows, self.defs, s["max_defenders"], vision)
        else:
            opps = np.zeros((self.n_agents, 7 * s["max_defenders"]))
        gw, gx = s["goal_width"] / 2, self.goal_x
        goals = to_frame(me, np.array([[gx, 0.0], [gx, gw], [gx, -gw], [-gx, 0.0]])).reshape(
            self.n_agents, -1
        )
        time = np.full((self.n_agents, 1), t / self.max_steps)
        obs = np.concatenate([ego, ball_obs, mates, opps, goals, time], axis=1)
        return (obs * self.alive()[:, None]).astype(np.float32)

    def metrics(self) -> dict:
        return {
            "success": float(self.success),
            "outcome": OUTCOMES[self.outcome],
            "ball_touched": float(self.touched),
        }

    # --- drawing -------------------------------------------------------------------------------
    def draw(self, axes) -> None:
        import matplotlib.patches as mpatches  # only when the figure is shown

        gx, gw = self.goal_x, self.s["goal_width"] / 2
        x1 = self.bounds[1]
        for sign, colour in ((1, "#d62728"), (-1, "#1f77b4")):
            axes.add_patch(mpatches.Rectangle((min(sign * gx, sign * x1), -gw), abs(x1 - gx), 2 * gw,
                                              facecolor=colour, alpha=0.25, edgecolor=colour))  # fmt: skip
        for x0, y0, x1_, y1, _ in self.walls:
            axes.plot([x0, x1_], [y0, y1], color="0.3", linewidth=1.5)
        self.patches["ball"] = axes.add_patch(
            mpatches.Circle(tuple(self.ball), self.b["radius"], facecolor="#ff9900", edgecolor="k", zorder=5)
        )

    def update_drawing(self) -> None:
        if "ball" in self.patches:
            self.patches["ball"].center = tuple(self.ball)


# --- pursuit --------------------------------------------------------------------------------------


class Pursuit(World):
    """`magic_mj.tasks.pursuit.Pursuit` around Robotarium robots: a stationary prey drawn on the
    figure, or (evade) a scripted prey robot."""

    def __init__(self, cfg: dict):
        super().__init__(cfg)
        self.p = cfg["pursuit"]
        self.n_pred = self.p["n_predators"]
        self.n_rows = self.p["n_rows"]
        self.real = self.agent_robot >= 0
        self.patches = {}

    def reset(self, rng):
        p = self.p
        nx, ny = p["spawn_grid"]
        x0, x1, y0, y1 = self.bounds
        cx = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
        cy = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
        centres = np.stack(np.meshgrid(cx, cy, indexing="ij"), -1).reshape(-1, 2)
        cells = rng.permutation(centres.shape[0])[: self.n_pred + 1]
        jitter = p["spawn_jitter"]
        pts = centres[cells] + rng.uniform(-jitter, jitter, size=(self.n_pred + 1, 2))
        yaw = rng.uniform(-np.pi, np.pi, size=self.n_pred + 1)
        self.prey = pts[-1].copy()
        poses = np.concatenate([pts, yaw[:, None]], axis=1)
        if not p["evade"]:
            poses = poses[:-1]
        self.arrived = np.zeros(self.n_rows, bool)
        self.captured = False
        self.done, self.success = False, False
        return poses

    def scripted_wheels(self, poses):
        wheels = np.zeros((self.n_robots, 2))
        if not self.p["evade"]:
            return wheels
        prey = poses[self.n_pred]
        away = prey[:2] - poses[: self.n_pred, :2]
        dist = np.linalg.norm(away, axis=1, keepdims=True)
        seen = dist < self.p["prey_vision"]
        push = np.sum(np.where(seen, away / np.maximum(dist, 1e-3) ** 2, 0.0), axis=0)
        x0, x1, y0, y1 = self.bounds
        wall = 0.05 * np.array([
            1 / max(prey[0] - x0, 0.05) ** 2 - 1 / max(x1 - prey[0], 0.05) ** 2,
            1 / max(prey[1] - y0, 0.05) ** 2 - 1 / max(y1 - prey[1], 0.05) ** 2,
        ])  # fmt: skip
        flee = push + (wall if np.any(seen) else 0.0)
        norm = float(np.linalg.norm(flee))
        target = prey[:2] + 0.3 * flee / max(norm, 1e-6) if norm > 1e-6 else prey[:2]
        wheels[self.n_pred] = self.goto(prey[None], target[None], self.p["prey_speed"])[0]
        return wheels

    def learner_wheels(self, cmd):
        return np.where(self.arrived[:, None], 0.0, cmd)

    def advance(self, prev, poses, uni):
        """After one control step: the capture rules. -> (done, success)."""
        prey = poses[self.n_pred, :2] if self.p["evade"] else self.prey
        d = np.linalg.norm(poses[: self.n_pred, :2] - prey, axis=1)
        reach = np.zeros(self.n_rows, bool)
        reach[: self.n_pred] = d <= self.p["capture_radius"]
        if self.p["evade"]:
            self.captured = self.captured or bool(np.any(reach))
            self.arrived = self.arrived | (reach & self.captured)
            done = self.captured
        else:
            self.arrived = self.arrived | reach
            done = int(np.sum(self.arrived)) >= self.n_pred
        self.prey = np.asarray(prey, np.float64).copy()
        self.done, self.success = bool(done), bool(done)
        return self.done, self.success

    def observe(self, poses, vels, last_wheels, t):
        p = self.p
        rows = self.agent_robot
        me = poses[np.maximum(rows, 0)]
        ego = self.ego(me, vels[np.maximum(rows, 0)], last_wheels)
        x0, x1, y0, y1 = self.bounds
        walls = np.stack([me[:, 0] - x0, x1 - me[:, 0], me[:, 1] - y0, y1 - me[:, 1]], axis=1)
        p_rel = to_frame(me, self.prey[None])[:, 0]
        p_dist = np.linalg.norm(p_rel, axis=1, keepdims=True)
        vis = (p_dist <= p["vision_radius"]).astype(np.float64)
        prey_obs = np.concatenate([p_rel, p_dist, np.ones_like(p_dist)], axis=1) * vis
        if self.n_rows > 1:
            arrived_feat = self.arrived[: self.n_pred, None].astype(np.float64)
            mates = self.slots(
                poses, vels, rows, np.arange(self.n_pred), self.n_rows - 1, p["vision_radius"], arrived_feat
            )
        else:
            mates = np.zeros((self.n_agents, 0))
        time = np.full((self.n_agents, 1), t / self.max_steps)
        obs = np.concatenate(
            [ego, walls, self.arrived[:, None].astype(np.float64), prey_obs, mates, time], axis=1
        )
        return (obs * self.alive()[:, None]).astype(np.float32)

    def metrics(self) -> dict:
        return {"success": float(self.success), "n_arrived": float(np.sum(self.arrived)),
                "captured": float(self.captured)}  # fmt: skip

    def draw(self, axes) -> None:
        import matplotlib.patches as mpatches

        self.patches["capture"] = axes.add_patch(
            mpatches.Circle(
                tuple(self.prey), self.p["capture_radius"], fill=False, edgecolor="#2ca02c", linestyle="--"
            )
        )
        if not self.p["evade"]:
            (self.patches["prey"],) = axes.plot(
                [self.prey[0]], [self.prey[1]], marker="*", markersize=14, color="#2ca02c"
            )

    def update_drawing(self) -> None:
        if "capture" in self.patches:
            self.patches["capture"].center = tuple(self.prey)
