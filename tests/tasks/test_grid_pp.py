"""Grid Predator-Prey against IC3Net's `predator_prey_env.py`: encoding, moves, rewards, episode ends."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.tasks import grid_pp
from magic_mj.tasks.grid_pp import GridPredatorPrey, PPGrid, PredatorPreyConfig

UP, RIGHT, DOWN, LEFT, STAY = 0, 1, 2, 3, 4


@functools.cache
def env_of(level: str, **overrides) -> GridPredatorPrey:
    return grid_pp.make_env(f"grid-pp-{level}", **overrides)


def reference_obs(dim: int, vision: int, predators, prey) -> np.ndarray:
    """Numpy transcription of the reference: `PredatorPreyEnv._set_grid` (cell ids arange(dim²), padded
    by `vision` with OUTSIDE_CLASS = dim²+1, one-hot over vocab dim²+4), `_get_obs` (+1 at PREDATOR_CLASS
    = dim²+3 per predator, +1 at PREY_CLASS = dim²+2 per prey, window grid[r:r+2v+1, c:c+2v+1] per
    predator) and `GymWrapper._flatten_obs` (reshape to [n, -1])."""
    base = dim * dim
    vocab = base + 4
    ids = np.pad(np.arange(base).reshape(dim, dim), vision, "constant", constant_values=base + 1)
    cells = np.zeros(ids.shape + (vocab,), dtype=int)
    rr, cc = np.meshgrid(np.arange(ids.shape[0]), np.arange(ids.shape[1]), indexing="ij")
    cells[rr, cc, ids] = 1
    for r, c in predators:
        cells[r + vision, c + vision, base + 3] += 1
    for r, c in prey:
        cells[r + vision, c + vision, base + 2] += 1
    w = 2 * vision + 1
    return np.stack([cells[r : r + w, c : c + w].reshape(-1) for r, c in predators])


def placed(env: GridPredatorPrey, predators, prey):
    """A fresh episode with predators and prey moved to the given cells."""
    state = env.reset(jax.random.PRNGKey(0))
    grid = grid_of(predators, prey)
    return state.replace(physics=grid, obs=env.observe(grid))


def act(*a):
    return jnp.asarray(a, jnp.int32)


@pytest.mark.parametrize(
    ("level", "n", "obs_size", "max_steps"),
    [("easy", 3, 29, 20), ("medium", 5, 936, 40), ("hard", 10, 3636, 80)],
)
def test_levels_shapes_and_reset_obs(level, n, obs_size, max_steps):
    env = env_of(level)
    assert (env.n_agents, env.obs_size, env.max_steps, env.action_size) == (n, obs_size, max_steps, 5)
    state = env.reset(jax.random.PRNGKey(1))
    assert state.obs.shape == (n, obs_size) and state.obs.dtype == jnp.float32
    assert state.alive.shape == (n,) and bool(state.alive.all())
    cfg = env.config
    want = reference_obs(
        cfg.dim, cfg.vision, np.asarray(state.physics.predator_pos), np.asarray(state.physics.prey_pos)
    )
    np.testing.assert_array_equal(np.asarray(state.obs), want)
    assert set(state.metrics) == set(env.metric_names)


def grid_of(predators, prey) -> PPGrid:
    return PPGrid(predator_pos=jnp.asarray(predators, jnp.int32), prey_pos=jnp.asarray(prey, jnp.int32))


@pytest.mark.parametrize(("dim", "vision"), [(10, 1), (5, 0), (6, 2)])
def test_obs_equals_reference_encoding_on_hand_built_states(dim, vision):
    env = env_of("medium", dim=dim, vision=vision)  # 5 predators
    last = dim - 1
    states = [
        ([(0, 0), (0, last), (last, 0), (last, last), (2, 3)], [(1, 1)]),  # corners see OUTSIDE
        ([(2, 2), (2, 2), (2, 3), (3, 2), (1, 2)], [(2, 3)]),  # stacked predators, one on the prey
        ([(4, 4), (4, 4), (4, 4), (4, 4), (4, 4)], [(4, 4)]),  # everyone on the prey
    ]
    for predators, prey in states:
        obs = np.asarray(env.observe(grid_of(predators, prey)))
        np.testing.assert_array_equal(obs, reference_obs(dim, vision, predators, prey))
    # Spot checks of the layout on the first state: centre cell of predator 0 is its own id, index
    # dim² is never set, OUTSIDE (dim²+1) marks the window cells off the grid.
    obs = np.asarray(env.observe(grid_of(*states[0]))).reshape(
        5, 2 * vision + 1, 2 * vision + 1, dim * dim + 4
    )
    assert obs[0, vision, vision, 0] == 1 and obs[3, vision, vision, dim * dim - 1] == 1
    assert obs[..., dim * dim].sum() == 0
    assert obs[0, :, :, dim * dim + 1].sum() == (2 * vision + 1) ** 2 - (vision + 1) ** 2


def test_moves_orientation_walls_and_stay():
    env = env_of("medium")  # 10x10, vision 1
    prey = [(9, 0)]
    state = placed(env, [(4, 4), (4, 4), (4, 4), (4, 4), (4, 4)], prey)
    nxt = env.step(state, act(UP, RIGHT, DOWN, LEFT, STAY))
    np.testing.assert_array_equal(
        np.asarray(nxt.physics.predator_pos), [(3, 4), (4, 5), (5, 4), (4, 3), (4, 4)]
    )
    np.testing.assert_array_equal(np.asarray(nxt.physics.prey_pos), prey)  # the prey is fixed
    # Moves off the grid are blocked.
    state = placed(env, [(0, 0), (0, 0), (9, 9), (9, 9), (0, 9)], prey)
    nxt = env.step(state, act(UP, LEFT, DOWN, RIGHT, RIGHT))
    np.testing.assert_array_equal(
        np.asarray(nxt.physics.predator_pos), [(0, 0), (0, 0), (9, 9), (9, 9), (0, 9)]
    )
    np.testing.assert_array_equal(
        np.asarray(nxt.obs), reference_obs(10, 1, [(0, 0), (0, 0), (9, 9), (9, 9), (0, 9)], prey)
    )


def test_vision_at_least_dim_blocks_down_and_right_like_the_reference():
    # The reference checks padded cell (min(dim-1, r+v+1), c+v) for DOWN: with v >= dim it is padding.
    env = GridPredatorPrey(PredatorPreyConfig(dim=3, n_predators=4, vision=3, max_steps=5))
    state = placed(env, [(1, 1)] * 4, [(2, 2)])
    nxt = env.step(state, act(UP, RIGHT, DOWN, LEFT))
    np.testing.assert_array_equal(np.asarray(nxt.physics.predator_pos), [(0, 1), (1, 1), (1, 1), (1, 0)])


def _run(env, state, actions):
    out = []
    for a in actions:
        state = env.step(state, act(*a))
        out.append(state)
    return out


def test_mixed_reward_freeze_and_termination_when_the_last_predator_arrives():
    env = env_of("medium")
    # Predator i is i+1 cells left of the prey; all go RIGHT, so predator i arrives at step i+1.
    state = placed(env, [(5, 4), (5, 3), (5, 2), (5, 1), (5, 0)], [(5, 5)])
    states = _run(env, state, [(RIGHT,) * 5] * 5)
    for k, s in enumerate(states, start=1):
        searching = 5 - k
        np.testing.assert_allclose(np.asarray(s.reward), [0.0] * k + [-0.05] * searching, rtol=1e-6)
        np.testing.assert_allclose(float(s.reward.sum()), -0.05 * searching, rtol=1e-6)
        # Arrived predators are frozen on the prey although they keep choosing RIGHT.
        np.testing.assert_array_equal(np.asarray(s.physics.predator_pos[:k]), [(5, 5)] * k)
        assert bool(s.terminated) == (k == 5) and not bool(s.truncated)
        assert float(s.metrics["n_arrived"]) == k and float(s.metrics["success"]) == (k == 5)
    end = states[-1]
    assert float(end.metrics["steps_taken"]) == 5
    # Predator i collects -0.05 for each of its i searching steps: mean (0+1+2+3+4)/5 · -0.05.
    np.testing.assert_allclose(float(end.metrics["return"]), -0.1, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(end.task.episode_return), [0, -0.05, -0.1, -0.15, -0.2], rtol=1e-6)


def test_truncation_at_max_steps_and_arrival_on_the_last_step_terminates():
    env = env_of("easy")  # 20 steps
    state = placed(env, [(0, 0), (0, 1), (0, 2)], [(4, 4)])
    states = _run(env, state, [(STAY,) * 3] * 20)
    assert [bool(s.truncated) for s in states] == [False] * 19 + [True]
    assert not any(bool(s.terminated) for s in states)
    end = states[-1]
    assert float(end.metrics["success"]) == 0 and float(end.metrics["steps_taken"]) == 20
    np.testing.assert_allclose(float(end.metrics["return"]), -0.05 * 20, rtol=1e-6)
    # The last predator arrives exactly at step max_steps: terminated, not truncated.
    state = placed(env, [(4, 3), (4, 3), (3, 4)], [(4, 4)])
    states = _run(env, state, [(STAY,) * 3] * 19 + [(RIGHT, RIGHT, DOWN)])
    assert [(bool(s.terminated), bool(s.truncated)) for s in states[-2:]] == [(False, False), (True, False)]
    assert float(states[-1].metrics["success"]) == 1


@pytest.mark.parametrize(("mode", "on_prey_reward"), [("cooperative", 0.05 * 2), ("competitive", 0.05 / 2)])
def test_cooperative_and_competitive_rewards(mode, on_prey_reward):
    env = GridPredatorPrey(PredatorPreyConfig(dim=5, n_predators=3, vision=1, max_steps=10, mode=mode))
    s = env.step(placed(env, [(2, 1), (2, 3), (0, 0)], [(2, 2)]), act(RIGHT, LEFT, STAY))
    np.testing.assert_allclose(np.asarray(s.reward), [on_prey_reward, on_prey_reward, -0.05], rtol=1e-6)
    s = env.step(placed(env, [(2, 1), (2, 3), (2, 2)], [(2, 2)]), act(RIGHT, LEFT, STAY))
    assert not bool(s.terminated)  # only mixed mode ends the episode


def test_reset_cells_distinct_and_uniform():
    env = env_of("easy")  # 25 cells, 3 predators + 1 prey
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 5000))
    cells = np.concatenate([np.asarray(states.physics.predator_pos), np.asarray(states.physics.prey_pos)], 1)
    flat = cells[..., 0] * 5 + cells[..., 1]  # [5000, 4]
    assert all(len(set(row)) == 4 for row in flat.tolist())
    for who in range(4):  # each entity's cell is uniform: 200 expected per cell, sd ~14
        counts = np.bincount(flat[:, who], minlength=25)
        assert counts.min() > 140 and counts.max() < 260, counts


def test_bad_actions_raise():
    env = env_of("medium")
    state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="shape"):
        env.step(state, jnp.zeros((4,), jnp.int32))
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        env.step(state, act(0, 1, 2, 3, 5))
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        env.step(state, act(0, 1, 2, 3, -1))
    with pytest.raises(ValueError, match="integers"):
        env.step(state, jnp.zeros((5,), jnp.float32))


def test_jit_vmap_batch_matches_single_steps():
    env = env_of("medium")
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    batch = jax.jit(jax.vmap(env.reset))(keys)
    actions = jax.random.randint(jax.random.PRNGKey(5), (3, 5), 0, 5)
    stepped = jax.jit(jax.vmap(env.step))(batch, actions)
    assert stepped.obs.shape == (3, 5, 936) and stepped.reward.shape == (3, 5)
    for i in range(3):
        single = env.step(env.reset(keys[i]), actions[i])
        np.testing.assert_array_equal(np.asarray(stepped.obs[i]), np.asarray(single.obs))


def test_make_env_names_and_errors():
    assert env_of("hard").name == "grid-pp-hard"
    assert grid_pp.make_env("grid-pp-medium", max_steps=7).max_steps == 7
    with pytest.raises(ValueError, match="grid-pp-easy"):
        grid_pp.make_env("grid-pp-huge")
    with pytest.raises(ValueError, match="unknown config fields"):
        grid_pp.make_env("grid-pp-easy", nagents=4)
    with pytest.raises(ValueError, match="n_prey"):
        PredatorPreyConfig(n_prey=2)
    with pytest.raises(ValueError, match="mode"):
        PredatorPreyConfig(mode="selfish")
