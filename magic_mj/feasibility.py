"""The Robotarium's three feasibility checks, exactly as `_validate` codes them.

Robotarium Python simulator a36625d, `rps/robotarium_abc.py::_validate` (MATLAB `ARobotarium.m`
`validate`), run every iteration on the *commanded* (pre-clipping) velocities and the current poses
(shared/research/robots.md A.4):

1. boundary: a robot's centre (x, y) outside [-1.6, 1.6] x [-1, 1];
2. collision: for each pair, centres shifted forward by 0.025 m along the heading are at most
   0.135 m apart (every robot in such a pair counts);
3. actuator limit: a commanded wheel speed above 12.5 rad/s in magnitude.

An experiment with no counts is "likely accepted"; with counts it "may be rejected".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from magic_mj import robot


def boundary_violations(poses: jax.Array) -> jax.Array:
    """poses: [n, 3] (x, y, yaw) -> [n] bool, centre outside the arena."""
    x0, x1, y0, y1 = robot.ARENA_BOUNDS
    x, y = poses[:, 0], poses[:, 1]
    return (x < x0) | (x > x1) | (y < y0) | (y > y1)


def offset_centres(poses: jax.Array) -> jax.Array:
    """[n, 2] centres shifted forward by COLLISION_OFFSET along each robot's heading."""
    heading = jnp.stack([jnp.cos(poses[:, 2]), jnp.sin(poses[:, 2])], axis=1)
    return poses[:, :2] + robot.COLLISION_OFFSET * heading


def collision_violations(poses: jax.Array, present: jax.Array | None = None) -> jax.Array:
    """poses: [n, 3] -> [n] bool, the robot is in a pair whose offset centres are <= 0.135 m apart.

    present: [n] bool, robots that exist (others are ignored), default all.
    """
    c = offset_centres(poses)
    d = jnp.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1)
    n = poses.shape[0]
    close = (d <= robot.COLLISION_DIAMETER) & ~jnp.eye(n, dtype=bool)
    if present is not None:
        close = close & present[:, None] & present[None, :]
    return jnp.any(close, axis=1)


def wheel_limit_violations(wheel_cmd: jax.Array) -> jax.Array:
    """wheel_cmd: [n, 2] commanded (pre-clip) wheel speeds [rad/s] -> [n] bool."""
    return jnp.any(jnp.abs(wheel_cmd) > robot.MAX_WHEEL_SPEED, axis=1)


def check(poses: jax.Array, wheel_cmd: jax.Array, present: jax.Array | None = None) -> dict[str, jax.Array]:
    """All three checks for one control step: dict of [n] bool arrays."""
    out = {
        "boundary": boundary_violations(poses),
        "collision": collision_violations(poses, present),
        "wheel_limit": wheel_limit_violations(wheel_cmd),
    }
    if present is not None:
        out = {k: v & present for k, v in out.items()}
    return out
