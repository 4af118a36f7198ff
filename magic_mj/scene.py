"""Compose N GRITSbot X robots of two teams, a ball and a Robotarium arena into one MjModel.

The static parts come from `assets/` (robot structure, floor, lights, cameras); the scene builder
attaches them with `MjSpec.attach`, sets every physical value from `magic_mj.robot`, adds the walls
and goals in code (their geometry is configurable), and filters collisions with contype/conaffinity
bits so that only useful pairs are ever tested:

| pair            | planar | wheeled | why |
|-----------------|--------|---------|-----|
| hull - hull     | yes    | yes     | robots bump into each other |
| hull - ball     | yes    | yes     | robots push the ball |
| hull - robot wall | yes  | yes     | the outer walls, ROBOT_WALL_MARGIN outside the Robotarium boundary, keep robots on the floor |
| ball - ball wall | yes   | yes     | soccer: the field's sides, goal lines and goal boxes keep the ball in, goal mouths let it through; robots pass them |
| tyre/caster - floor | -  | yes     | traction and support |
| ball - floor    | -      | yes     | the ball rolls |

Robots are not stopped at the Robotarium boundary: the Robotarium has no walls there, only its
boundary check, which must be able to fire (`magic_mj.feasibility`). In the pursuit arena the outer
walls stop a ball too.

Every collision geom is a sphere, capsule or plane (pairs MJX implements cheaply); hulls, ball
and walls all sit at the height of the ball's centre so contact normals are horizontal.
"""

from __future__ import annotations

import dataclasses
import functools
from importlib import resources
from typing import Literal

import mujoco
import numpy as np

from magic_mj import robot

Fidelity = Literal["planar", "wheeled"]
FIDELITIES = ("planar", "wheeled")
ArenaKind = Literal["soccer", "pursuit"]

# Collision bits: a geom's contype is its own kind, its conaffinity the kinds it collides with.
ROBOT_BIT, BALL_BIT, WALL_BIT, FLOOR_BIT, WHEEL_BIT, BALL_WALL_BIT = 1, 2, 4, 8, 16, 32

TEAM_RGBA = {
    "blue": (0.12, 0.35, 0.95, 1.0),
    "red": (0.92, 0.15, 0.12, 1.0),
}
"""Team colours (the thesis's Robotarium demo: blue attackers, red defenders)."""
BALL_RGBA = (1.0, 0.6, 0.05, 1.0)
PREY_RGBA = (0.15, 0.75, 0.25, 1.0)

WALL_RADIUS = 0.01
"""m, radius of the capsule walls (robot walls and ball walls)."""
ROBOT_WALL_MARGIN = 0.08
"""m from the Robotarium boundary to the inner face of the robot walls. A hull radius (0.055) plus
0.025: a robot's centre can cross the boundary line by up to 25 mm (4 control steps at top speed),
so the boundary check fires and is counted, and the walls' outer faces (boundary + 0.1 m) stay on
the drawn 3.4 x 2.2 m floor; a robot never leaves the floor or drives off into the room."""
WALL_VISUAL_HEIGHT = 0.05
"""m, height of the drawn robot walls (visual only)."""
BALL_WALL_VISUAL_HEIGHT = 0.03
"""m, height of the drawn ball walls (visual only): low boards up to the capsules' tops."""

DEFAULT_SUBSTEPS = {"planar": 3, "wheeled": 12}
"""Physics substeps per 0.033 s control step, chosen by measurement (docs/physics.md):
planar 3 x 11 ms is the fewest that keeps robot-robot and robot-ball contacts shallow (< 3 mm
at top speed) with no energy gain; wheeled needs 2.75 ms steps for its stiff wheel-floor
contacts."""

DEFAULT_SOLVER = {"planar": (2, 4), "wheeled": (4, 8)}
"""(Newton iterations, line-search iterations) per physics step, chosen by measurement
(docs/physics.md, "Solver iterations"). Planar (2, 4): MJX there matches C MuJoCo at (4, 8) on the
whole state to the same digits as MJX at (4, 8), and 5,000 control steps of random commands stay
under 1.5x top speed. At (1, 4), which also drops MJX's solver `while_loop` and doubled the GPU's
physics throughput, that drive pushed a robot to 1.19 m/s (energy gain in a pinch), so one
iteration is not the default. The wheeled scene's stiff tyre-floor friction needs (4, 8): at
(1, 4) it diverges, at (2, 4) it misses C MuJoCo by 0.6 m."""


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """What goes into the arena. Team 'blue' comes first in every per-robot array."""

    arena: ArenaKind = "soccer"
    n_blue: int = 3
    n_red: int = 2
    ball: bool = True
    fidelity: Fidelity = "planar"
    substeps: int | None = None
    """Physics substeps per control step; None takes DEFAULT_SUBSTEPS[fidelity]."""
    field_half_length: float = 1.5
    """m. Soccer: the end walls (goal lines) stand at x = +-field_half_length; the goal boxes
    behind them reach the Robotarium boundary at x = +-1.6."""
    goal_width: float = 0.6
    """m, width of each goal mouth (soccer)."""
    solver_iterations: int | None = None
    """Newton solver iterations per physics step; None takes DEFAULT_SOLVER[fidelity]."""
    solver_ls_iterations: int | None = None
    """Line-search iterations per solver iteration; None takes DEFAULT_SOLVER[fidelity]."""
    params: robot.PhysicalParams = robot.PhysicalParams()

    @property
    def n_robots(self) -> int:
        return self.n_blue + self.n_red

    @property
    def n_substeps(self) -> int:
        return self.substeps if self.substeps is not None else DEFAULT_SUBSTEPS[self.fidelity]

    @property
    def n_solver_iterations(self) -> tuple[int, int]:
        """(solver iterations, line-search iterations) with the fidelity's defaults filled in."""
        it, ls = DEFAULT_SOLVER[self.fidelity]
        return (
            self.solver_iterations if self.solver_iterations is not None else it,
            self.solver_ls_iterations if self.solver_ls_iterations is not None else ls,
        )

    def validate(self) -> None:
        if self.fidelity not in FIDELITIES:
            raise ValueError(f"unknown fidelity {self.fidelity!r}; choose one of {FIDELITIES}")
        if self.arena not in ("soccer", "pursuit"):
            raise ValueError(f"unknown arena {self.arena!r}; choose 'soccer' or 'pursuit'")
        if self.n_blue < 0 or self.n_red < 0 or self.n_robots < 1:
            raise ValueError(f"need at least one robot, got n_blue={self.n_blue}, n_red={self.n_red}")
        if self.n_robots > 50:
            raise ValueError(f"the Robotarium simulates at most 50 robots, got {self.n_robots}")
        if self.n_substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.n_substeps}")
        if min(self.n_solver_iterations) < 1:
            raise ValueError(
                f"solver iterations and line-search iterations must be >= 1, got {self.n_solver_iterations}"
            )
        x_max = robot.ARENA_BOUNDS[1]
        if not 0.5 < self.field_half_length < x_max:
            raise ValueError(f"field_half_length must be in (0.5, {x_max}), got {self.field_half_length}")
        if self.arena == "soccer" and not 4 * self.params.ball_radius < self.goal_width < 1.5:
            raise ValueError(
                f"goal_width must be between two ball diameters and 1.5 m, got {self.goal_width}"
            )
        self.params.validate()


@dataclasses.dataclass(frozen=True)
class Scene:
    """A compiled scene and the indices that the physics and tasks need (all numpy, static)."""

    config: SceneConfig
    model: mujoco.MjModel
    robot_qpos_adr: np.ndarray
    """[n_robots] address of each robot's first qpos (planar: x, y, yaw; wheeled: free joint)."""
    robot_qvel_adr: np.ndarray
    """[n_robots] address of each robot's first qvel."""
    drive_actuator: np.ndarray
    """[n_robots, 2] actuator ids of the left and right wheel motors."""
    grip_actuator: np.ndarray
    """[n_robots, 2] actuator ids of the lateral tyre grip (planar; -1 in the wheeled model)."""
    tyre_geom: np.ndarray
    """[n_robots, 2] geom ids of the tyres (wheeled; -1 in the planar model)."""
    hull_geom: np.ndarray
    """[n_robots] geom id of each robot's collision hull."""
    robot_body: np.ndarray
    """[n_robots] body id of each chassis."""
    ball_qpos_adr: int
    """qpos address of the ball (planar: x, y; wheeled: free joint); -1 without a ball."""
    ball_qvel_adr: int
    ball_geom: int
    ball_body: int
    team: np.ndarray
    """[n_robots] 0 for blue, 1 for red."""

    @property
    def n_robots(self) -> int:
        return self.config.n_robots

    @property
    def fidelity(self) -> Fidelity:
        return self.config.fidelity


def asset_path(name: str):
    """A file of `assets/`: from the installed package, or from the source tree when magic_mj runs
    from a checkout without being installed (PYTHONPATH)."""
    try:
        return resources.files("magic_mj.assets").joinpath(name)
    except ModuleNotFoundError:
        from pathlib import Path

        return Path(__file__).resolve().parents[1] / "assets" / name


def _asset_spec(name: str) -> mujoco.MjSpec:
    return mujoco.MjSpec.from_string(asset_path(name).read_text())


def _configure_robot(spec: mujoco.MjSpec, cfg: SceneConfig, rgba) -> None:
    """Write the physical constants of magic_mj.robot into one robot's spec (before attach)."""
    p = cfg.params
    r = robot.WHEEL_RADIUS
    half_axle = robot.AXLE_LENGTH / 2
    ball_z = p.ball_radius
    f_max = p.force_limit()
    chassis = spec.body("chassis")
    hull = spec.geom("hull")
    hull.size = [robot.ROBOT_DIAMETER / 2, 0, 0]
    hull.contype = ROBOT_BIT
    hull.conaffinity = ROBOT_BIT | BALL_BIT | WALL_BIT
    hull.condim = 1  # frictionless bumps: no tangential rows in the solver
    hull.priority = 1  # ...also against the ball, whose own condim is 3 in the wheeled model
    hull.rgba = [0, 0, 0, 0]
    spec.geom("shell").rgba = list(rgba)
    inertia_z = p.inertia_z()
    if cfg.fidelity == "planar":
        chassis.pos = [0, 0, 0]
        hull.pos = [0, 0, ball_z]
        chassis.mass = p.robot_mass
        chassis.inertia = [inertia_z, inertia_z, inertia_z]
        for side, y in (("l", half_axle), ("r", -half_axle)):
            spec.site(f"contact_{side}").pos = [0, y, 0]
            drive = spec.actuator(f"drive_{side}")
            # Velocity servo in wheel units: actuator velocity = ground speed / r [rad/s], actuator
            # force = wheel torque [N m]; ground traction = torque / r.
            drive.gear = [1.0 / r, 0, 0, 0, 0, 0]
            drive.gainprm[0] = p.motor_gain * r * r
            drive.biasprm[2] = -p.motor_gain * r * r
            drive.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            drive.forcerange = [-f_max * r, f_max * r]
            grip = spec.actuator(f"grip_{side}")
            grip.biasprm[2] = -p.lateral_gain
            grip.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            grip.forcerange = [-f_max, f_max]
    else:
        chassis.pos = [0, 0, r]
        hull.pos = [0, 0, ball_z - r]
        body_mass = p.robot_mass - 2 * p.wheel_mass
        chassis.mass = body_mass
        # A disk: half the yaw inertia about the horizontal axes.
        chassis.inertia = [inertia_z / 2, inertia_z / 2, inertia_z]
        for side, y in (("l", half_axle), ("r", -half_axle)):
            wheel = spec.body(f"wheel_{side}")
            wheel.pos = [0, y, 0]
            wheel.explicitinertial = True
            wheel.ipos = [0, 0, 0]
            wheel.mass = p.wheel_mass
            i_axle = 0.5 * p.wheel_mass * r * r
            i_diam = 0.25 * p.wheel_mass * r * r
            wheel.inertia = [i_diam, i_axle, i_diam]
            tyre = spec.geom(f"tyre_{side}")
            tyre.size = [r, 0, 0]
            tyre.contype = WHEEL_BIT
            tyre.conaffinity = FLOOR_BIT
            tyre.condim = 3
            tyre.friction = [p.tire_friction, 0.005, 0.0001]
            tyre.rgba = [0, 0, 0, 0]
            drive = spec.actuator(f"drive_{side}")
            drive.gainprm[0] = p.motor_gain * r * r
            drive.biasprm[2] = -p.motor_gain * r * r
            drive.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            # The motor's stall torque; traction is then limited by the tyre-floor friction.
            drive.forcerange = [-2 * f_max * r, 2 * f_max * r]
        for name in ("caster_f", "caster_b"):
            caster = spec.geom(name)
            caster.contype = WHEEL_BIT
            caster.conaffinity = FLOOR_BIT
            caster.condim = 1
            caster.priority = 1  # its frictionless condim wins over the floor's
            caster.rgba = [0, 0, 0, 0]


def _add_ball(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    p = cfg.params
    body = spec.worldbody.add_body(name="ball", pos=[0, 0, p.ball_radius])
    if cfg.fidelity == "planar":
        body.add_joint(
            name="ball_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0], damping=p.ball_damping
        )
        body.add_joint(
            name="ball_y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0], damping=p.ball_damping
        )
        aff = BALL_WALL_BIT
    else:
        body.add_freejoint(name="ball_root")
        aff = BALL_WALL_BIT | FLOOR_BIT
    # A solid sphere's inertia (only used by the free ball).
    i_ball = 0.4 * p.ball_mass * p.ball_radius**2
    body.explicitinertial = True
    body.ipos = [0, 0, 0]
    body.mass = p.ball_mass
    body.inertia = [i_ball, i_ball, i_ball]
    body.add_geom(
        name="ball",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[p.ball_radius, 0, 0],
        rgba=list(BALL_RGBA),
        contype=BALL_BIT,
        conaffinity=aff,
        condim=1 if cfg.fidelity == "planar" else 3,
        friction=[0.8, 0.005, 0.0001],
    )


def _wall(spec, name, p0, p1, z, contype=WALL_BIT, height=WALL_VISUAL_HEIGHT):
    """A capsule wall from p0 to p1 (x, y) at height z, of collision kind `contype`, plus a drawn
    box `height` tall."""
    body = spec.worldbody
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[p0[0], p0[1], z, p1[0], p1[1], z],
        size=[WALL_RADIUS, 0, 0],
        contype=contype,
        conaffinity=0,
        condim=1,
        priority=1,
        group=3,
        rgba=[0, 0, 0, 0],
    )
    center = [(p0[0] + p1[0]) / 2, (p0[1] + p1[1]) / 2, height / 2]
    half_len = 0.5 * float(np.hypot(p1[0] - p0[0], p1[1] - p0[1])) + WALL_RADIUS
    angle = float(np.arctan2(p1[1] - p0[1], p1[0] - p0[0]))
    body.add_geom(
        name=f"{name}_vis",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=center,
        size=[half_len, WALL_RADIUS, height / 2],
        euler=[0, 0, np.degrees(angle)],
        material="wall",
        contype=0,
        conaffinity=0,
        group=1,
    )


def _add_walls(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    x0, x1, y0, y1 = robot.ARENA_BOUNDS
    z = cfg.params.ball_radius
    # Robot walls: ROBOT_WALL_MARGIN outside the boundary (in the pursuit arena they stop a ball too).
    xo, yo = x1 + ROBOT_WALL_MARGIN + WALL_RADIUS, y1 + ROBOT_WALL_MARGIN + WALL_RADIUS
    outer = WALL_BIT | (BALL_WALL_BIT if cfg.arena == "pursuit" else 0)
    _wall(spec, "wall_top", (-xo, yo), (xo, yo), z, outer)
    _wall(spec, "wall_bottom", (-xo, -yo), (xo, -yo), z, outer)
    _wall(spec, "wall_left", (-xo, -yo), (-xo, yo), z, outer)
    _wall(spec, "wall_right", (xo, -yo), (xo, yo), z, outer)
    if cfg.arena == "pursuit":
        return
    # Ball walls (soccer), their inner faces on the boundary: low boards robots drive across.
    ym, xm = y1 + WALL_RADIUS, x1 + WALL_RADIUS
    ball_wall = functools.partial(_wall, z=z, contype=BALL_WALL_BIT, height=BALL_WALL_VISUAL_HEIGHT)
    ball_wall(spec, "field_top", (x0 - WALL_RADIUS, ym), (x1 + WALL_RADIUS, ym))
    ball_wall(spec, "field_bottom", (x0 - WALL_RADIUS, -ym), (x1 + WALL_RADIUS, -ym))
    gx, gw = cfg.field_half_length, cfg.goal_width / 2
    for sign, side in ((1, "right"), (-1, "left")):
        # Goal line with its mouth, then the goal box out to the Robotarium boundary.
        ball_wall(spec, f"line_{side}_top", (sign * gx, gw), (sign * gx, ym))
        ball_wall(spec, f"line_{side}_bottom", (sign * gx, -gw), (sign * gx, -ym))
        ball_wall(spec, f"goal_{side}_back", (sign * xm, -gw), (sign * xm, gw))
        ball_wall(spec, f"goal_{side}_top", (sign * gx, gw), (sign * xm, gw))
        ball_wall(spec, f"goal_{side}_bottom", (sign * gx, -gw), (sign * xm, -gw))
        # The net: a drawn floor patch inside the goal.
        spec.worldbody.add_geom(
            name=f"goal_{side}_area",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[sign * (gx + xm) / 2, 0, 0.0005],
            size=[(xm - gx) / 2, gw, 0.0005],
            material="goal",
            contype=0,
            conaffinity=0,
            group=1,
        )


def _set_options(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """Solver, integrator and enabled physics of the arena spec; the floor's contacts."""
    opt = spec.option
    opt.timestep = robot.CONTROL_DT / cfg.n_substeps
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    opt.iterations, opt.ls_iterations = cfg.n_solver_iterations
    # Springs stay enabled (every stiffness is zero): MJX's passive.py zeroes ALL passive forces,
    # the ball's damping included, when mjDSBL_SPRING or mjDSBL_DAMPER is set, where C MuJoCo
    # drops only the springs; with the bit set the ball never slowed down under MJX.
    disable = (
        mujoco.mjtDisableBit.mjDSBL_EQUALITY
        | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS
        | mujoco.mjtDisableBit.mjDSBL_LIMIT
    )
    if cfg.fidelity == "planar":
        disable |= mujoco.mjtDisableBit.mjDSBL_GRAVITY
    opt.disableflags = int(disable)
    floor = spec.geom("floor")
    if cfg.fidelity == "wheeled":
        floor.contype = FLOOR_BIT
        floor.conaffinity = 0
        floor.condim = 3
        floor.friction = [1.0, 0.005, 0.0001]


@functools.lru_cache(maxsize=32)
def build(cfg: SceneConfig) -> Scene:
    """Compile the scene for `cfg` (cached: configs are frozen and hashable)."""
    cfg.validate()
    spec = _asset_spec("arena.xml")
    _set_options(spec, cfg)
    asset = "robot_planar.xml" if cfg.fidelity == "planar" else "robot_wheeled.xml"
    names = []
    for i in range(cfg.n_robots):
        team = "blue" if i < cfg.n_blue else "red"
        idx = i if i < cfg.n_blue else i - cfg.n_blue
        child = _asset_spec(asset)
        _configure_robot(child, cfg, TEAM_RGBA[team])
        prefix = f"{team}{idx}/"
        frame = spec.worldbody.add_frame(pos=[0, 0, 0])
        spec.attach(child, prefix=prefix, frame=frame)
        names.append(prefix)
    if cfg.ball:
        _add_ball(spec, cfg)
    _add_walls(spec, cfg)
    model = spec.compile()
    if cfg.ball and cfg.fidelity == "wheeled":
        # Rolling resistance of the free ball: viscous damping on its linear dofs only, scaled by
        # the rolling ball's effective mass (m + I / r^2 = 1.4 m) so that it slows down with the
        # same time constant as the planar ball.
        adr = model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "ball_root")]
        model.dof_damping[adr : adr + 3] = 1.4 * cfg.params.ball_damping
        model.dof_damping[adr + 3 : adr + 6] = 0.0

    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    def aid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

    def gid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    first_joint = "x" if cfg.fidelity == "planar" else "root"
    joints = [jid(p + first_joint) for p in names]
    ball_q = ball_v = ball_geom = ball_body = -1
    if cfg.ball:
        bj = jid("ball_x" if cfg.fidelity == "planar" else "ball_root")
        ball_q, ball_v = int(model.jnt_qposadr[bj]), int(model.jnt_dofadr[bj])
        ball_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ball")
        ball_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ball")
    return Scene(
        config=cfg,
        model=model,
        robot_qpos_adr=np.array([model.jnt_qposadr[j] for j in joints], np.int32),
        robot_qvel_adr=np.array([model.jnt_dofadr[j] for j in joints], np.int32),
        drive_actuator=np.array([[aid(p + "drive_l"), aid(p + "drive_r")] for p in names], np.int32),
        grip_actuator=np.array([[aid(p + "grip_l"), aid(p + "grip_r")] for p in names], np.int32),
        tyre_geom=np.array([[gid(p + "tyre_l"), gid(p + "tyre_r")] for p in names], np.int32),
        hull_geom=np.array([gid(p + "hull") for p in names], np.int32),
        robot_body=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p + "chassis") for p in names], np.int32
        ),
        ball_qpos_adr=ball_q,
        ball_qvel_adr=ball_v,
        ball_geom=ball_geom,
        ball_body=ball_body,
        team=np.array([0] * cfg.n_blue + [1] * cfg.n_red, np.int32),
    )
