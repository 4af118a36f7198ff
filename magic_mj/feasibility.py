"""The Robotarium's three feasibility checks, exactly as each simulator release codes them.

Every release runs `_validate` on each `step()` on the *commanded* (pre-clipping) velocities and
the current poses; the releases differ in their constants and in how they count:

| profile | source | base length | collision check | boundary count | collision count |
|---|---|---|---|---|---|
| `v2.0.0-github` (default) | robotarium/robotarium_python_simulator@b23069e (V2.0.0, GTernal) | 0.11 m | offset centres (0.025 m forward) <= 0.135 m | 1 per iteration with any robot out | 1 per pair per iteration |
| `a36625d-github` | same repository @a36625d (2024-10, GRITSbot X) | 0.105 m | offset centres <= 0.135 m | per robot; reports the worst robot's | per robot of each pair; reports the worst robot's |
| `pypi-0.0.0` | `robotarium-python-simulator` 0.0.0 on PyPI | 0.105 m | plain centres <= 0.11 m | 1 per robot per iteration | 1 per pair per iteration |

All three count the wheel limit once per iteration in which any commanded wheel speed exceeds
12.5 rad/s. An experiment with no boundary or collision count is accepted ("your script will run
on the Robotarium", V2 `debug()`); with one it is rejected.

The default is `v2.0.0-github` because it is the code the testbed checks a submission by today:
the Robotarium now runs GTernal robots (V2 `Robotarium_Python_Guide.pdf` section 2.1: "up to 20
differential-drive robots called GTernals"; section 1.2: "submit the exact same code" that ran in
the simulator), and V2 `rps/robotarium.py` `Robotarium.initialize` says "This is the algorithm we
use to drive robots onto the testbed". The constants are V2 `rps/robotarium_abc.py` lines 19-29
and `_validate` (lines 177-203); a36625d `rps/robotarium_abc.py` `_validate` (lines 165-220) and
`rps/robotarium.py` `call_at_scripts_end`; PyPI 0.0.0 `rps/robotarium_abc.py` lines 37-49 and
`_validate` (lines 156-194), which also never applies its `_threshold` (it returns None and `step`
does not call it). shared/research/robots.md A.1 and A.4 summarise them. The a36625d and PyPI
releases call `self._validate()` with a mutable default `errors={}`: the counts of every
`Robotarium` made in one Python process add up.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp

BoundaryCount = Literal["iteration", "robot", "robot-max"]
CollisionCount = Literal["pair", "robot-max"]
COUNT_CONVENTIONS = {
    "boundary_count": ("iteration", "robot", "robot-max"),
    "collision_count": ("pair", "robot-max"),
}
"""'iteration': 1 per iteration in which any robot violates; 'robot': 1 per violating robot per
iteration; 'pair': 1 per violating pair per iteration; 'robot-max': each robot counts its own
violations (a robot in a pair counts once per partner) and the report gives the largest robot's
total, so it is a property of a whole run, not a sum of per-step counts (`trajectory_counts`)."""


@dataclasses.dataclass(frozen=True)
class RobotariumProfile:
    """The constants and counting conventions of one Robotarium simulator release (SI units)."""

    name: str
    source: str
    """Where every value below is read (repository@commit or package==version, file)."""
    wheel_radius: float
    """m, `WHEEL_RADIUS` / `wheel_radius`."""
    base_length: float
    """m, wheel separation used by `_uni_to_diff` / `_diff_to_uni` (the axle length)."""
    max_wheel_speed: float
    """rad/s, `MAX_WHEEL_VELOCITY = max_linear_velocity / wheel_radius`."""
    boundary: tuple[float, float, float, float]
    """m, (x_min, x_max, y_min, y_max) of the area a robot's centre must stay in."""
    safety_radius: float
    """m, collision distance: two robots whose (offset) centres are at most this far apart collide
    (`COLLISION_DIAMETER`; the PyPI release compares plain centres with `robot_diameter`)."""
    collision_offset: float
    """m, the collision check shifts each centre this far forward along its heading first."""
    collider_offset: float
    """m, V2's `CENTER_OFFSET` ("offset forwards where a robot's collider is placed"): V2 uses it
    only for distance-sensor rays and obstacles, never in `_validate`; 0 where a release has none."""
    boundary_count: BoundaryCount
    collision_count: CollisionCount
    clips_wheels: bool
    """Whether `step` applies the per-wheel `_threshold` before integrating (PyPI 0.0.0 does not)."""
    max_robots: int = 50
    """The simulator's assert (the physical testbed holds 20 robots, V2 guide section 2.7.3)."""
    time_step: float = 0.033
    """s per iteration."""

    @property
    def axle_length(self) -> float:
        """m, the same quantity as `base_length` under magic_mj's name (`robot.AXLE_LENGTH`)."""
        return self.base_length

    def __post_init__(self):
        for f in ("wheel_radius", "base_length", "max_wheel_speed", "safety_radius", "time_step"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RobotariumProfile.{f} must be a positive number, got {v!r}")
        for f in ("collision_offset", "collider_offset"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RobotariumProfile.{f} must be a non-negative number, got {v!r}")
        x0, x1, y0, y1 = self.boundary
        if not (x0 < x1 and y0 < y1):
            raise ValueError(
                f"RobotariumProfile.boundary must be (x_min, x_max, y_min, y_max), got {self.boundary}"
            )
        for f, allowed in COUNT_CONVENTIONS.items():
            if getattr(self, f) not in allowed:
                raise ValueError(f"RobotariumProfile.{f} must be one of {allowed}, got {getattr(self, f)!r}")

    def __str__(self) -> str:
        return self.name


PROFILES: dict[str, RobotariumProfile] = {
    p.name: p
    for p in (
        RobotariumProfile(
            name="v2.0.0-github",
            source="robotarium/robotarium_python_simulator@b23069e (V2.0.0), rps/robotarium_abc.py",
            wheel_radius=0.016,
            base_length=0.11,
            max_wheel_speed=0.2 / 0.016,
            boundary=(-1.6, 1.6, -1.0, 1.0),
            safety_radius=0.135,
            collision_offset=0.025,
            collider_offset=0.01,
            boundary_count="iteration",
            collision_count="pair",
            clips_wheels=True,
        ),
        RobotariumProfile(
            name="a36625d-github",
            source="robotarium/robotarium_python_simulator@a36625d, rps/robotarium_abc.py, rps/robotarium.py",
            wheel_radius=0.016,
            base_length=0.105,
            max_wheel_speed=0.2 / 0.016,
            boundary=(-1.6, 1.6, -1.0, 1.0),
            safety_radius=0.135,
            collision_offset=0.025,
            collider_offset=0.0,
            boundary_count="robot-max",
            collision_count="robot-max",
            clips_wheels=True,
        ),
        RobotariumProfile(
            name="pypi-0.0.0",
            source="robotarium-python-simulator==0.0.0 (PyPI), rps/robotarium_abc.py",
            wheel_radius=0.016,
            base_length=0.105,
            max_wheel_speed=0.2 / 0.016,
            boundary=(-1.6, 1.6, -1.0, 1.0),
            safety_radius=0.11,
            collision_offset=0.0,
            collider_offset=0.0,
            boundary_count="robot",
            collision_count="pair",
            clips_wheels=False,
        ),
    )
}
"""Every supported release by name."""

DEFAULT_PROFILE: RobotariumProfile = PROFILES["v2.0.0-github"]
"""The release the testbed checks a submission by today (see the module docstring)."""


def get_profile(name: str | RobotariumProfile | None = None) -> RobotariumProfile:
    """The profile called `name` (None: DEFAULT_PROFILE; a profile is returned as it is)."""
    if name is None:
        return DEFAULT_PROFILE
    if isinstance(name, RobotariumProfile):
        return name
    if name not in PROFILES:
        raise ValueError(f"unknown Robotarium profile {name!r}; choose one of {tuple(PROFILES)}")
    return PROFILES[name]


def boundary_violations(poses: jax.Array, profile: RobotariumProfile = DEFAULT_PROFILE) -> jax.Array:
    """poses: [n, 3] (x [m], y [m], yaw [rad]) -> [n] bool, centre outside the profile's boundary."""
    x0, x1, y0, y1 = profile.boundary
    x, y = poses[:, 0], poses[:, 1]
    return (x < x0) | (x > x1) | (y < y0) | (y > y1)


def offset_centres(poses: jax.Array, profile: RobotariumProfile = DEFAULT_PROFILE) -> jax.Array:
    """[n, 2] centres shifted forward by the profile's collision_offset along each heading."""
    heading = jnp.stack([jnp.cos(poses[:, 2]), jnp.sin(poses[:, 2])], axis=1)
    return poses[:, :2] + profile.collision_offset * heading


def collision_pairs(
    poses: jax.Array, present: jax.Array | None = None, profile: RobotariumProfile = DEFAULT_PROFILE
) -> jax.Array:
    """poses: [n, 3] -> [n, n] bool, symmetric, False on the diagonal: robots i and j are too close
    (offset centres at most safety_radius apart). present: [n] bool, robots that exist."""
    c = offset_centres(poses, profile)
    d = jnp.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1)
    n = poses.shape[0]
    close = (d <= profile.safety_radius) & ~jnp.eye(n, dtype=bool)
    if present is not None:
        close = close & present[:, None] & present[None, :]
    return close


def collision_violations(
    poses: jax.Array, present: jax.Array | None = None, profile: RobotariumProfile = DEFAULT_PROFILE
) -> jax.Array:
    """poses: [n, 3] -> [n] bool, the robot is in at least one colliding pair (a per-robot flag;
    the Robotarium's count is per pair, `step_counts`)."""
    return jnp.any(collision_pairs(poses, present, profile), axis=1)


def wheel_limit_violations(wheel_cmd: jax.Array, profile: RobotariumProfile = DEFAULT_PROFILE) -> jax.Array:
    """wheel_cmd: [n, 2] commanded (pre-clip) wheel speeds [rad/s] -> [n] bool."""
    return jnp.any(jnp.abs(wheel_cmd) > profile.max_wheel_speed, axis=1)


def check(
    poses: jax.Array,
    wheel_cmd: jax.Array,
    present: jax.Array | None = None,
    profile: RobotariumProfile = DEFAULT_PROFILE,
) -> dict[str, jax.Array]:
    """All three checks for one control step, per robot: dict of [n] bool arrays."""
    out = {
        "boundary": boundary_violations(poses, profile),
        "collision": collision_violations(poses, present, profile),
        "wheel_limit": wheel_limit_violations(wheel_cmd, profile),
    }
    if present is not None:
        out = {k: v & present for k, v in out.items()}
    return out


def _robot_increments(poses, wheel_cmd, present, profile):
    """Per-robot boundary flags [n], per-robot collision partner counts [n], pair count [] and the
    iteration's wheel-limit flag [] for one iteration."""
    flags = check(poses, wheel_cmd, present, profile)
    pairs = collision_pairs(poses, present, profile)
    partners = jnp.sum(pairs, axis=1).astype(jnp.float32)
    n_pairs = jnp.sum(jnp.triu(pairs, k=1)).astype(jnp.float32)
    return (
        flags["boundary"].astype(jnp.float32),
        partners,
        n_pairs,
        jnp.any(flags["wheel_limit"]).astype(jnp.float32),
    )


def step_counts(
    poses: jax.Array,
    wheel_cmd: jax.Array,
    present: jax.Array | None = None,
    profile: RobotariumProfile = DEFAULT_PROFILE,
) -> dict[str, jax.Array]:
    """What one iteration adds to the release's error counts: dict of float32 scalars
    ("boundary", "collision", "wheel_limit"). Summed over a run these are the counts the
    simulator reports, for every convention but 'robot-max' (use `trajectory_counts`)."""
    if "robot-max" in (profile.boundary_count, profile.collision_count):
        raise ValueError(f"profile {profile.name!r} reports the worst robot's total: use trajectory_counts")
    boundary, _, n_pairs, wheel = _robot_increments(poses, wheel_cmd, present, profile)
    b = jnp.sum(boundary) if profile.boundary_count == "robot" else jnp.max(boundary, initial=0.0)
    return {"boundary": b, "collision": n_pairs, "wheel_limit": wheel}


def trajectory_counts(
    poses: jax.Array,
    wheel_cmd: jax.Array,
    present: jax.Array | None = None,
    profile: RobotariumProfile = DEFAULT_PROFILE,
) -> dict[str, jax.Array]:
    """The counts the release reports after a run: poses [T, n, 3] before each iteration's step,
    wheel_cmd [T, n, 2] commanded in it -> dict of float32 scalars, every convention."""
    boundary, partners, n_pairs, wheel = jax.vmap(lambda p, w: _robot_increments(p, w, present, profile))(
        poses, wheel_cmd
    )
    per_robot_b, per_robot_c = jnp.sum(boundary, axis=0), jnp.sum(partners, axis=0)
    b = {
        "iteration": jnp.sum(jnp.max(boundary, axis=1, initial=0.0)),
        "robot": jnp.sum(per_robot_b),
        "robot-max": jnp.max(per_robot_b, initial=0.0),
    }[profile.boundary_count]
    c = {"pair": jnp.sum(n_pairs), "robot-max": jnp.max(per_robot_c, initial=0.0)}[profile.collision_count]
    return {"boundary": b, "collision": c, "wheel_limit": jnp.sum(wheel)}
