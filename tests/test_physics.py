"""Robot physics against the GRITSbot X's published numbers, MJX against C MuJoCo, planar
against wheeled.

One jitted step per fidelity (module-scoped fixtures), reused by every test.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj import robot, scene
from magic_mj.physics import CpuPhysics, Physics, PhysicsState

R_HULL = robot.ROBOT_DIAMETER / 2


class Rig:
    """A 5-robot soccer scene with its jitted step and a C MuJoCo twin."""

    def __init__(self, fidelity):
        self.scene = scene.build(scene.SceneConfig(fidelity=fidelity))
        self.phys = Physics(self.scene)
        self.cpu = CpuPhysics(self.scene)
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
        return jnp.stack([jnp.max(jnp.linalg.norm(v[:, :2], axis=1)), jnp.linalg.norm(self.phys.ball_velocity(ps))])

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
    print(f"ball speed after 1 s / 3.3 s: MJX {mjx_speed[29]:.4f} / {mjx_speed[99]:.4f}, C {cpu[29]:.4f} / {cpu[99]:.4f}")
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
    x_max, y_max = robot.ARENA_BOUNDS[1], robot.ARENA_BOUNDS[3]
    # Every robot centre stays inside the walls (at the Robotarium boundary) with its hull.
    assert max_abs[0] <= x_max and max_abs[1] <= y_max, max_abs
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
        s = jax.tree.map(jnp.asarray, rig.cpu.state())
        if k % 5 == 0:
            trace.append((np.asarray(rig.phys.robot_poses(s)), np.asarray(rig.phys.ball_position(s)), np.asarray(rig._speeds(s))))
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


def test_planar_and_wheeled_agree(planar, wheeled):
    """The same 3 s command sequence (straight, arc, spin, arc) on both fidelities.

    Tolerance: 3 cm in position and 0.06 rad in heading after 3 s (the wheeled robot's wheels
    slip slightly while spinning up, the planar one's contact points don't).
    """
    seq = [([FULL, FULL], 30), ([0.5 * FULL, FULL], 20), ([FULL, -FULL], 10), ([FULL, 0.3 * FULL], 31)]
    out = {}
    for name, r in (("planar", planar), ("wheeled", wheeled)):
        ps = r.state(SPREAD)
        for wheels, n in seq:
            cmd = np.zeros((5, 2))
            cmd[0] = wheels
            ps, _ = r.drive(ps, cmd, n)
        out[name] = np.asarray(r.phys.robot_poses(ps))[0]
    moved = np.linalg.norm(out["planar"][:2] - np.array(SPREAD[0][:2]))
    print("planar", out["planar"], "wheeled", out["wheeled"])
    assert moved > 0.3  # a real path, not a standstill
    assert np.linalg.norm(out["planar"][:2] - out["wheeled"][:2]) < 0.03, out
    assert abs(np.angle(np.exp(1j * (out["planar"][2] - out["wheeled"][2])))) < 0.06, out


def test_no_tunnelling_through_walls_at_speed(planar):
    """A ball shot at 2 m/s (10x robot speed) and a robot at full speed into walls stay inside."""
    start = [[1.45, 0.6, 0.0], [-1.0, 0.5, 0.0], [-1.0, -0.5, 0.0], [0.0, 0.5, 0.0], [0.0, -0.5, 0.0]]
    ps = planar.state(start, (1.3, 0.7))
    qvel = ps.qvel.at[planar.scene.ball_qvel_adr].set(2.0)
    ps = ps.replace(qvel=qvel)
    cmd = np.zeros((5, 2))
    cmd[0] = [FULL, FULL]
    ball_max = -np.inf
    for _ in range(30):
        ps = planar.step(ps, jnp.asarray(cmd, jnp.float32))
        ball_max = max(ball_max, float(planar.phys.ball_position(ps)[0]))
    assert ball_max < robot.ARENA_BOUNDS[1]
    assert float(planar.phys.robot_poses(ps)[0, 0]) < robot.ARENA_BOUNDS[1]


def test_bad_scene_config():
    with pytest.raises(ValueError, match="unknown fidelity"):
        scene.build(scene.SceneConfig(fidelity="hovercraft"))
    with pytest.raises(ValueError, match="at least one robot"):
        scene.build(scene.SceneConfig(n_blue=0, n_red=0))
