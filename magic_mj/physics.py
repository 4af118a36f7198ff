"""Physics of a scene: a pure, batched MJX step over a small state, and the same scene in C MuJoCo.

`PhysicsState` holds only what the next step needs (qpos, qvel and the solver's warm start);
every other `mjx.Data` field is recomputed by `mjx.step` from these, so a state is cheap to carry
through `lax.scan`, to store in reset pools and to replay for rendering. One control step of
`CONTROL_DT` (0.033 s) holds the wheel command for `n_substeps` physics steps.

Wheel commands are wheel angular speeds [rad/s], left then right, one row per robot. Both steppers
clip each wheel to +-`robot.MAX_WHEEL_SPEED` (12.5 rad/s), as the Robotarium's `_threshold` does,
so a command beyond the motors' limit can never drive the model past its top speed (at +-1000
rad/s the unclipped servos blew the wheeled model up). The env's action path clips first and reads
the commanded value for the Robotarium's wheel-limit check (`magic_mj.actions`, `feasibility`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from magic_mj import robot
from magic_mj.mjx_quiet import mjx
from magic_mj.scene import Scene


@struct.dataclass
class PhysicsState:
    qpos: jax.Array
    """[nq]"""
    qvel: jax.Array
    """[nv]"""
    qacc_warmstart: jax.Array
    """[nv] the solver's warm start from the previous step."""


def yaw_from_quat(quat):
    """Heading about +z of a (w, x, y, z) quaternion [..., 4] -> [...]."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_angle(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


class Physics:
    """MJX physics of one `Scene`. All methods are pure and jit/vmap-friendly.

    `model` arguments default to the nominal `self.model`; pass a (batched) randomized
    `mjx.Model` for domain randomization.
    """

    def __init__(self, scene: Scene):
        self.scene = scene
        self.mj_model = scene.model
        self.model = mjx.put_model(scene.model, impl="jax")
        self._data = mjx.make_data(self.model)
        self.n_robots = scene.n_robots
        self.n_substeps = scene.config.n_substeps
        self.planar = scene.fidelity == "planar"
        self._drive = jnp.asarray(scene.drive_actuator.reshape(-1))
        q0 = np.asarray(scene.model.qpos0, np.float32)
        self._qpos0 = jnp.asarray(q0)
        adr = scene.robot_qpos_adr
        vadr = scene.robot_qvel_adr
        if self.planar:
            self._pose_idx = jnp.asarray(adr[:, None] + np.arange(3)[None])
            self._vel_idx = jnp.asarray(vadr[:, None] + np.arange(3)[None])
        else:
            self._pos_idx = jnp.asarray(adr[:, None] + np.arange(3)[None])
            self._quat_idx = jnp.asarray(adr[:, None] + 3 + np.arange(4)[None])
            self._vel_idx = jnp.asarray(vadr[:, None] + np.arange(6)[None])
        self._chassis = jnp.asarray(scene.robot_body)
        self._drive_ids = jnp.asarray(scene.drive_actuator)
        self._grip_ids = jnp.asarray(scene.grip_actuator) if self.planar else None
        self._tyre_ids = None if self.planar else jnp.asarray(scene.tyre_geom)
        self.has_ball = scene.ball_qpos_adr >= 0
        if self.has_ball:
            self._ball_q = jnp.asarray(scene.ball_qpos_adr + np.arange(2))
            self._ball_v = jnp.asarray(scene.ball_qvel_adr + np.arange(2))

    # --- state construction -------------------------------------------------------------------
    def make_state(self, robot_poses: jax.Array, ball_xy: jax.Array | None = None) -> PhysicsState:
        """A state at rest with robots at `robot_poses` [n_robots, 3] (x, y, yaw) and the ball at
        `ball_xy` [2]."""
        qpos = self._qpos0
        if self.planar:
            qpos = qpos.at[self._pose_idx].set(robot_poses)
        else:
            z = jnp.full((self.n_robots, 1), robot.WHEEL_RADIUS)
            qpos = qpos.at[self._pos_idx].set(jnp.concatenate([robot_poses[:, :2], z], axis=1))
            half = robot_poses[:, 2] / 2
            quat = jnp.stack([jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.sin(half)], 1)
            qpos = qpos.at[self._quat_idx].set(quat)
        if self.has_ball and ball_xy is not None:
            qpos = qpos.at[self._ball_q].set(ball_xy)
        nv = self.mj_model.nv
        return PhysicsState(qpos=qpos, qvel=jnp.zeros(nv), qacc_warmstart=jnp.zeros(nv))

    # --- stepping -----------------------------------------------------------------------------
    def ctrl(self, wheel_cmd: jax.Array) -> jax.Array:
        """Wheel speeds [n_robots, 2] rad/s -> the model's ctrl vector [nu], each wheel clipped to
        +-MAX_WHEEL_SPEED; a NaN wheel gets 0 (under jit a bad command cannot raise)."""
        wheels = jnp.nan_to_num(jnp.asarray(wheel_cmd).reshape(-1), nan=0.0)
        return jnp.zeros(self.mj_model.nu).at[self._drive].set(robot.clip_wheels(wheels))

    def step(self, state: PhysicsState, wheel_cmd: jax.Array, model: mjx.Model | None = None) -> PhysicsState:
        """Advance one control step (n_substeps physics steps) holding `wheel_cmd` [n_robots, 2]
        rad/s, clipped per wheel to +-MAX_WHEEL_SPEED (`ctrl`)."""
        model = self.model if model is None else model
        d = self._data.replace(
            qpos=state.qpos, qvel=state.qvel, qacc_warmstart=state.qacc_warmstart, ctrl=self.ctrl(wheel_cmd)
        )

        def substep(d, _):
            return mjx.step(model, d), None

        d, _ = jax.lax.scan(substep, d, None, length=self.n_substeps)
        return PhysicsState(qpos=d.qpos, qvel=d.qvel, qacc_warmstart=d.qacc_warmstart)

    def randomized_model(self, s: dict[str, jax.Array]) -> mjx.Model:
        """The model with one environment's domain-randomization factors (`randomize.sample_scales`)
        applied; called inside vmap, it gives every environment its own model variant."""
        m = self.model
        mass, fric = s["mass"], s["friction"]
        body_mass = m.body_mass.at[self._chassis].multiply(mass)
        body_inertia = m.body_inertia.at[self._chassis].multiply(mass[:, None])
        dof_damping = m.dof_damping
        if self.has_ball:
            b = self.scene.ball_body
            body_mass = body_mass.at[b].multiply(s["ball_mass"])
            body_inertia = body_inertia.at[b].multiply(s["ball_mass"])
            dof_damping = dof_damping.at[self._ball_v].multiply(s["ball_damping"])
        gain = m.actuator_gainprm.at[self._drive_ids, 0].multiply(s["motor_gain"][:, None])
        bias = m.actuator_biasprm.at[self._drive_ids, 2].multiply(s["motor_gain"][:, None])
        limit = s["force_limit"]
        if self.planar:
            # Traction is friction-limited: its cap scales with friction and with the robot's weight.
            traction = (fric * mass)[:, None, None]
            frange = m.actuator_forcerange.at[self._drive_ids].multiply(traction * limit[:, None, None])
            frange = frange.at[self._grip_ids].multiply(traction)
            gear = m.actuator_gear.at[self._drive_ids, 0].divide(s["wheel_radius"])
            geom_friction = m.geom_friction
        else:
            frange = m.actuator_forcerange.at[self._drive_ids].multiply(limit[:, None, None])
            gear = m.actuator_gear
            geom_friction = m.geom_friction.at[self._tyre_ids, 0].multiply(fric[:, None])
        return m.replace(
            body_mass=body_mass,
            body_inertia=body_inertia,
            dof_damping=dof_damping,
            actuator_gainprm=gain,
            actuator_biasprm=bias,
            actuator_forcerange=frange,
            actuator_gear=gear,
            geom_friction=geom_friction,
        )

    # --- readouts ------------------------------------------------------------------------------
    def robot_poses(self, state: PhysicsState) -> jax.Array:
        """[n_robots, 3] (x [m], y [m], yaw [rad] wrapped to (-pi, pi])."""
        if self.planar:
            pose = state.qpos[self._pose_idx]
            return pose.at[:, 2].set(wrap_angle(pose[:, 2]))
        pos = state.qpos[self._pos_idx]
        yaw = yaw_from_quat(state.qpos[self._quat_idx])
        return jnp.concatenate([pos[:, :2], yaw[:, None]], axis=1)

    def robot_velocities(self, state: PhysicsState) -> jax.Array:
        """[n_robots, 3] world-frame (vx [m/s], vy [m/s], yaw rate [rad/s])."""
        v = state.qvel[self._vel_idx]
        if self.planar:
            return v
        # Free joint: linear velocity in the world frame, angular velocity in the body frame;
        # on a flat floor the body's z axis is the world's.
        return jnp.concatenate([v[:, :2], v[:, 5:6]], axis=1)

    def ball_position(self, state: PhysicsState) -> jax.Array:
        """[2] (x, y) of the ball."""
        return state.qpos[self._ball_q]

    def ball_velocity(self, state: PhysicsState) -> jax.Array:
        """[2] (vx, vy) of the ball."""
        return state.qvel[self._ball_v]

    def kinetic_energy(self, state: PhysicsState) -> jax.Array:
        """Kinetic energy [J] of the whole scene, 1/2 qvel' M(qpos) qvel (for stability checks)."""
        d = self._data.replace(qpos=state.qpos, qvel=state.qvel)
        d = mjx.kinematics(self.model, d)
        d = mjx.com_pos(self.model, d)
        d = mjx.crb(self.model, d)
        return 0.5 * state.qvel @ mjx.full_m(self.model, d) @ state.qvel


class CpuPhysics:
    """The same scene stepped by C MuJoCo (float64, one thread) for reference work."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.n_substeps = scene.config.n_substeps

    def set_state(self, state: PhysicsState) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = np.asarray(state.qpos, np.float64)
        self.data.qvel[:] = np.asarray(state.qvel, np.float64)
        self.data.qacc_warmstart[:] = np.asarray(state.qacc_warmstart, np.float64)
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> PhysicsState:
        return PhysicsState(
            qpos=np.array(self.data.qpos),
            qvel=np.array(self.data.qvel),
            qacc_warmstart=np.array(self.data.qacc_warmstart),
        )

    def step(self, wheel_cmd: np.ndarray) -> None:
        """Advance one control step holding `wheel_cmd` [n_robots, 2] rad/s, clipped per wheel to
        +-MAX_WHEEL_SPEED; a NaN command is refused."""
        wheels = np.asarray(wheel_cmd, np.float64).reshape(-1)
        if np.isnan(wheels).any():
            raise ValueError("wheel command contains NaN")
        self.data.ctrl[:] = 0.0
        self.data.ctrl[self.scene.drive_actuator.reshape(-1)] = robot.clip_wheels(wheels)
        for _ in range(self.n_substeps):
            mujoco.mj_step(self.model, self.data)
