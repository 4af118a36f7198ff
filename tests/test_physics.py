"""Robot physics against the GRITSbot X's published numbers, MJX against C MuJoCo, planar
against wheeled.

One jitted step per fidelity (module-scoped fixtures), reused by every test.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from magic_mj import feasibility, robot, scene
from magic_mj.physics import CpuPhysics, Physics, PhysicsState

R_HULL = robot.ROBOT_DIAMETER / 2
X_MAX, Y_MAX = robot.ARENA_BOUNDS[1], robot.ARENA_BOUNDS[3]
REACH = scene.ROBOT_WALL_MARGIN - R_HULL
"""m, how far past the boundary line a robot centre gets before its hull meets the outer wall."""


class Rig:
    """A 5-robot soccer scene with its jitted step and a C MuJoCo twin."""

    def __init__(self, fidelity):
        self.scene = scene.build(scene.SceneConfig(fidelity=fidelity))
        self.phys = Physics(self.scene)
        # The C MuJoCo twin runs the full solver (4 Newton iterations, 8 line-search steps), so the
        # MJX-vs-C tests also check that the training scene's `scene.DEFAULT_SOLVER` (planar: 1, 4)
        # gives the physics of a converged solve.
        self.cpu = CpuPhysics(
            scene.build(scene.SceneConfig(fidelity=fidelity, solver_iterations=4, solver_ls_iterations=8))
        )
        self.step = jax.jit(self.phys.step)
        chunk = 250

        def run_chunk(ps, cmds):
            def body(ps, c):
                ps = self.phys.step(ps, c)
                return ps, (self.phys.robot_poses(ps), self.phys.ball_position(ps), self._speeds(ps))

            return jax.lax.scan(body, ps, cmds)

        self.chunk = chunk
        self.run_chunk = jax.jit(run_chunk)

    def _speeds(self, ps):
        """[2]: the fastest robot's linear speed and the ball's, m/s."""
        v = self.phys.robot_velocities(ps)
        return jnp.stack(
            [jnp.max(jnp.linalg.norm(v[:, :2], axis=1)), jnp.linalg.norm(self.phys.ball_velocity(ps))]
        )

    def state(self, poses, ball=(0.0, -0.8)):
        return self.phys.make_state(jnp.asarray(poses, jnp.float32), jnp.asarray(ball, jnp.float32))

    def drive(self, ps, cmd, n):
        """Hold `cmd` [5, 2] for n control steps; returns (state, poses [n, 5, 3])."""
        poses = []
        for _ in range(n):
            ps = self.step(ps, jnp.asarray(cmd, jnp.float32))
            poses.append(np.asarray(self.phys.robot_poses(ps)))
        return ps, np.array(poses)


# Robots far apart: 0 drives forward, 1 spins in place, the others idle.
SPREAD = [[-1.2, 0.6, 0.0], [0.5, 0.5, 0.3], [-0.5, -0.5, 0.0], [1.0, -0.5, 0.0], [0.0, 0.0, 0.0]]
FULL = robot.MAX_WHEEL_SPEED


@pytest.fixture(scope="module", params=["planar", "wheeled"])
def rig(request):
    return Rig(request.param)


@pytest.fixture(scope="module")
def planar():
    return Rig("planar")


@pytest.fixture(scope="module")
def wheeled():
    return Rig("wheeled")


def test_top_speed_and_turn_rate(rig):
    cmd = np.zeros((5, 2))
    cmd[0] = [FULL, FULL]
    cmd[1] = [-FULL, FULL]
    ps, poses = rig.drive(rig.state(SPREAD), cmd, 45)  # 1.5 s: well past spin-up
    vel = np.asarray(rig.phys.robot_velocities(ps))
    speed = np.hypot(vel[0, 0], vel[0, 1])
    assert abs(speed - robot.MAX_LINEAR_SPEED) <= 0.03 * robot.MAX_LINEAR_SPEED, speed
    # ...and it goes straight along its heading.
    assert abs(poses[-1, 0, 1] - SPREAD[0][1]) < 0.005
    assert abs(vel[1, 2] - robot.MAX_TURN_RATE) <= 0.05 * robot.MAX_TURN_RATE, vel[1, 2]
    # Turning in place does not translate.
    assert np.linalg.norm(poses[-1, 1, :2] - np.array(SPREAD[1][:2])) < 0.01
    # Idle robots stay put.
    np.testing.assert_allclose(poses[-1, 2:, :2], np.array(SPREAD)[2:, :2], atol=1e-4)


def test_robot_pushes_ball(rig):
    start = [[0.0, 0.0, 0.0], [-1.0, 0.7, 0.0], [-1.0, -0.7, 0.0], [1.0, 0.7, 0.0], [1.0, -0.7, 0.0]]
    ball0 = np.array([0.1, 0.0])
    ps = rig.state(start, ball0)
    cmd = np.zeros((5, 2))
    cmd[0] = [FULL, FULL]
    ps, _ = rig.drive(ps, cmd, 30)
    ball = np.asarray(rig.phys.ball_position(ps))
    assert ball[0] - ball0[0] > 0.1, ball
    # The ball stays in front of the pushing robot, not inside it.
    robot0 = np.asarray(rig.phys.robot_poses(ps))[0]
    assert ball[0] - robot0[0] > R_HULL


def test_ball_damping_mjx_equals_c_mujoco(rig):
    """A ball rolled at 0.6 m/s slows down under MJX exactly as in C MuJoCo, with the documented
    time constant ball_mass / ball_damping (0.9 s).

    MJX's passive.py drops every passive force, damping included, when mjDSBL_SPRING is set (C
    MuJoCo drops only springs): the ball then kept 0.600 m/s for 3.3 s under MJX.
    Tolerances: MJX vs C MuJoCo 2% of the speed at every one of 100 control steps (measured 1e-6,
    float32 rounding only: no contacts). Against the time constant: the implicit integrator damps
    each substep by 1 / (1 + h / tau), whose product over 300 substeps of 11 ms lies 2.2% above
    exp(-t / tau) at 3.3 s; 3% leaves room for that and for the wheeled ball's rolling contact.
    """
    tau = rig.scene.config.params.ball_mass / rig.scene.config.params.ball_damping
    ps = rig.state(SPREAD, (-0.3, -0.8))
    adr = rig.scene.ball_qvel_adr
    qvel = ps.qvel.at[adr].set(0.6)
    if not rig.phys.planar:  # rolling without slip: spin about +y at v / r
        qvel = qvel.at[adr + 4].set(0.6 / rig.scene.config.params.ball_radius)
    ps = ps.replace(qvel=qvel)
    rig.cpu.set_state(jax.tree.map(np.asarray, ps))
    cpu = []
    for _ in range(100):
        rig.cpu.step(np.zeros((5, 2)))
        cpu.append(np.linalg.norm(rig.cpu.data.qvel[adr : adr + 2]))
    _, (_, _, speeds) = rig.run_chunk(ps, jnp.zeros((rig.chunk, 5, 2)))
    mjx_speed, cpu = np.asarray(speeds)[:100, 1], np.array(cpu)
    t = robot.CONTROL_DT * np.arange(1, 101)
    print(
        f"ball speed after 1 s / 3.3 s: MJX {mjx_speed[29]:.4f} / {mjx_speed[99]:.4f}, C {cpu[29]:.4f} / {cpu[99]:.4f}"
    )
    np.testing.assert_allclose(mjx_speed, cpu, rtol=0.02)
    np.testing.assert_allclose(cpu, 0.6 * np.exp(-t / tau), rtol=0.03)
    np.testing.assert_allclose(mjx_speed, 0.6 * np.exp(-t / tau), rtol=0.03)


def random_commands(rng, n_steps, hold=30):
    """Random wheel commands held for `hold` control steps, biased forward so robots travel."""
    n_blocks = -(-n_steps // hold)
    blocks = rng.uniform(-FULL, FULL, (n_blocks, 5, 2))
    blocks[..., :] += 0.5 * FULL
    return np.clip(np.repeat(blocks, hold, axis=0)[:n_steps], -FULL, FULL).astype(np.float32)


def _check_drive(poses, ball, speed):
    """poses [T, 5, 3], ball [T, 2], speed [T, 2] -> (min hull gap, max |x|,|y|, max speeds)."""
    assert np.all(np.isfinite(poses)) and np.all(np.isfinite(speed)) and np.all(np.isfinite(ball))
    d = np.linalg.norm(poses[:, :, None, :2] - poses[:, None, :, :2], axis=-1)
    d[:, np.arange(5), np.arange(5)] = np.inf
    return d.min(), np.abs(poses[..., :2]).max(axis=(0, 1)), speed.max(axis=0)


def _assert_drive(min_gap, max_abs, speeds):
    # Every robot centre stays inside the outer walls (a hull's soft contact, 5 mm at most).
    assert max_abs[0] <= X_MAX + REACH + 0.005 and max_abs[1] <= Y_MAX + REACH + 0.005, max_abs
    # Hulls may overlap by the soft contacts' penetration (mm), never pass through each other.
    assert min_gap > 2 * R_HULL - 0.01, min_gap
    # No energy blow-up: robots never exceed their top speed by more than a push, and the ball,
    # which a robot can pinch against a wall or another robot, stays below 10x that speed.
    assert speeds[0] < 1.5 * robot.MAX_LINEAR_SPEED, speeds
    assert speeds[1] < 10 * robot.MAX_LINEAR_SPEED, speeds


def test_long_random_drive_stays_finite_inside_and_solid(rig):
    """5,000 control steps of random held wheel commands: in C MuJoCo for the full length, and in
    MJX for 5,000 (planar) / 1,000 (wheeled, 12x the substeps) steps of the same commands."""
    rng = np.random.default_rng(1)
    n_steps = 5000
    cmds = random_commands(rng, n_steps)
    ps = rig.state(SPREAD, (0.3, 0.3))
    # C MuJoCo, the whole 5,000 steps.
    rig.cpu.set_state(jax.tree.map(np.asarray, ps))
    trace = []
    for k in range(n_steps):
        rig.cpu.step(cmds[k])
        if k % 5 == 0:
            s = jax.tree.map(jnp.asarray, rig.cpu.state())
            trace.append(
                (
                    np.asarray(rig.phys.robot_poses(s)),
                    np.asarray(rig.phys.ball_position(s)),
                    np.asarray(rig._speeds(s)),
                )
            )
    _assert_drive(*_check_drive(*(np.array(x) for x in zip(*trace, strict=True))))
    # MJX on the same commands.
    mjx_steps = n_steps if rig.phys.planar else 1000
    min_gap, max_abs, speeds = np.inf, np.zeros(2), np.zeros(2)
    for k in range(0, mjx_steps, rig.chunk):
        ps, (poses, ball, speed) = rig.run_chunk(ps, jnp.asarray(cmds[k : k + rig.chunk]))
        g, a, sp = _check_drive(np.asarray(poses), np.asarray(ball), np.asarray(speed))
        assert np.all(np.isfinite(np.asarray(ps.qvel)))
        min_gap, max_abs, speeds = min(min_gap, g), np.maximum(max_abs, a), np.maximum(speeds, sp)
    _assert_drive(min_gap, max_abs, speeds)


def test_mjx_matches_c_mujoco(rig):
    """100 control steps with contacts: robot 0 pushes the ball, robots 2 and 3 meet head-on with
    a 6 cm offset and glance off each other, robot 1 spins.

    Tolerance: 1 cm and 0.02 rad (measured: planar 4 mm, wheeled 6 mm, from the ball pushed
    along by robot 0; docs/physics.md). MJX runs in float32 against C MuJoCo's float64; contacts
    amplify the rounding differences a little. (A ball pinched between two robots closing at full
    speed is chaotic in the wheeled model and is deliberately not part of this check.)
    """
    start = [[0.0, 0.0, 0.0], [0.8, -0.5, 0.0], [-0.8, 0.5, 0.0], [-0.3, 0.56, np.pi], [1.0, 0.7, 0.0]]
    ps = rig.state(start, (0.12, 0.0))
    cmd = np.zeros((5, 2), np.float32)
    cmd[0] = [FULL, FULL]
    cmd[1] = [-FULL, FULL * 0.7]
    cmd[2] = [FULL, FULL]
    cmd[3] = [FULL, FULL]
    rig.cpu.set_state(PhysicsState(*(np.asarray(x) for x in (ps.qpos, ps.qvel, ps.qacc_warmstart))))
    worst = np.zeros(3)
    min_gap = np.inf
    for _ in range(100):
        ps = rig.step(ps, jnp.asarray(cmd))
        rig.cpu.step(cmd)
        mjx_pose = np.asarray(rig.phys.robot_poses(ps))
        cpu_pose = np.asarray(rig.phys.robot_poses(jax.tree.map(jnp.asarray, rig.cpu.state())))
        err = np.abs(mjx_pose - cpu_pose)
        err[:, 2] = np.abs(np.angle(np.exp(1j * (mjx_pose[:, 2] - cpu_pose[:, 2]))))
        worst = np.maximum(worst, err.max(axis=0))
        min_gap = min(min_gap, np.linalg.norm(mjx_pose[2, :2] - mjx_pose[3, :2]))
    print(f"MJX vs C MuJoCo worst error over 100 steps: {worst}")
    assert worst[0] < 1e-2 and worst[1] < 1e-2 and worst[2] < 0.02, worst
    # The scenario really had contact: robots 2 and 3 touched, and the ball was pushed.
    assert min_gap < 2 * R_HULL + 1e-3
    assert float(rig.phys.ball_position(ps)[0]) > 0.3


def _state_tolerances(model):
    """Per-coordinate MJX-vs-C MuJoCo tolerances: (qpos [nq], qvel [nv]).

    Positions 5 mm: the largest measured error, 2.9 mm, is a planar robot pressed into a wall at
    full speed and sliding along it; its place is a balance of a stiff servo and a soft contact that
    the 4-iteration solver settles a little differently in float32 and float64 (mm of contact
    depth). Angles and quaternion components 0.01 rad (measured <= 1.4e-3: a wheel's angle).
    Linear velocities 0.05 m/s (measured 0.026, the same wall-pressed robot) and angular 0.1 rad/s
    (measured 0.02, a wheel of that robot): a quarter of top speed and under 1% of the wheel limit.
    """
    qtol, vtol = np.zeros(model.nq), np.zeros(model.nv)
    for j in range(model.njnt):
        qa, va, kind = model.jnt_qposadr[j], model.jnt_dofadr[j], model.jnt_type[j]
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            qtol[qa : qa + 7] = [0.005] * 3 + [0.01] * 4
            vtol[va : va + 6] = [0.05] * 3 + [0.1] * 3
        elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
            qtol[qa], vtol[va] = 0.005, 0.05
        else:
            qtol[qa], vtol[va] = 0.01, 0.1
    assert np.all(qtol > 0) and np.all(vtol > 0)  # every coordinate is compared
    return qtol, vtol


def test_mjx_matches_c_mujoco_whole_state(rig):
    """Every qpos and qvel (robots, their wheels, the ball) of MJX against C MuJoCo over 100
    control steps with robot-ball and robot-wall contacts: robot 0 pushes the ball, robot 4 drives
    into the outer wall at a 0.3 rad angle and slides along it, robot 1 spins, robots 2 and 3
    drive free. Robot-robot shoves are in the pose test above: in the wheeled model they set the
    tyres stick-slipping, and wheel speeds in a shove differ by rad/s between float32 and float64.
    Tolerances: `_state_tolerances`."""
    start = [[0.0, 0.0, 0.0], [0.8, -0.5, 0.0], [-0.8, 0.5, 0.0], [-0.3, -0.56, np.pi], [1.45, 0.7, 0.3]]
    ps = rig.state(start, (0.12, 0.0))
    cmd = np.full((5, 2), FULL, np.float32)
    cmd[1] = [-FULL, FULL * 0.7]
    rig.cpu.set_state(jax.tree.map(np.asarray, ps))
    qtol, vtol = _state_tolerances(rig.scene.model)
    worst_q, worst_v = np.zeros(rig.scene.model.nq), np.zeros(rig.scene.model.nv)
    x4 = []
    for _ in range(100):
        ps = rig.step(ps, jnp.asarray(cmd))
        rig.cpu.step(cmd)
        worst_q = np.maximum(worst_q, np.abs(np.asarray(ps.qpos) - rig.cpu.data.qpos))
        worst_v = np.maximum(worst_v, np.abs(np.asarray(ps.qvel) - rig.cpu.data.qvel))
        x4.append(float(rig.phys.robot_poses(ps)[4, 0]))
    print(f"MJX vs C MuJoCo, whole state: qpos {worst_q.max():.2e}, qvel {worst_v.max():.2e}")
    assert np.all(worst_q <= qtol), np.flatnonzero(worst_q > qtol)
    assert np.all(worst_v <= vtol), np.flatnonzero(worst_v > vtol)
    # The contacts happened: the ball was pushed, robot 4 crossed the boundary and met the wall.
    assert float(rig.phys.ball_position(ps)[0]) > 0.3
    assert X_MAX < max(x4) < X_MAX + REACH + 0.005 and abs(x4[-1] - x4[-10]) < 0.002


def test_robot_walls_outside_the_boundary_ball_walls_on_it(rig):
    """Robots cross the Robotarium boundary (the check fires and is counted) and are stopped by
    the outer walls; they drive across the goal line. The ball is kept by its own walls and still
    enters a goal."""
    start = [[1.3, 0.6, 0.0], [0.5, 0.5, 0.3], [-0.5, -0.7, -np.pi / 2], [1.0, -0.5, 0.0], [0.0, 0.0, 0.0]]
    ps = rig.state(start, (1.2, 0.0))
    ps = ps.replace(qvel=ps.qvel.at[rig.scene.ball_qvel_adr].set(0.6))
    cmd = np.zeros((rig.chunk, 5, 2), np.float32)
    cmd[:, [0, 2]] = FULL
    ps, (poses, ball, _) = rig.run_chunk(ps, jnp.asarray(cmd))
    poses, ball = np.asarray(poses), np.asarray(ball)
    # Robot 0 crosses the goal line (a ball wall) at y = 0.6, then the boundary, and stops at the
    # outer wall; robot 2 does the same through the bottom boundary.
    assert X_MAX < poses[:, 0, 0].max() <= X_MAX + REACH + 0.003
    assert -Y_MAX - REACH - 0.003 <= poses[:, 2, 1].min() < -Y_MAX
    np.testing.assert_allclose(np.asarray(rig.phys.robot_velocities(ps))[[0, 2], :2], 0.0, atol=0.01)
    before = np.concatenate([np.asarray(start)[None], poses[:-1]])
    counts = feasibility.trajectory_counts(jnp.asarray(before), jnp.asarray(cmd))
    assert float(counts["boundary"]) > 100, counts  # control steps with a robot out of bounds
    # The ball enters the goal (wholly past the line) and the goal's back wall stops it.
    r = rig.scene.config.params.ball_radius
    gx = rig.scene.config.field_half_length
    assert ball[:, 0].max() > gx + r and ball[:, 0].max() < X_MAX - r + 0.003
    assert ball[-1, 0] > gx + r


def test_ball_wall_penetration_bounded_under_mjx(planar):
    """A ball shot at 2 m/s (ten times robot speed) into the top wall from 8 start points a
    fraction of a substep apart, every physics substep under MJX.

    Contacts are found at substep boundaries only, so the ball is first seen up to v h = 22 mm
    (2 m/s x 11 ms) inside the wall, by the phase of its start (measured 1.3 to 15.6 mm over these
    8 starts; the 2.5 mm once in the docs was one phase; C MuJoCo gives the same numbers to
    0.1 mm); the soft contact (time constant clamped to 2 h) then stops it within a substep. Bound
    asserted: v h + 2 mm, short of the ball's radius plus the wall's (31.5 mm), past which it would
    tunnel; and it comes back out.
    """
    sc, ph = planar.scene, planar.phys
    h, v = sc.model.opt.timestep, 2.0
    r = sc.config.params.ball_radius

    def shot(y0):
        ps = ph.make_state(jnp.asarray(SPREAD, jnp.float32), jnp.stack([0.0, y0]))
        return ps.replace(qvel=ps.qvel.at[sc.ball_qvel_adr + 1].set(v))

    def substeps(ps):
        d = ph._data.replace(qpos=ps.qpos, qvel=ps.qvel, qacc_warmstart=ps.qacc_warmstart)

        def body(d, _):
            d = mjx.step(ph.model, d)
            return d, d.qpos[sc.ball_qpos_adr + 1 : sc.ball_qpos_adr + 2]

        d, y = jax.lax.scan(body, d, None, length=20 * ph.n_substeps)
        return y[:, 0], d.qvel[sc.ball_qvel_adr + 1]

    y0 = 0.7 + jnp.linspace(0.0, v * h, 8, endpoint=False)
    y, vy_end = jax.jit(jax.vmap(lambda y0: substeps(shot(y0))))(y0)
    depth = np.asarray(y).max(axis=1) + r - Y_MAX
    print("ball past the wall face, mm:", np.round(1000 * depth, 1))
    assert depth.max() <= v * h + 0.002, depth
    assert depth.max() > 0.5 * v * h  # the sweep found a deep phase: the bound is tight
    assert np.all(np.asarray(vy_end) < 0)  # every ball rebounded


def test_planar_and_wheeled_agree(planar, wheeled):
    """The same 5.4 s command sequence (straight, arc, spin, arc, straight, spin back, arc) on both
    fidelities, compared at every control step.

    Heading tolerance 0.12 rad (measured max 0.085). The gap is made at command changes: the two
    models reach a new yaw rate at different times (from rest the wheeled robot spins up 14 ms
    sooner, reversing a wheel it is 16 ms later: its wheels have inertia and its tyres slip), so a
    change of yaw rate dw moves the gap by up to |dw| x 16 ms. Here the arc and the spin that
    follows (0.95 + 4.76 rad/s) add up to 0.09 rad, the later changes reverse direction and partly
    undo it; the wheeled robot's 0.5% slower steady turning (3.789 against 3.810 rad/s) adds at
    most 0.03 rad over the 5.7 rad turned. Position tolerance 4 cm: that heading gap over the
    0.4 m driven after it.
    """
    seq = [
        ([FULL, FULL], 30),
        ([0.5 * FULL, FULL], 20),
        ([FULL, -FULL], 10),
        ([FULL, 0.3 * FULL], 31),
        ([FULL, FULL], 20),
        ([-FULL, FULL], 12),
        ([0.6 * FULL, FULL], 40),
    ]
    out = {}
    for name, r in (("planar", planar), ("wheeled", wheeled)):
        ps, path = r.state(SPREAD), []
        for wheels, n in seq:
            cmd = np.zeros((5, 2))
            cmd[0] = wheels
            ps, poses = r.drive(ps, cmd, n)
            path.append(poses[:, 0])
        out[name] = np.concatenate(path)
    p, w = out["planar"], out["wheeled"]
    heading_gap = np.abs(np.angle(np.exp(1j * (p[:, 2] - w[:, 2]))))
    position_gap = np.linalg.norm(p[:, :2] - w[:, :2], axis=1)
    print(
        f"planar vs wheeled over 5.4 s: heading {heading_gap.max():.4f} rad, position {position_gap.max():.4f} m"
    )
    assert np.linalg.norm(p[-1, :2] - np.array(SPREAD[0][:2])) > 0.3  # a real path, not a standstill
    assert heading_gap.max() < 0.12, heading_gap.max()
    assert position_gap.max() < 0.04, position_gap.max()


def test_commands_beyond_the_wheel_limit_are_clipped(rig):
    """+-1000 rad/s wheel commands (80x the limit) through the public physics API, MJX and C
    MuJoCo: the same motion as +-12.5 rad/s, and the scene's kinetic energy stays that of robots
    at top speed (before the clip: 2.3e17 J, a robot at x = 128 m)."""
    rng = np.random.default_rng(5)
    huge = np.sign(rng.standard_normal((40, 5, 2))).astype(np.float32) * 1000.0
    ps0 = rig.state(SPREAD, (0.3, 0.3))
    energy = jax.jit(rig.phys.kinetic_energy)
    ps, at_limit, top = ps0, ps0, 0.0
    for k in range(40):
        ps = rig.step(ps, jnp.asarray(huge[k]))
        at_limit = rig.step(at_limit, jnp.asarray(huge[k] / 80.0))
        top = max(top, float(energy(ps)))
    np.testing.assert_allclose(np.asarray(ps.qpos), np.asarray(at_limit.qpos), atol=1e-5)
    # Five robots at 0.2 m/s and 3.81 rad/s hold about 0.04 J (wheels spinning: a little more).
    assert 0.0 < top < 0.1, top
    cpu_qpos = []
    for cmds in (huge, huge / 80.0):
        rig.cpu.set_state(jax.tree.map(np.asarray, ps0))
        for k in range(40):
            rig.cpu.step(cmds[k])
        cpu_qpos.append(rig.cpu.data.qpos.copy())
    np.testing.assert_array_equal(cpu_qpos[0], cpu_qpos[1])
    moved = (
        np.asarray(rig.phys.robot_poses(jax.tree.map(jnp.asarray, rig.cpu.state())))[:, :2]
        - np.array(SPREAD)[:, :2]
    )
    assert np.linalg.norm(moved, axis=1).max() <= 40 * robot.CONTROL_DT * robot.MAX_LINEAR_SPEED + 0.005
    with pytest.raises(ValueError, match="NaN"):
        rig.cpu.step(np.full((5, 2), np.nan))


def test_bad_scene_config():
    with pytest.raises(ValueError, match="unknown fidelity"):
        scene.build(scene.SceneConfig(fidelity="hovercraft"))
    with pytest.raises(ValueError, match="at least one robot"):
        scene.build(scene.SceneConfig(n_blue=0, n_red=0))
