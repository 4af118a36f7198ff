"""GRITSbot X constants, wheel <-> unicycle conversions and the Robotarium's command clipping.

Every constant carries its unit and its source. "Robotarium" means the Robotarium Python
simulator at commit a36625d (2024-10-16), `rps/robotarium_abc.py`, which models the GRITSbot X
(the MATLAB simulator's `ARobotarium.m` has identical values); see shared/research/robots.md A.1.
The Robotarium's feasibility checks take their constants from the release profiles of
`magic_mj.feasibility` (the current V2.0.0 release models the GTernal, axle 0.11 m); the
COLLISION_* values here are the GRITSbot X release's, kept for reference.
Quantities no Robotarium source publishes (mass, inertia, friction, motor gains) are
ASSUMPTIONS, marked as such with the reasoning behind the value. They live in
`PhysicalParams` so that a user (or domain randomization) can change them.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

# --- Published constants (Robotarium, GRITSbot X era) -----------------------------------------
WHEEL_RADIUS = 0.016
"""m. `wheel_radius` in robotarium_abc.py."""
AXLE_LENGTH = 0.105
"""m, distance between the wheels' contact points. `base_length` in robotarium_abc.py
(the later GTernal robot uses 0.11; this project models the GRITSbot X)."""
ROBOT_DIAMETER = 0.11
"""m. `robot_diameter` in robotarium_abc.py; also the physical hull diameter used here."""
MAX_LINEAR_SPEED = 0.2
"""m/s. `max_linear_velocity` in robotarium_abc.py."""
MAX_WHEEL_SPEED = MAX_LINEAR_SPEED / WHEEL_RADIUS
"""rad/s (= 12.5). `max_wheel_velocity = max_linear_velocity / wheel_radius`."""
MAX_TURN_RATE = 2.0 * WHEEL_RADIUS * MAX_WHEEL_SPEED / AXLE_LENGTH
"""rad/s (= 3.81), turning in place with both wheels at the limit. The Robotarium's own
`max_angular_velocity` (3.636) uses the diameter instead of the axle and is only nominal."""
CONTROL_DT = 0.033
"""s. `time_step` in robotarium_abc.py: commands go out at ~30 Hz."""
ARENA_BOUNDS = (-1.6, 1.6, -1.0, 1.0)
"""m, (x_min, x_max, y_min, y_max). `boundaries = [-1.6, -1, 3.2, 2]` in robotarium_abc.py."""
COLLISION_DIAMETER = 0.135
"""m. `collision_diameter`: two robots whose offset centres are closer than this collide."""
COLLISION_OFFSET = 0.025
"""m. `collision_offset`: the collision check shifts each centre forward along the heading."""
BODY_LENGTH = 0.095
"""m. `robot_length` (drawn footprint); used for the visual chassis only."""
BODY_WIDTH = 0.09
"""m. `robot_width` (drawn footprint); used for the visual chassis only."""

GRAVITY = 9.81
"""m/s^2."""


@dataclasses.dataclass(frozen=True)
class PhysicalParams:
    """Physical quantities of the robot and ball that no Robotarium source publishes.

    All are ASSUMPTIONS. The defaults are chosen to be plausible for an 11 cm, two-wheeled
    robot with a hobby gear motor and a golf-ball-sized ball; domain randomization varies them.
    """

    robot_mass: float = 0.25
    """kg. ASSUMPTION: no source publishes the GRITSbot X mass. An 11 cm diameter robot with a
    2-cell LiPo, two micro gear motors and a PCB weighs a few hundred grams; the VSSS soccer robot
    of rSim (7.5 cm cube) is 0.34 kg with wheels. We take 0.25 kg."""
    robot_inertia_z: float | None = None
    """kg m^2 about the vertical axis. ASSUMPTION: a uniform disk of the robot's diameter,
    m R^2 / 2 (3.8e-4 for 0.25 kg), when None."""
    tire_friction: float = 1.0
    """Coulomb coefficient of rubber tyres on the testbed floor. ASSUMPTION (rubber on a smooth
    painted or vinyl floor is about 0.8-1.2)."""
    motor_gain: float = 4.0
    """N/(m/s) per wheel, slope of the linearised DC-motor torque-speed curve expressed at the
    ground: traction = motor_gain * (r * wheel_cmd - wheel_ground_speed). ASSUMPTION chosen so that
    the robot reaches 95% of top speed in about 0.1 s (time constant m / (2 gain) = 31 ms)."""
    motor_force_limit: float | None = None
    """N per wheel, the most traction a wheel can give. ASSUMPTION: the friction limit
    tire_friction * m g / 2 (1.23 N for the defaults) when None; the motor's stall force is
    assumed larger, so traction, not the motor, binds."""
    lateral_gain: float = 40.0
    """N/(m/s) per wheel, lateral tyre stiffness of the planar model (side-slip velocity to
    lateral force), capped by the same friction limit. ASSUMPTION: stiff enough that a 1 N side
    push slides the robot at about 1 cm/s, and a robot that is pushed harder than friction allows
    slides sideways."""
    ball_radius: float = 0.0215
    """m. ASSUMPTION: golf-ball scale, as rSim's VSSS ball (shared/research/robots.md C.2).
    The Robotarium has no ball."""
    ball_mass: float = 0.045
    """kg. ASSUMPTION: a golf ball (the rules cap it at 45.93 g); rSim uses 0.043 kg."""
    ball_damping: float = 0.05
    """N/(m/s), viscous rolling resistance of the ball on the floor. ASSUMPTION: a ball rolling on
    carpet-like flooring loses speed with a time constant ball_mass / ball_damping (0.9 s)."""
    wheel_mass: float = 0.01
    """kg per wheel (wheeled model only). ASSUMPTION: a 32 mm plastic wheel with a tyre."""

    def inertia_z(self) -> float:
        if self.robot_inertia_z is not None:
            return self.robot_inertia_z
        return 0.5 * self.robot_mass * (ROBOT_DIAMETER / 2) ** 2

    def force_limit(self) -> float:
        if self.motor_force_limit is not None:
            return self.motor_force_limit
        return self.tire_friction * self.robot_mass * GRAVITY / 2.0

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"PhysicalParams.{f.name} must be a positive finite number, got {value!r}")


# --- Conversions (Robotarium `_uni_to_diff`, `_diff_to_uni`, `_threshold`) --------------------


def uni_to_diff(v, w, wheel_radius=WHEEL_RADIUS, axle_length=AXLE_LENGTH):
    """Unicycle (v [m/s], w [rad/s]) -> wheel speeds (left, right) [rad/s].

    The Robotarium's `_uni_to_diff`: left = (2v - L w) / (2r), right = (2v + L w) / (2r).
    Works on numpy and JAX arrays of any matching shape.
    """
    left = (2 * v - axle_length * w) / (2 * wheel_radius)
    right = (2 * v + axle_length * w) / (2 * wheel_radius)
    return left, right


def diff_to_uni(left, right, wheel_radius=WHEEL_RADIUS, axle_length=AXLE_LENGTH):
    """Wheel speeds (left, right) [rad/s] -> unicycle (v [m/s], w [rad/s])."""
    v = wheel_radius * (left + right) / 2
    w = wheel_radius * (right - left) / axle_length
    return v, w


def clip_wheels(wheels, limit=MAX_WHEEL_SPEED):
    """Clip each wheel speed independently to +-limit (sign-preserving).

    This is what the Robotarium's `_threshold` does after converting (v, w) to wheel speeds: it
    does not preserve the arc's curvature when one wheel saturates. `wheels`: [..., 2] rad/s.
    """
    xp = jnp if not isinstance(wheels, np.ndarray) else np
    return xp.clip(wheels, -limit, limit)


def threshold_unicycle(v, w):
    """The Robotarium's `_threshold` on unicycle commands: wheels, clip each, back to (v, w)."""
    left, right = uni_to_diff(v, w)
    xp = np if isinstance(v, (np.ndarray, float)) else jnp
    left = xp.clip(left, -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)
    right = xp.clip(right, -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)
    return diff_to_uni(left, right)
