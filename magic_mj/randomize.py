"""Domain randomization and noise: dynamics parameters per environment, actuation and observation
noise, action latency, and (through the policy) message dropout and noise.

Dynamics levels are relative half-widths: with `dr_mass = 0.2` each environment draws its robots'
mass (and inertia) once per episode from U(0.8, 1.2) x nominal; the draw stays fixed within the
episode and differs across environments (they are sampled at reset from the env's key and kept in
the env state, so a vmapped batch holds one model variant per environment). A level of 0 leaves
that quantity nominal. `latency` is an integer number of control steps.

| parameter | what it perturbs |
|-----------|------------------|
| dr_mass | chassis mass and inertia (the friction-limited traction of the planar model scales with it) |
| dr_friction | tyre-floor friction (planar: the traction force limits; wheeled: the tyres' contact friction) |
| dr_ball_mass | ball mass and inertia |
| dr_ball_damping | ball rolling resistance |
| dr_motor_gain | wheel motors' torque-speed slope |
| dr_force_limit | wheel motors' force limit |
| dr_wheel_radius | left and right wheel radius, independently (a mismatch curves straight paths) |
| actuation_noise | Gaussian noise on every wheel command, std = level x 12.5 rad/s, each control step |
| obs_noise | Gaussian noise on every observation entry of a live agent, std = level |
| latency | wheel commands reach the motors this many control steps late |
| message_dropout | each directed link drops with this probability each step (a policy-side link mask) |
| message_noise | std of Gaussian noise on every message sent (policy side) |
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from magic_mj import config

DYNAMICS = (
    "dr_mass",
    "dr_friction",
    "dr_ball_mass",
    "dr_ball_damping",
    "dr_motor_gain",
    "dr_force_limit",
    "dr_wheel_radius",
)
PARAMETERS = (*DYNAMICS, "actuation_noise", "obs_noise", "latency", "message_dropout", "message_noise")
ALIASES = {
    "mass": "dr_mass",
    "friction": "dr_friction",
    "ball_mass": "dr_ball_mass",
    "ball_damping": "dr_ball_damping",
    "motor_gain": "dr_motor_gain",
    "force_limit": "dr_force_limit",
    "wheel_radius": "dr_wheel_radius",
}
"""Short names accepted by `magic-mj robustness --param`."""


@dataclasses.dataclass(frozen=True)
class DomainRandomization:
    dr_mass: float = 0.0
    dr_friction: float = 0.0
    dr_ball_mass: float = 0.0
    dr_ball_damping: float = 0.0
    dr_motor_gain: float = 0.0
    dr_force_limit: float = 0.0
    dr_wheel_radius: float = 0.0
    actuation_noise: float = 0.0
    obs_noise: float = 0.0
    latency: int = 0
    message_dropout: float = 0.0
    message_noise: float = 0.0
    enabled: bool = False
    """Run the randomized code path even when every level is 0 (for equivalence tests)."""

    def __post_init__(self) -> None:
        config.check_fields(self)
        self.validate()

    def validate(self) -> None:
        for name in DYNAMICS:
            level = getattr(self, name)
            if not 0.0 <= level < 1.0:
                raise ValueError(
                    f"{name} = {level} is outside the physical range [0, 1): a relative level of 1 or more "
                    "allows zero or negative values"
                )
        for name in ("actuation_noise", "obs_noise", "message_noise"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.message_dropout <= 1.0:
            raise ValueError(f"message_dropout is a probability in [0, 1], got {self.message_dropout}")
        if int(self.latency) != self.latency or self.latency < 0:
            raise ValueError(f"latency is a whole number of control steps >= 0, got {self.latency}")

    @property
    def dynamics_active(self) -> bool:
        return self.enabled or any(getattr(self, n) > 0 for n in DYNAMICS)


def resolve(name: str) -> str:
    """A parameter name (or its short alias) -> the DomainRandomization field; ValueError if unknown."""
    field = ALIASES.get(name, name)
    if field not in PARAMETERS:
        raise ValueError(
            f"unknown perturbation parameter {name!r}; valid: {', '.join(sorted(set(PARAMETERS) | set(ALIASES)))}"
        )
    return field


def with_level(dr: DomainRandomization, name: str, level: float) -> DomainRandomization:
    field = resolve(name)
    value = int(round(level)) if field == "latency" else float(level)
    return dataclasses.replace(dr, **{field: value})


def sample_scales(dr: DomainRandomization, key: jax.Array, n_robots: int) -> dict[str, jax.Array]:
    """One environment's multiplicative factors (all 1 at zero levels)."""
    ks = jax.random.split(key, 8)

    def u(k, level, shape=()):
        return 1.0 + level * jax.random.uniform(k, shape, minval=-1.0, maxval=1.0)

    return {
        "mass": u(ks[0], dr.dr_mass, (n_robots,)),
        "friction": u(ks[1], dr.dr_friction, (n_robots,)),
        "ball_mass": u(ks[2], dr.dr_ball_mass),
        "ball_damping": u(ks[3], dr.dr_ball_damping),
        "motor_gain": u(ks[4], dr.dr_motor_gain, (n_robots,)),
        "force_limit": u(ks[5], dr.dr_force_limit, (n_robots,)),
        "wheel_radius": u(ks[6], dr.dr_wheel_radius, (n_robots, 2)),
    }


def link_mask_fn(dr: DomainRandomization):
    """For the rollout and actors: (key, one env's state) -> [n, n] link mask (1 = the link
    works), dropping each directed link with probability message_dropout; None when off."""
    if dr.message_dropout <= 0:
        return None
    keep = 1.0 - dr.message_dropout

    def fn(key, state):
        n = state.obs.shape[0]
        return jax.random.bernoulli(key, keep, (n, n)).astype(jnp.float32)

    return fn
