"""Low-level controllers for the scripted robots (defenders, evading prey, heuristic baselines).

They output wheel speeds and are subject to the same wheel limit, clipping and dynamics as the
learning robots. The go-to-point law is the Robotarium's unicycle position controller pattern
(`create_clf_unicycle_position_controller`: v ~ distance * cos(heading error), w ~ heading error).
"""

from __future__ import annotations

import jax.numpy as jnp

from magic_mj import robot
from magic_mj.physics import wrap_angle


def scale_to_limit(wheels, limit):
    """Scale each row of wheel speeds [n, 2] so the faster wheel is at most `limit` [n] or scalar,
    preserving the arc (unlike the Robotarium's per-wheel clip)."""
    peak = jnp.max(jnp.abs(wheels), axis=-1, keepdims=True)
    limit = jnp.asarray(limit)[..., None] if jnp.ndim(limit) else limit
    scaled = wheels * jnp.minimum(1.0, limit / jnp.maximum(peak, 1e-9))
    # Rounding in the division can leave a wheel a hair above the limit.
    return jnp.clip(scaled, -limit, limit)


def goto(poses, targets, speed_fraction, k_v=1.5, k_w=4.0, allow_reverse=False, arrive_radius=0.01):
    """Wheel speeds [n, 2] that drive robots at `poses` [n, 3] towards `targets` [n, 2].

    speed_fraction: [n] or scalar, cap on the faster wheel as a fraction of MAX_WHEEL_SPEED.
    allow_reverse: back up instead of turning round when the target is behind.
    """
    delta = targets - poses[:, :2]
    dist = jnp.linalg.norm(delta, axis=-1)
    bearing = jnp.arctan2(delta[:, 1], delta[:, 0])
    err = wrap_angle(bearing - poses[:, 2])
    if allow_reverse:
        back = jnp.abs(err) > jnp.pi / 2
        err = jnp.where(back, wrap_angle(err + jnp.pi), err)
        sign = jnp.where(back, -1.0, 1.0)
    else:
        sign = 1.0
    v = sign * k_v * dist * jnp.clip(jnp.cos(err), 0.0, 1.0)
    w = k_w * err
    v = jnp.where(dist < arrive_radius, 0.0, v)
    w = jnp.where(dist < arrive_radius, 0.0, w)
    left, right = robot.uni_to_diff(v, w)
    wheels = jnp.stack([left, right], axis=-1)
    return scale_to_limit(wheels, speed_fraction * robot.MAX_WHEEL_SPEED)


def drive_through(poses, targets, k_w=4.0):
    """Wheel speeds [n, 2] driving robots at `poses` [n, 3] at `targets` [n, 2] at full speed times
    cos^2 of the heading error, turning at k_w times the error (rad/s). Unlike `goto` it does not
    slow down near the target: a robot pushing a ball keeps its speed through it."""
    delta = targets - poses[:, :2]
    err = wrap_angle(jnp.arctan2(delta[:, 1], delta[:, 0]) - poses[:, 2])
    v = robot.MAX_LINEAR_SPEED * jnp.clip(jnp.cos(err), 0.0, 1.0) ** 2
    left, right = robot.uni_to_diff(v, k_w * err)
    return scale_to_limit(jnp.stack([left, right], axis=-1), robot.MAX_WHEEL_SPEED)
