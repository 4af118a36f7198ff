"""Robot constants, wheel <-> unicycle conversion and the Robotarium's clipping."""

import numpy as np
import pytest

from magic_mj import robot


def robotarium_threshold(dxu: np.ndarray) -> np.ndarray:
    """Transcription of the Robotarium's `_threshold` (rps/robotarium_abc.py @ a36625d).

    dxu: [2, N] unicycle commands (v; w). Converts to wheel speeds, clips each wheel to the max
    wheel velocity, converts back.
    """
    wheel_radius, base_length, max_linear = 0.016, 0.105, 0.2
    max_wheel = max_linear / wheel_radius
    dxdd = np.vstack(
        (
            (2 * dxu[0, :] - base_length * dxu[1, :]) / (2 * wheel_radius),
            (2 * dxu[0, :] + base_length * dxu[1, :]) / (2 * wheel_radius),
        )
    )
    to_thresh = np.absolute(dxdd) > max_wheel
    dxdd[to_thresh] = max_wheel * np.sign(dxdd[to_thresh])
    return np.vstack(
        (wheel_radius / 2 * (dxdd[0, :] + dxdd[1, :]), wheel_radius / base_length * (dxdd[1, :] - dxdd[0, :]))
    )


def test_published_constants():
    assert robot.WHEEL_RADIUS == 0.016
    assert robot.AXLE_LENGTH == 0.105
    assert robot.MAX_WHEEL_SPEED == pytest.approx(12.5)
    assert robot.MAX_TURN_RATE == pytest.approx(2 * 0.016 * 12.5 / 0.105)
    assert robot.ARENA_BOUNDS == (-1.6, 1.6, -1.0, 1.0)


def test_clipping_matches_robotarium_on_random_commands():
    rng = np.random.default_rng(0)
    v = rng.uniform(-0.5, 0.5, 2000)
    w = rng.uniform(-10, 10, 2000)
    expected = robotarium_threshold(np.vstack([v, w]))
    ours = np.vstack(robot.threshold_unicycle(v, w))
    np.testing.assert_allclose(ours, expected, atol=1e-12)
    # The wheel path the env uses: convert, clip each wheel, and it is the same command.
    left, right = robot.uni_to_diff(v, w)
    clipped = robot.clip_wheels(np.stack([left, right], -1))
    np.testing.assert_allclose(
        np.vstack(robot.diff_to_uni(clipped[:, 0], clipped[:, 1])), expected, atol=1e-12
    )
    # Many of the samples saturate a wheel, so the clip is really exercised.
    assert np.mean(np.abs(np.stack([left, right])) > robot.MAX_WHEEL_SPEED) > 0.3


def test_conversions_round_trip():
    v, w = 0.13, -1.7
    left, right = robot.uni_to_diff(v, w)
    assert robot.diff_to_uni(left, right) == pytest.approx((v, w))
    # Positive yaw rate means the right wheel (at -y) runs faster.
    left, right = robot.uni_to_diff(0.0, 1.0)
    assert right > 0 > left


def test_physical_params_validation():
    with pytest.raises(ValueError, match="robot_mass"):
        robot.PhysicalParams(robot_mass=-1.0).validate()
    p = robot.PhysicalParams()
    assert p.force_limit() == pytest.approx(1.0 * 0.25 * 9.81 / 2)
