"""The barrier safety filter: it is the Robotarium's certificate, the JAX and numpy versions agree,
it keeps robots apart and inside the arena, and robot tasks apply it with safety_filter="cbf"."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import magic_mj
from magic_mj.robotarium import barrier, safety

NP = (np, barrier.numpy_loop)


def _clustered(rng, n):
    poses = np.stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-0.9, 0.9, n), rng.uniform(-np.pi, np.pi, n)], 1)
    poses[: n // 2 + 1, :2] = poses[0, :2] + rng.uniform(-0.15, 0.15, (n // 2 + 1, 2))  # some robots close
    dxu = np.stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-2.0, 2.0, n)], 1)
    return poses, dxu


def test_numpy_filter_is_the_robotarium_certificate(rps_v2):
    """barrier.py is the certificate the policies were trained with: the Robotarium's V1
    `create_unicycle_barrier_certificate_with_boundary` with its defaults (gain 100, projection
    0.05 m, the projected points kept 0.12 + 0.05 m apart, commands scaled to 0.2 m/s first). V2's
    `create_uni_barrier_certificate_with_boundary` solves the same QP when its safety radius is set
    so that its projected points keep the same distance (V2 adds 2 x the projection distance: 0.07
    + 0.10) and its velocity polygon is out of reach (commands within 0.2 m/s)."""
    import importlib

    bc = importlib.import_module("rps.utilities.barrier_certificates")
    from cvxopt.solvers import options

    saved = dict(options)
    options.update(reltol=1e-10, abstol=1e-10, feastol=1e-10, maxiters=200)  # the exact QP solution
    try:
        cfg = barrier.BarrierConfig()
        theirs = bc.create_uni_barrier_certificate_with_boundary(
            safety_radius=cfg.safety_radius - cfg.projection_distance, barrier_gain=cfg.barrier_gain,
            projection_distance=cfg.projection_distance, velocity_magnitude_limit=100.0,
        )  # fmt: skip
        rng = np.random.default_rng(0)
        changed = 0
        for _ in range(60):
            poses, dxu = _clustered(rng, int(rng.integers(2, 7)))
            dxu[:, 0] *= 0.5  # projected-point speeds within 0.2 m/s (|v| <= 0.1, |w| <= 2): no scaling
            dxu[:, 1] *= 0.5
            want = theirs(dxu.T.copy(), poses.T.copy()).T
            got = barrier.filter_unicycle(*NP, barrier.BarrierConfig(), poses, dxu)
            np.testing.assert_allclose(got[:, 0], want[:, 0], atol=1e-4)  # v, m/s
            np.testing.assert_allclose(got[:, 1], want[:, 1], atol=2e-3)  # w = u / 0.05, rad/s
            changed += np.max(np.abs(want - dxu)) > 1e-2
        assert changed > 20  # the constraints were active in many cases
    finally:
        options.clear()
        options.update(saved)


def test_jax_filter_equals_the_numpy_one():
    rng = np.random.default_rng(1)
    filt = jax.jit(safety.wheel_filter("cbf"))
    for _ in range(10):
        poses, dxu = _clustered(rng, 5)
        wheels = np.stack(
            [(2 * dxu[:, 0] - 0.105 * dxu[:, 1]) / 0.032, (2 * dxu[:, 0] + 0.105 * dxu[:, 1]) / 0.032], 1
        )
        want = np.clip(barrier.filter_wheels(*NP, barrier.BarrierConfig(), poses, wheels), -12.5, 12.5)
        got = np.asarray(filt(jnp.asarray(poses, jnp.float32), jnp.asarray(wheels, jnp.float32)))
        np.testing.assert_allclose(got, want, atol=2e-3)


def _drive(poses, wheels, steps, use_filter, fixed=None):
    """Kinematic unicycles (the Robotarium simulator's step) under fixed wheel commands."""
    cfg = barrier.BarrierConfig()
    min_gap, max_x = np.inf, -np.inf
    for _ in range(steps):
        w = barrier.filter_wheels(*NP, cfg, poses, wheels, fixed) if use_filter else wheels
        if fixed is not None:
            np.testing.assert_array_equal(w[fixed], wheels[fixed])  # the given robots' commands pass
        w = np.clip(w, -12.5, 12.5)
        v, om = 0.016 * (w[:, 0] + w[:, 1]) / 2, 0.016 * (w[:, 1] - w[:, 0]) / 0.105
        poses = poses + 0.033 * np.stack([v * np.cos(poses[:, 2]), v * np.sin(poses[:, 2]), om], 1)
        if len(poses) > 1:
            min_gap = min(min_gap, float(np.linalg.norm(poses[0, :2] - poses[1, :2])))
        max_x = max(max_x, float(poses[:, 0].max()))
    return min_gap, max_x


def test_filter_keeps_robots_apart_and_inside_the_arena():
    head_on = np.array([[-0.3, 0.0, 0.0], [0.3, 0.02, np.pi]])
    full = np.full((2, 2), 12.5)
    assert _drive(head_on, full, 90, use_filter=False)[0] < 0.05  # they would drive through each other
    assert _drive(head_on, full, 90, use_filter=True)[0] > 0.11  # the packaged simulator's collision distance
    to_wall = np.array([[1.3, 0.0, 0.0]])
    assert _drive(to_wall, np.full((1, 2), 12.5), 90, use_filter=False)[1] > 1.6
    assert _drive(to_wall, np.full((1, 2), 12.5), 90, use_filter=True)[1] < 1.6


def test_scripted_robots_yield_to_given_commands():
    """safety_filter="cbf-scripted": robot 0's commands are taken as given (a learner), robot 1
    (scripted) takes the whole constraint: it gets out of the way of a robot that drives at it."""
    head_on = np.array([[-0.3, 0.0, 0.0], [0.3, 0.02, np.pi]])
    fixed = np.array([True, False])
    full = np.full((2, 2), 12.5)
    assert _drive(head_on, full, 90, use_filter=True, fixed=fixed)[0] > 0.11  # both drive at each other
    still = np.array([[12.5, 12.5], [0.0, 0.0]])
    assert _drive(head_on, still, 90, use_filter=False)[0] < 0.05
    assert _drive(head_on, still, 90, use_filter=True, fixed=fixed)[0] > 0.11  # the scripted one backs off
    apply = jax.jit(safety.wheel_filter("cbf-scripted", learners=fixed))
    out = np.asarray(
        apply(
            jnp.asarray([[-0.08, 0.0, 0.0], [0.08, 0.0, np.pi]], jnp.float32), jnp.asarray(still, jnp.float32)
        )
    )
    np.testing.assert_array_equal(out[0], still[0])
    assert out[1].mean() < -1.0  # robot 1 reverses away from robot 0
    with pytest.raises(ValueError, match="needs the learners"):
        safety.wheel_filter("cbf-scripted")


def test_filtered_wheels_stay_within_the_wheel_limit():
    """The certificate's (v, w) can ask up to pi rad/s of turn, beyond what the wheels give at speed;
    the env's filter clips per wheel as the export does, so no filtered command fails the check."""
    rng = np.random.default_rng(1)
    apply = jax.jit(safety.wheel_filter("cbf"))
    worst = 0.0
    for _ in range(20):
        poses, _ = _clustered(rng, 5)
        wheels = rng.choice([-12.5, 12.5], (5, 2))
        raw = barrier.filter_wheels(np, barrier.numpy_loop, safety.default_config(), poses, wheels)
        worst = max(worst, float(np.abs(raw).max()))
        out = np.asarray(apply(jnp.asarray(poses, jnp.float32), jnp.asarray(wheels, jnp.float32)))
        assert np.abs(out).max() <= magic_mj.robot.MAX_WHEEL_SPEED + 1e-5
    assert worst > magic_mj.robot.MAX_WHEEL_SPEED  # the unclipped certificate does exceed it


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="safety_radius must be >= 0.12"):
        safety.wheel_filter("cbf", {"safety_radius": 0.05})
    with pytest.raises(ValueError, match="unknown safety_filter 'qp'"):
        safety.wheel_filter("qp")


def test_robot_task_with_cbf_keeps_two_robots_from_colliding():
    env = magic_mj.make("pursuit-2", safety_filter="cbf", max_steps=20, capture_radius=0.01)
    state = env.place(jax.random.key(0), [[-0.3, 0.5, 0.0], [0.3, 0.52, np.pi]], prey=[1.5, -0.9])
    forward = jnp.full((env.n_agents, 2), 12.5)
    step = jax.jit(env.step)
    gaps = []
    for _ in range(12):  # 2.4 s: unfiltered they would meet after 0.7 s
        state = step(state, forward)
        p = np.asarray(env.robot_poses(state))
        gaps.append(np.linalg.norm(p[0, :2] - p[1, :2]))
    assert float(state.metrics["feas/collision_count"]) == 0
    assert (
        min(gaps) > 0.11 and np.asarray(env.robot_poses(state))[0, 0] > -0.3 + 0.05
    )  # it moved, then held off
