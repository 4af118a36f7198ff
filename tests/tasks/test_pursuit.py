"""Pursuit rules: arrival and freezing, the -0.05 penalty, termination, vision, fleeing prey."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import magic_mj
from magic_mj.tasks import pursuit

KEY = jax.random.key(0)
FULL = 12.5


@pytest.fixture(scope="module")
def env3():
    return magic_mj.make("pursuit-3")


def test_difficulty_mapping_matches_the_grid_levels():
    v5, t5 = pursuit.grid_equivalent(10, 40)
    v10, t10 = pursuit.grid_equivalent(20, 80)
    assert v5 == pytest.approx(0.428, abs=1e-3) and v10 == pytest.approx(0.214, abs=1e-3)
    assert t5 == pytest.approx(t10) == pytest.approx(50.6, abs=0.1)
    assert magic_mj.make("pursuit-5").cfg.vision_radius == pytest.approx(0.428)
    assert magic_mj.make("pursuit-10").cfg.vision_radius == pytest.approx(0.214)


def test_arrival_freezes_and_penalty_counts_searchers(env3):
    prey = (0.0, 0.0)
    poses = [[0.1, 0.0, 0.0], [-1.0, 0.5, 0.0], [1.0, -0.5, np.pi]]  # predator 0 is on the prey
    s = env3.place(KEY, poses, prey=prey)
    cmd = jnp.full((3, 2), FULL)  # everybody drives at full speed
    s = env3.step(s, cmd)
    arrived = np.asarray(s.task.rule.arrived)
    np.testing.assert_array_equal(arrived, [True, False, False])
    np.testing.assert_allclose(np.asarray(s.reward), [0.0, -0.05, -0.05])
    p0 = np.asarray(env3.robot_poses(s))[0]
    for _ in range(5):
        s = env3.step(s, cmd)
    # The arrived predator's wheels are stopped: it has not moved on.
    assert np.linalg.norm(np.asarray(env3.robot_poses(s))[0, :2] - p0[:2]) < 0.01
    assert not bool(s.terminated)
    np.testing.assert_allclose(float(s.metrics["return"]), -0.05 * 2 * 6 / 3, rtol=1e-5)


def test_terminates_exactly_when_the_last_predator_arrives(env3):
    r = env3.capture_radius
    # Predators 0 and 1 have arrived; predator 2 is 0.1 m outside the radius, heading at the prey.
    poses = [[r * 0.5, 0.0, 0.0], [0.0, r * 0.5, 0.0], [-(r + 0.1), 0.0, 0.0]]
    s = env3.place(KEY, poses, prey=(0.0, 0.0))
    steps = 0
    cmd = jnp.zeros((3, 2)).at[2].set(FULL)
    while not bool(s.done) and steps < 20:
        before = np.asarray(s.task.rule.arrived)
        s = env3.step(s, cmd)
        steps += 1
        if not bool(s.terminated):
            assert not np.all(np.asarray(s.task.rule.arrived))
    assert bool(s.terminated) and not bool(s.truncated)
    assert not before[2] and np.all(np.asarray(s.task.rule.arrived))
    assert float(s.metrics["success"]) == 1.0 and float(s.metrics["steps_taken"]) == steps
    # 0.1 m at 0.2 m/s is 0.5 s, about 3 decisions of 0.2 s.
    assert 2 <= steps <= 4


def test_prey_visible_only_within_vision_radius(env3):
    v = env3.cfg.vision_radius
    poses = [[v - 0.05, 0.0, np.pi], [-(v + 0.1), 0.0, 0.0], [0.0, 0.9, 0.0]]
    obs = np.asarray(env3.place(KEY, poses, prey=(0.0, 0.0)).obs)
    prey = slice(9 + 4 + 1, 9 + 4 + 1 + 4)
    assert obs[0, prey][-1] == 1.0 and obs[0, prey][2] == pytest.approx(v - 0.05, abs=1e-5)
    np.testing.assert_array_equal(obs[1, prey], 0.0)
    # In its own frame, predator 0 (facing -x) sees the prey straight ahead.
    assert obs[0, prey][0] == pytest.approx(v - 0.05, abs=1e-5)


def test_evading_prey_moves_away_from_a_predator_beside_it():
    env = magic_mj.make("pursuit-evade-2")
    poses = [[0.0, 0.0, 0.0], [-1.2, 0.8, 0.0], [0.25, 0.0, np.pi / 2]]  # prey is the last robot
    s = env.place(KEY, poses)
    d0 = np.linalg.norm(np.asarray(env.robot_poses(s))[2, :2])
    for _ in range(10):
        s = env.step(s, jnp.zeros((2, 2)))
    d1 = np.linalg.norm(np.asarray(env.robot_poses(s))[2, :2])
    assert d1 > d0 + 0.15, (d0, d1)
    assert not bool(s.terminated)


@pytest.mark.parametrize("n, rows", [(3, 12), (12, 12)])
def test_masks(n, rows):
    env = magic_mj.make(f"pursuit-{n}", max_predators=rows)
    s = env.reset(KEY)
    alive = np.asarray(s.alive)
    assert alive.shape == (rows,) and alive.sum() == n and np.all(alive[:n])
    obs = np.asarray(s.obs)
    assert np.all(obs[n:] == 0)
    slots = obs[:, 9 + 4 + 1 + 4 : -1].reshape(rows, rows - 1, 8)
    # No predator sees more others than exist, and the flags say which slots hold one.
    assert np.all(slots[:n, :, -1].sum(1) <= n - 1)
    assert np.all(slots[:, n - 1 :, :] == 0)


def test_bad_input():
    with pytest.raises(ValueError, match="2 to 16 predators"):
        magic_mj.make("pursuit-17")
    with pytest.raises(ValueError, match="max_predators"):
        magic_mj.make("pursuit-5", max_predators=3)
