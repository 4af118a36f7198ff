"""Robotarium profiles and their feasibility counts against transcriptions of each release's
`_validate` (the loops below are copied from the simulators' source, cited per function)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj import feasibility, robot


def _uni_to_diff(dxu, r, base):
    return np.vstack([(2 * dxu[0] - base * dxu[1]) / (2 * r), (2 * dxu[0] + base * dxu[1]) / (2 * r)])


def validate_v2(p, dxu, errors):
    """robotarium/robotarium_python_simulator@b23069e rps/robotarium_abc.py `_validate`."""
    b, n = (-1.6, 1.6, -1.0, 1.0), p.shape[1]
    x, y = p[0], p[1]
    if np.any((x < b[0]) | (x > b[1]) | (y < b[2]) | (y > b[3])):
        errors["robots_outside_boundaries"] = errors.get("robots_outside_boundaries", 0) + 1
    centres = p[:2] + 0.025 * np.vstack([np.cos(p[2]), np.sin(p[2])])
    for i in range(n - 1):
        for j in range(i + 1, n):
            if np.linalg.norm(centres[:, i] - centres[:, j]) <= 0.135:
                errors["robots_too_close"] = errors.get("robots_too_close", 0) + 1
    if np.any(np.abs(_uni_to_diff(dxu, 0.016, 0.11)) > 0.2 / 0.016):
        errors["exceeded_actuator_limits"] = errors.get("exceeded_actuator_limits", 0) + 1
    return errors


def validate_a36625d(p, dxu, errors):
    """Same repository @a36625d rps/robotarium_abc.py `_validate`; `call_at_scripts_end` reports
    max(errors[...].values()) for boundary and collision."""
    b, n = (-1.6, -1, 3.2, 2), p.shape[1]
    for i in range(n):
        if p[0, i] < b[0] or p[0, i] > b[0] + b[2] or p[1, i] < b[1] or p[1, i] > b[1] + b[3]:
            errors.setdefault("boundary", {}).setdefault(i, 0)
            errors["boundary"][i] += 1
    for j in range(n - 1):
        for k in range(j + 1, n):
            first = p[:2, j] + 0.025 * np.array([np.cos(p[2, j]), np.sin(p[2, j])])
            second = p[:2, k] + 0.025 * np.array([np.cos(p[2, k]), np.sin(p[2, k])])
            if np.linalg.norm(first - second) <= 0.135:
                c = errors.setdefault("collision", {})
                c[j], c[k] = c.get(j, 0) + 1, c.get(k, 0) + 1
    if np.any(np.abs(_uni_to_diff(dxu, 0.016, 0.105)) > 0.2 / 0.016):
        errors["actuator"] = errors.get("actuator", 0) + 1
    return errors


def validate_pypi(p, dxu, errors):
    """robotarium-python-simulator==0.0.0 rps/robotarium_abc.py `_validate`."""
    b, n = (-1.6, -1, 3.2, 2), p.shape[1]
    for i in range(n):
        if p[0, i] < b[0] or p[0, i] > b[0] + b[2] or p[1, i] < b[1] or p[1, i] > b[1] + b[3]:
            errors["boundary"] = errors.get("boundary", 0) + 1
    for j in range(n - 1):
        for k in range(j + 1, n):
            if np.linalg.norm(p[:2, j] - p[:2, k]) <= 0.11:
                errors["collision"] = errors.get("collision", 0) + 1
    if np.any(np.abs(_uni_to_diff(dxu, 0.016, 0.105)) > 0.2 / 0.016):
        errors["actuator"] = errors.get("actuator", 0) + 1
    return errors


def reported(name, errors):
    """The three numbers each release prints at the end of a run."""
    if name == "v2.0.0-github":
        keys = ("robots_outside_boundaries", "robots_too_close", "exceeded_actuator_limits")
        return [errors.get(k, 0) for k in keys]
    if name == "a36625d-github":
        return [
            max(errors.get("boundary", {0: 0}).values()),
            max(errors.get("collision", {0: 0}).values()),
            errors.get("actuator", 0),
        ]
    return [errors.get("boundary", 0), errors.get("collision", 0), errors.get("actuator", 0)]


VALIDATE = {"v2.0.0-github": validate_v2, "a36625d-github": validate_a36625d, "pypi-0.0.0": validate_pypi}


def crowded_run(rng, n_steps=60, n=6):
    """A crowded run near the corner: robots wander in a 0.5 m box that straddles the boundary,
    so pairs and boundary crossings both occur, under commands that sometimes exceed the limit."""
    poses = np.stack(
        [
            rng.uniform(1.35, 1.75, (n_steps, n)),
            rng.uniform(0.75, 1.15, (n_steps, n)),
            rng.uniform(-np.pi, np.pi, (n_steps, n)),
        ],
        axis=-1,
    )
    wheels = rng.uniform(-14.0, 14.0, (n_steps, n, 2))
    return poses, wheels


@pytest.mark.parametrize("name", list(feasibility.PROFILES))
def test_counts_equal_each_release_on_a_crowded_run(name):
    profile = feasibility.get_profile(name)
    poses, wheels = crowded_run(np.random.default_rng(3))
    errors = {}
    for t in range(poses.shape[0]):
        # The simulator receives unicycle commands: the wheels converted with its own base length.
        v, w = robot.diff_to_uni(wheels[t, :, 0], wheels[t, :, 1], profile.wheel_radius, profile.base_length)
        errors = VALIDATE[name](poses[t].T, np.vstack([v, w]), errors)
    expected = reported(name, errors)
    got = feasibility.trajectory_counts(jnp.asarray(poses), jnp.asarray(wheels), profile=profile)
    got = [float(got[k]) for k in ("boundary", "collision", "wheel_limit")]
    assert all(e > 0 for e in expected), expected  # every check really fired
    np.testing.assert_allclose(got, expected, atol=1e-3)
    if profile.collision_count == "pair" and profile.boundary_count != "robot-max":
        per_step = [
            feasibility.step_counts(jnp.asarray(poses[t]), jnp.asarray(wheels[t]), profile=profile)
            for t in range(len(poses))
        ]
        summed = [sum(float(c[k]) for c in per_step) for k in ("boundary", "collision", "wheel_limit")]
        np.testing.assert_allclose(summed, expected, atol=1e-3)


def test_an_isolated_pair_counts_once_and_flags_both():
    poses = jnp.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.0], [1.0, 0.5, 0.0]])
    counts = feasibility.step_counts(poses, jnp.zeros((3, 2)))
    assert float(counts["collision"]) == 1.0
    np.testing.assert_array_equal(
        np.asarray(feasibility.check(poses, jnp.zeros((3, 2)))["collision"]), [True, True, False]
    )
    # Two robots out of bounds in one iteration: V2 counts the iteration once, PyPI 0.0.0 per robot.
    out = jnp.array([[1.65, 0.0, 0.0], [-1.65, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert float(feasibility.step_counts(out, jnp.zeros((3, 2)))["boundary"]) == 1.0
    assert (
        float(
            feasibility.step_counts(out, jnp.zeros((3, 2)), profile=feasibility.get_profile("pypi-0.0.0"))[
                "boundary"
            ]
        )
        == 2.0
    )


def test_profiles_and_their_errors():
    default = feasibility.DEFAULT_PROFILE
    assert default.name == "v2.0.0-github" and feasibility.get_profile() is default
    assert feasibility.get_profile(default) is default and str(default) == "v2.0.0-github"
    assert default.base_length == default.axle_length == 0.11 and default.collider_offset == 0.01
    old = feasibility.get_profile("pypi-0.0.0")
    assert old.base_length == robot.AXLE_LENGTH and not old.clips_wheels and old.safety_radius == 0.11
    for p in feasibility.PROFILES.values():
        assert p.boundary == robot.ARENA_BOUNDS and p.max_wheel_speed == pytest.approx(robot.MAX_WHEEL_SPEED)
    with pytest.raises(ValueError, match="unknown Robotarium profile 'v3'"):
        feasibility.get_profile("v3")
    with pytest.raises(ValueError, match="collision_count"):
        dataclasses.replace(default, collision_count="robot")
    with pytest.raises(ValueError, match="base_length"):
        dataclasses.replace(default, base_length=-0.1)
    with pytest.raises(ValueError, match="trajectory_counts"):
        feasibility.step_counts(
            jnp.zeros((2, 3)), jnp.zeros((2, 2)), profile=feasibility.get_profile("a36625d-github")
        )


def test_soccer_env_counts_a_robot_past_the_boundary():
    """The walls let a robot's centre cross the boundary, and the env counts it (before the walls
    were moved outside the boundary the check could never fire)."""
    import magic_mj

    env = magic_mj.make("soccer-3v2", kind="continuous")
    poses = [[1.58, 0.6, 0.0], [-1.0, 0.0, 0.0], [-1.0, -0.5, 0.0], [1.4, 0.0, np.pi / 2], [0.6, -0.6, np.pi]]
    s = env.place(jax.random.key(0), poses, ball=(-0.5, 0.0))
    step = jax.jit(env.step)
    for _ in range(3):
        s = step(s, jnp.zeros((env.n_agents, 2)).at[0].set(robot.MAX_WHEEL_SPEED))
    assert float(env.robot_poses(s)[0, 0]) > robot.ARENA_BOUNDS[1]
    assert float(s.metrics["feas/boundary_steps"]) >= 3 and float(s.metrics["feas/boundary_count"]) >= 3
