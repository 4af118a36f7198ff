"""The export's model of magic_mj's robot response (`world.motor_step`, issue 35's gap study): the
commands an exported experiment sends move V2's kinematic unicycles as MJX moves the robots the
policy was trained on, and its observed velocities are MJX's."""

import numpy as np
import pytest

from magic_mj import robot
from magic_mj.robotarium import export, world

MJX_TRACE = (
    # wheels (left, right) rad/s held one 0.033 s control step -> MJX's pose (x, y, yaw) and body
    # speeds (forward m/s, yaw rate rad/s) after it. Measured with `magic_mj.physics.Physics.step`
    # (MJX, float32) on the planar soccer scene with one robot, from rest at (0.1, -0.2, 0.7), on
    # 2026-12-22 (`test_the_mjx_trace_is_mjx`, slow, measures it again).
    (12.5, 12.5, 0.102202, -0.198145, 0.700000, 0.119072, 0.000000),
    (12.5, 12.5, 0.106098, -0.194863, 0.700000, 0.167253, -0.000000),
    (12.5, 12.5, 0.110680, -0.191004, 0.700000, 0.186749, -0.000000),
    (-7.5, -7.5, 0.112017, -0.189878, 0.700000, 0.004150, -0.000000),
    (-7.5, -7.5, 0.110755, -0.190941, 0.700000, -0.069764, -0.000000),
    (-7.5, -7.5, 0.108441, -0.192890, 0.700000, -0.099672, -0.000000),
    (12.5, 6.25, 0.108679, -0.192699, 0.681211, 0.048971, -0.737041),
    (12.5, 6.25, 0.111080, -0.190786, 0.652640, 0.109105, -0.903691),
    (12.5, 6.25, 0.114428, -0.188268, 0.621857, 0.133429, -0.941372),
    (-6.25, 6.25, 0.116439, -0.186813, 0.646943, 0.053982, 1.261232),
    (-6.25, 6.25, 0.117236, -0.186202, 0.701260, 0.021825, 1.759255),
    (-6.25, 6.25, 0.117544, -0.185937, 0.762186, 0.008821, 1.871862),
    (12.5, 0.0, 0.118703, -0.184829, 0.749449, 0.063100, -1.050842),
    (12.5, 0.0, 0.120640, -0.183075, 0.697924, 0.085028, -1.711685),
    (12.5, 0.0, 0.122983, -0.181169, 0.637629, 0.093876, -1.861106),
    (0.0, 0.0, 0.124388, -0.180133, 0.612930, 0.037976, -0.420809),
    (0.0, 0.0, 0.124966, -0.179726, 0.607346, 0.015366, -0.095148),
)
START = (0.1, -0.2, 0.7)


def _motor():
    p = robot.PhysicalParams()
    return {"mass": p.robot_mass, "inertia_z": p.inertia_z(), "gain": p.motor_gain, "force_limit": p.force_limit(),
            "substeps": 3}  # fmt: skip


def _unicycle_step(pose, v, w, dt=robot.CONTROL_DT):
    """V2's `Robotarium.step` for one robot: an Euler step of the unicycle from `pose`."""
    x, y, th = pose
    return np.array([x + dt * v * np.cos(th), y + dt * v * np.sin(th), float(world.wrap(th + dt * w))])


def _replay(send):
    """Per control step of MJX_TRACE, from MJX's pose before it: the pose error [m] and heading
    error [rad] of V2's unicycle under the command `send(state, wheels)` -> (state, (v, w))."""
    state, pose, errors = np.zeros((1, 2)), np.array(START), []
    for row in MJX_TRACE:
        wheels, mjx_pose = np.array([row[:2]]), np.array(row[2:5])
        state, (v, w) = send(state, wheels)
        moved = _unicycle_step(pose, v, w)
        errors.append((np.hypot(*(moved[:2] - mjx_pose[:2])), abs(float(world.wrap(moved[2] - mjx_pose[2])))))
        pose = mjx_pose
    return np.array(errors)


def _modelled(state, wheels):
    state, uni = world.motor_step(
        state, wheels, _motor(), robot.WHEEL_RADIUS, robot.AXLE_LENGTH, robot.CONTROL_DT
    )
    return state, uni[0]


def _clipped_command(state, wheels):  # what the export sent before the motor model
    v, w = robot.diff_to_uni(wheels[0, 0], wheels[0, 1])
    return state, (v, w)


def test_motor_step_speeds_are_mjx_speeds():
    state = np.zeros((1, 2))
    for row in MJX_TRACE:
        state, _ = world.motor_step(
            state, np.array([row[:2]]), _motor(), robot.WHEEL_RADIUS, robot.AXLE_LENGTH, robot.CONTROL_DT
        )
        np.testing.assert_allclose(state[0], row[5:7], atol=2e-4)


def test_modelled_commands_move_v2_robots_as_mjx_moves_them():
    new = _replay(_modelled)
    assert new[:, 0].max() < 1e-4 and new[:, 1].max() < 1e-4  # metres, radians per 0.033 s step
    old = _replay(_clipped_command)
    assert old[:, 0].max() > 3e-3 and old[:, 1].max() > 3e-2  # the instant response misses by mm and degrees


def test_motor_step_is_batched_and_settles_on_the_commanded_motion():
    table = np.array([[12.5, 12.5], [-12.5, 12.5], [6.25, 12.5], [-7.5, -7.5], [0.0, 0.0]])
    state = np.zeros((5, 2))
    for _ in range(30):  # 1 s
        state, uni = world.motor_step(
            state, table, _motor(), robot.WHEEL_RADIUS, robot.AXLE_LENGTH, robot.CONTROL_DT
        )
    assert state.shape == uni.shape == (5, 2)
    v, w = robot.diff_to_uni(table[:, 0], table[:, 1])
    np.testing.assert_allclose(state, np.stack([v, w], 1), atol=1e-6)
    np.testing.assert_allclose(uni, np.stack([v, w], 1), atol=1e-6)


def test_export_carries_the_motor_model():
    import magic_mj

    env = magic_mj.make("soccer-3v2", kind="discrete")
    motor = export.task_config(env)["robot"]["motor"]
    assert set(motor) == set(world.MOTOR_FIELDS)
    assert motor == pytest.approx({**_motor(), "substeps": env.scene.config.n_substeps})


@pytest.mark.slow
def test_the_mjx_trace_is_mjx():
    import jax
    import jax.numpy as jnp

    from magic_mj import scene as scene_lib
    from magic_mj.physics import Physics

    ph = Physics(scene_lib.build(scene_lib.SceneConfig(arena="soccer", n_blue=1, n_red=0, ball=False)))
    step = jax.jit(ph.step)
    state = ph.make_state(jnp.array([START]))
    for row in MJX_TRACE:
        state = step(state, jnp.asarray([row[:2]], jnp.float32))
        pose = np.asarray(ph.robot_poses(state), np.float64)[0]
        v = np.asarray(ph.robot_velocities(state), np.float64)[0]
        fwd = v[0] * np.cos(pose[2]) + v[1] * np.sin(pose[2])
        np.testing.assert_allclose([*pose, fwd, v[2]], row[2:], atol=2e-5)
