"""The barrier safety filter for magic_mj's own envs (JAX), the counterpart of the numpy one that
exported Robotarium experiments run (`barrier.py` holds the one implementation both use).

A robot task with `safety_filter="cbf"` passes every control step's commanded wheel speeds of all
its robots through `wheel_filter(...)(poses, wheels)` before the Robotarium's checks and the
physics, as a Robotarium script calls its barrier certificate before `set_velocities`; the filtered
wheels are clipped per wheel to the robot's limit, as the exported experiment clips them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj import robot
from magic_mj.robotarium import barrier

SAFETY_FILTERS = ("none", "cbf", "cbf-scripted")
""""cbf": the certificate on every robot; "cbf-scripted": on the task's scripted robots (soccer's
defenders) only, which then yield to the learners' commands, taken as given."""


LOOP_UNROLL: int | None = None
"""Iterations of the certificate's QP loops (power iteration, FISTA) unrolled into one loop body
under XLA; None: all of them on a GPU, where it cut the barrier's share of a batched env step by
40% (1.89 -> 1.15 ms at 256 envs, H200, docs/results/gpu-profile.md), and none on a CPU, where
unrolled loops only lengthen the compile."""


def _fori(n, body, init):
    if LOOP_UNROLL is None:
        unroll = n if jax.default_backend() == "gpu" else 1
    else:
        unroll = max(1, min(LOOP_UNROLL, n))
    return jax.lax.fori_loop(0, n, body, init, unroll=unroll)


def barrier_config(cfg: barrier.BarrierConfig | dict | None = None) -> barrier.BarrierConfig:
    """A validated BarrierConfig with magic_mj's robot constants (a dict of fields from a recipe's
    JSON, or None for the defaults)."""
    if cfg is None:
        cfg = default_config()
    elif isinstance(cfg, dict):
        fields = dict(cfg)
        if "boundary" in fields:
            fields["boundary"] = tuple(fields["boundary"])
        try:
            cfg = barrier.BarrierConfig(**fields)
        except TypeError as e:
            raise ValueError(f"bad barrier settings {sorted(fields)}: {e}") from e
    if not isinstance(cfg, barrier.BarrierConfig):
        raise ValueError(f"barrier must be a BarrierConfig or a dict of its fields, got {type(cfg).__name__}")
    cfg.validate()
    return cfg


def wheel_filter(kind: str, cfg: barrier.BarrierConfig | dict | None = None, learners=None):
    """(poses [n, 3], wheels [n, 2] rad/s) -> filtered wheels [n, 2], for `kind` in
    SAFETY_FILTERS ("none": the identity; "cbf": every robot; "cbf-scripted": the robots not in
    `learners` ([n] bool, numpy) yield to the learners' commands, which come back unchanged)."""
    if kind not in SAFETY_FILTERS:
        raise ValueError(f"unknown safety_filter {kind!r}; choose one of {SAFETY_FILTERS}")
    if kind == "none":
        return lambda poses, wheels: wheels
    bcfg = barrier_config(cfg)
    fixed = None
    if kind == "cbf-scripted":
        if learners is None:
            raise ValueError('safety_filter "cbf-scripted" needs the learners\' robot mask')
        fixed = np.asarray(learners, bool)

    def apply(poses: jax.Array, wheels: jax.Array) -> jax.Array:
        out = barrier.filter_wheels(
            jnp, _fori, bcfg, poses.astype(jnp.float32), wheels.astype(jnp.float32), fixed
        )
        # The certificate's (v, w) may ask more than a wheel can give; clipped per wheel here, as
        # the exported experiment does before set_velocities, so the wheel-limit check sees what
        # the robot is sent.
        return robot.clip_wheels(out).astype(wheels.dtype)

    return apply


def default_config() -> barrier.BarrierConfig:
    """The certificate's defaults with magic_mj's GRITSbot X wheel radius and axle length."""
    return barrier.BarrierConfig(wheel_radius=robot.WHEEL_RADIUS, axle_length=robot.AXLE_LENGTH)
