"""Grid Traffic Junction against IC3Net's `traffic_junction_env.py` / `traffic_helper.py`: geometry,
encoding, driving, collisions, arrivals, episode ends."""

from __future__ import annotations

import functools
import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.tasks import grid_tj
from magic_mj.tasks.grid_tj import GridTrafficJunction, TJCars, TrafficJunctionConfig

GAS, BRAKE = 0, 1


@functools.cache
def env_of(level: str, **overrides) -> GridTrafficJunction:
    return grid_tj.make_env(f"grid-tj-{level}", **overrides)


def reference_ids(difficulty: str, dim: int) -> tuple[np.ndarray, int]:
    """Numpy transcription of `TrafficJunctionEnv._set_grid` with `traffic_helper.get_road_blocks`:
    grid (dim+1 wide for easy) full of OUTSIDE_CLASS = BASE, each road block in turn numbered
    arange(start, start + size) row-major, later blocks overwriting earlier ones."""
    side = dim + 1 if difficulty == "easy" else dim
    h = w = side
    blocks = {
        "easy": [np.s_[h // 2, :], np.s_[:, w // 2]],
        "medium": [np.s_[h // 2 - 1 : h // 2 + 1, :], np.s_[:, w // 2 - 1 : w // 2 + 1]],
        "hard": [
            np.s_[h // 3 - 2 : h // 3, :],
            np.s_[2 * h // 3 : 2 * h // 3 + 2, :],
            np.s_[:, w // 3 - 2 : w // 3],
            np.s_[:, 2 * h // 3 : 2 * h // 3 + 2],
        ],
    }[difficulty]
    base = {"easy": 2 * dim, "medium": 4 * dim, "hard": 8 * dim}[difficulty]
    grid = np.full((side, side), base)
    start = 0
    for block in blocks:
        size = grid[block].size
        grid[block] = np.arange(start, start + size).reshape(grid[block].shape)
        start += size
    return grid, base


def reference_obs(difficulty, dim, vision, n_paths, loc, route, last_act, alive) -> np.ndarray:
    """Numpy transcription of `TrafficJunctionEnv._get_obs` (vocab_type bool) + `_flatten_obs`: one-hot
    of the padded id grid over vocab BASE+3, +1 at CAR_CLASS = BASE+2 for every car (dead ones sit at
    (0, 0)), per car (last_act / 1, route_id / (npath-1), window grid[r:r+2v+1, c:c+2v+1]), all zero
    when dead."""
    ids, base = reference_ids(difficulty, dim)
    pad = np.pad(ids, vision, "constant", constant_values=base)
    cells = np.zeros(pad.shape + (base + 3,))
    rr, cc = np.meshgrid(np.arange(pad.shape[0]), np.arange(pad.shape[1]), indexing="ij")
    cells[rr, cc, pad] = 1
    for r, c in loc:
        cells[r + vision, c + vision, base + 2] += 1
    w = 2 * vision + 1
    rows = []
    for i, (r, c) in enumerate(loc):
        row = np.concatenate(
            [[last_act[i] / 1, route[i] / (n_paths - 1)], cells[r : r + w, c : c + w].reshape(-1)]
        )
        rows.append(row if alive[i] else np.zeros_like(row))
    return np.stack(rows)


def flat_routes(env):
    return [p for r in env.routes for p in r]


def placed(env: GridTrafficJunction, cars: dict[int, tuple[int, int, int, int]]):
    """A fresh episode where slot -> (route id, position on it, last action, wait) are alive cars."""
    state = env.reset(jax.random.PRNGKey(0))
    n = env.n_agents
    routes = flat_routes(env)
    loc, route, pos, last, wait = (
        np.zeros((n, 2), int),
        np.full(n, -1),
        np.full(n, -1),
        np.zeros(n, int),
        np.zeros(n, int),
    )
    alive = np.zeros(n, bool)
    for i, (rid, k, a, tau) in cars.items():
        loc[i], route[i], pos[i], last[i], wait[i], alive[i] = routes[rid][k], rid, k, a, tau, True
    phys = TJCars(*(jnp.asarray(x, jnp.int32) for x in (loc, route, pos, last)))
    alive = jnp.asarray(alive)
    return state.replace(
        physics=phys,
        alive=alive,
        obs=env.observe(phys, alive),
        task=state.task.replace(wait=jnp.asarray(wait, jnp.int32)),
    )


def acts(*a):
    return jnp.asarray(a, jnp.int32)


@pytest.mark.parametrize(
    ("level", "n", "obs_size", "max_steps", "add_rate", "n_paths", "side"),
    [
        ("easy", 5, 137, 20, 0.3, 2, 7),
        ("medium", 10, 533, 40, 0.2, 12, 14),
        ("hard", 20, 1325, 80, 0.05, 56, 18),
    ],
)
def test_levels_shapes_and_empty_reset(level, n, obs_size, max_steps, add_rate, n_paths, side):
    env = env_of(level)
    cfg = env.config
    assert (env.n_agents, env.obs_size, env.max_steps, env.action_size) == (n, obs_size, max_steps, 2)
    assert (cfg.add_rate, cfg.n_paths, cfg.side, len(flat_routes(env))) == (add_rate, n_paths, side, n_paths)
    state = env.reset(jax.random.PRNGKey(0))
    assert state.obs.shape == (n, obs_size) and float(jnp.abs(state.obs).sum()) == 0
    assert not bool(state.alive.any())  # the reference starts with no car in the system
    assert set(state.metrics) == set(env.metric_names) and float(state.metrics["success"]) == 1


@pytest.mark.parametrize(("level", "dim"), [("easy", 6), ("medium", 14), ("hard", 18)])
def test_cell_ids_match_reference(level, dim):
    ids, base = reference_ids(level, dim)
    np.testing.assert_array_equal(grid_tj.cell_ids(env_of(level).config), ids)
    assert env_of(level).config.base == base


def test_easy_ids_quirk_and_medium_junction_ids():
    ids = grid_tj.cell_ids(env_of("easy").config)  # 7x7, BASE 12 but 14 road cells
    assert ids[5, 3] == 12 == env_of("easy").config.base  # same class as OUTSIDE
    assert ids[6, 3] == 13 and ids[3, 3] == 10  # the column block overwrote the row's id 3
    ids = grid_tj.cell_ids(env_of("medium").config)
    np.testing.assert_array_equal(ids[6:8, 6:8], [[40, 41], [42, 43]])
    assert not np.isin([6, 7, 20, 21], ids).any()  # the row block's junction ids are lost


def _fingerprint(env) -> str:
    cells = np.concatenate([np.asarray(p).reshape(-1) for p in flat_routes(env)]).astype(np.int64)
    return hashlib.sha256(cells.tobytes()).hexdigest()


def test_route_geometry_matches_reference():
    # Fingerprints of the reference's routes (`_set_paths_easy`, `traffic_helper.get_routes`), all
    # cells of all routes in route-id order as int64 (row, col) pairs.
    assert _fingerprint(env_of("easy")) == "6da8cdcaecfe968da45b549464ec30d70f2e8a8bf43d8c99410af2a5056b3115"
    assert (
        _fingerprint(env_of("medium")) == "d5c8b5787f27792baf6e5f608a96306469b15388335e6e9f482bccb3fbc009ff"
    )
    assert _fingerprint(env_of("hard")) == "7c7b3269c8ff69fd7e7c1175acb441366a6ccfff181f3503e0070c62b2cc56f6"
    easy = flat_routes(env_of("easy"))
    np.testing.assert_array_equal(easy[0], [(i, 3) for i in range(7)])  # TOP -> DOWN
    np.testing.assert_array_equal(easy[1], [(3, i) for i in range(7)])  # LEFT -> RIGHT
    medium = flat_routes(env_of("medium"))
    down = [(i, 6) for i in range(7)]
    np.testing.assert_array_equal(medium[0], down + [(i, 6) for i in range(7, 14)])  # straight
    np.testing.assert_array_equal(medium[1], down + [(6, i) for i in range(5, -1, -1)])  # right turn
    np.testing.assert_array_equal(medium[2], down + [(7, 6)] + [(7, i) for i in range(7, 14)])  # left turn
    assert [len(p) for p in medium] == [14, 13, 15] * 4
    hard = env_of("hard").routes
    assert [len(r) for r in hard] == [7] * 8
    one_junction = [18, 17, 27, 9, 19, 26, 20]  # right turn straight to the exit at the first junction
    other = [18, 25, 19, 17, 16, 26, 11]  # left turn straight to the exit
    assert [[len(p) for p in r] for r in hard] == [
        one_junction,
        other,
        other,
        one_junction,
        other,
        one_junction,
        one_junction,
        other,
    ]
    starts = [(0, 4), (0, 12), (5, 0), (13, 0), (17, 5), (17, 13), (4, 17), (12, 17)]
    assert [tuple(r[0][0]) for r in hard] == starts
    for level in ("medium", "hard"):
        env = env_of(level)
        ids = grid_tj.cell_ids(env.config)
        for p in flat_routes(env):
            assert np.all(np.abs(np.diff(p, axis=0)).sum(1) == 1)  # one cell per step
            assert np.all(ids[p[:, 0], p[:, 1]] < env.config.base)  # on the road
            assert p[-1].min() == 0 or p[-1].max() == env.config.side - 1  # ends on the border


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_obs_equals_reference_encoding_on_hand_built_states(level):
    env = env_of(level)
    cfg = env.config
    n_per = env.paths_per_entry
    # slot -> (route, position, last action, wait): two cars stacked on route 0's cell 3, one at a
    # route's start, one near the end of the last route, others dead (at (0, 0)).
    spec = {
        0: (0, 3, GAS, 3),
        1: (0, 3, BRAKE, 5),
        3: (n_per, 0, BRAKE, 0),
        4: (cfg.n_paths - 1, len(flat_routes(env)[-1]) - 2, GAS, 9),
    }
    if level == "easy":
        spec[2] = (0, 4, GAS, 4)  # sees cell (5, 3), whose id is the OUTSIDE class
    state = placed(env, spec)
    phys = state.physics
    want = reference_obs(
        level, cfg.dim, cfg.vision, cfg.n_paths, np.asarray(phys.loc), np.asarray(phys.route),
        np.asarray(phys.last_act), np.asarray(state.alive),
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(state.obs), want, atol=1e-7)
    assert float(state.obs[1, 0]) == 1.0 and float(state.obs[0, 0]) == 0.0  # last action
    np.testing.assert_allclose(float(state.obs[4, 1]), 1.0)  # route id / (npath - 1)
    assert float(jnp.abs(state.obs[~state.alive]).sum()) == 0


def test_gas_brake_wait_penalty_and_leaving_the_system():
    env = env_of("easy", add_rate=0.0)  # no arrivals: only our car
    state = placed(env, {0: (0, 0, GAS, 0)})
    rewards = []
    state = env.step(state, acts(BRAKE, 0, 0, 0, 0))
    assert tuple(np.asarray(state.physics.loc[0])) == (0, 3) and float(state.obs[0, 0]) == 1.0
    rewards.append(float(state.reward[0]))
    for k in range(1, 7):
        state = env.step(state, acts(GAS, 0, 0, 0, 0))
        assert tuple(np.asarray(state.physics.loc[0])) == (k, 3) and float(state.obs[0, 0]) == 0.0
        rewards.append(float(state.reward[0]))
        assert bool(state.alive[0]) and not bool(state.task.is_completed[0])
    np.testing.assert_allclose(rewards, [-0.01 * tau for tau in range(1, 8)], rtol=1e-5)  # -0.01·τ
    state = env.step(state, acts(GAS, 0, 0, 0, 0))  # past the route's end: the car leaves
    assert not bool(state.alive[0]) and bool(state.task.is_completed[0])
    assert tuple(np.asarray(state.physics.loc[0])) == (0, 0) and int(state.task.wait[0]) == 0
    assert float(state.reward[0]) == 0 and float(jnp.abs(state.obs).sum()) == 0
    assert float(jnp.abs(state.reward[1:]).sum()) == 0  # dead slots get nothing
    np.testing.assert_allclose(float(state.metrics["return"]), sum(rewards) / 5, rtol=1e-5)
    state = env.step(state, acts(GAS, 0, 0, 0, 0))
    assert not bool(state.task.is_completed[0]) and not bool(state.alive.any())


def test_finished_slot_respawns_in_the_same_step_with_its_stale_last_action():
    env = env_of("easy", add_rate=1.0, n_agents=1)
    state = placed(env, {0: (0, 6, BRAKE, 7)})  # braked on its route's last cell
    state = env.step(state, acts(GAS))  # leaves, then the TOP entry (first in order) refills it
    assert bool(state.task.is_completed[0]) and bool(state.alive[0])
    assert tuple(np.asarray(state.physics.loc[0])) == (0, 3) and int(state.physics.route_pos[0]) == 0
    assert float(state.obs[0, 0]) == 1.0  # the previous life's BRAKE
    assert float(state.reward[0]) == 0.0  # τ = 0 on arrival


def test_collision_penalty_and_success():
    env = env_of("easy", add_rate=0.0)
    # Car 0 southbound at (1, 3), car 1 eastbound at (3, 1); three dead cars share (0, 0) harmlessly.
    state = placed(env, {0: (0, 1, GAS, 1), 1: (1, 1, GAS, 1)})
    state = env.step(state, acts(GAS, GAS, 0, 0, 0))  # (2, 3) and (3, 2): no collision yet
    np.testing.assert_allclose(np.asarray(state.reward[:2]), [-0.02, -0.02], rtol=1e-5)
    assert float(state.metrics["success"]) == 1 and float(state.metrics["collisions"]) == 0
    state = env.step(state, acts(GAS, GAS, 0, 0, 0))  # both on the junction cell (3, 3)
    np.testing.assert_allclose(np.asarray(state.reward), [-10.03, -10.03, 0, 0, 0], rtol=1e-5)
    assert float(state.metrics["success"]) == 0 and float(state.metrics["collisions"]) == 2
    state = env.step(state, acts(GAS, BRAKE, 0, 0, 0))  # apart again; the failure sticks
    np.testing.assert_allclose(np.asarray(state.reward[:2]), [-0.04, -0.04], rtol=1e-5)
    assert float(state.metrics["success"]) == 0 and float(state.metrics["collisions"]) == 2
    np.testing.assert_allclose(float(state.metrics["return"]), 2 * (-0.02 - 10.03 - 0.04) / 5, rtol=1e-5)


def test_arrivals_fill_entries_in_order_up_to_n_max():
    env = env_of("hard", add_rate=1.0)  # 8 entries, 20 slots, cars brake on their entry cells
    state = env.reset(jax.random.PRNGKey(1))
    new_entries = []
    for _ in range(4):
        before = np.asarray(state.alive)
        state = env.step(state, jnp.ones(20, jnp.int32))
        new = np.asarray(state.alive) & ~before
        route = np.asarray(state.physics.route)[new]
        new_entries.append(sorted((route // 7).tolist()))
        starts = np.stack([flat_routes(env)[r][0] for r in route]) if len(route) else np.zeros((0, 2))
        np.testing.assert_array_equal(np.asarray(state.physics.loc)[new], starts)
    # One car per entry while slots are free; the 4 left go to the first entries in order; then full.
    assert new_entries == [list(range(8)), list(range(8)), [0, 1, 2, 3], []]
    empty = env_of("easy", add_rate=0.0)
    state = empty.step(empty.reset(jax.random.PRNGKey(1)), jnp.zeros(5, jnp.int32))
    assert not bool(state.alive.any())


def test_arrival_statistics():
    env = env_of("medium")  # 4 entries, 3 routes each, p = 0.2, 10 slots
    n_env = 2000
    batch = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), n_env))
    state = jax.jit(jax.vmap(env.step))(batch, jnp.zeros((n_env, 10), jnp.int32))
    alive = np.asarray(state.alive)
    route = np.asarray(state.physics.route)[alive]
    per_entry = np.bincount(route // 3, minlength=4) / n_env
    np.testing.assert_allclose(per_entry, 0.2, atol=0.03)  # sd 0.009
    np.testing.assert_allclose(np.bincount(route % 3, minlength=3) / len(route), 1 / 3, atol=0.05)
    slots = np.bincount(np.nonzero(alive)[1], minlength=10) / alive.sum()
    np.testing.assert_allclose(slots, 0.1, atol=0.03)  # a uniformly chosen dead slot


def test_never_terminates_and_truncates_at_max_steps():
    env = env_of("easy")
    state = env.reset(jax.random.PRNGKey(3))
    keys = jax.random.split(jax.random.PRNGKey(4), 20)
    ends = []
    for k in keys:
        state = env.step(state, jax.random.randint(k, (5,), 0, 2))
        ends.append((bool(state.terminated), bool(state.truncated)))
    assert ends == [(False, False)] * 19 + [(False, True)]
    assert float(state.metrics["steps_taken"]) == 20 and float(state.metrics["add_rate"]) == pytest.approx(
        0.3
    )


def test_bad_actions_and_configs_raise():
    env = env_of("easy")
    state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="shape"):
        env.step(state, jnp.zeros((4,), jnp.int32))
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        env.step(state, acts(0, 1, 2, 0, 0))
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        env.step(state, acts(0, 1, -1, 0, 0))
    with pytest.raises(ValueError, match="integers"):
        env.step(state, jnp.zeros((5,), jnp.float32))
    with pytest.raises(ValueError, match="even"):
        TrafficJunctionConfig(difficulty="easy", dim=7)
    with pytest.raises(ValueError, match="multiple of 3"):
        TrafficJunctionConfig(difficulty="hard", dim=16)
    with pytest.raises(ValueError, match="grid-tj-easy"):
        grid_tj.make_env("grid-pp-easy")
    with pytest.raises(ValueError, match="unknown config fields"):
        grid_tj.make_env("grid-tj-easy", nagents=3)
    assert env.name == "grid-tj-easy"


def test_completion_cuts_the_return_and_the_loss_weights_the_after_step_alive_mask():
    # One car slot, certain arrivals: the car enters at step 0 (it was dead when the policy acted),
    # drives the 7-cell route, leaves at step 7 and a new car takes its slot in the same step.
    from magic_mj.learn import returns as returns_lib
    from magic_mj.learn import rollout as R
    from magic_mj.learn.reinforce import reinforce_loss
    from tests.learn.toy_policy import ToyPolicy

    env = env_of("easy", add_rate=1.0, n_agents=1, max_steps=12)
    state = env.reset(jax.random.PRNGKey(3))
    seen = {k: [] for k in ("obs", "alive", "reward", "next_alive", "agent_end", "truncated")}
    for _ in range(12):
        seen["obs"].append(state.obs)
        seen["alive"].append(state.alive)
        state = env.step(state, acts(GAS))
        for k, v in (("reward", state.reward), ("next_alive", state.alive), ("truncated", state.truncated)):
            seen[k].append(v)
        seen["agent_end"].append(env.agent_end(state))
    ep = {k: jnp.stack(v)[:, None] for k, v in seen.items()}  # [T=12, B=1, ...]
    end = np.asarray(ep["agent_end"])[:, 0, 0]
    assert end.tolist() == [t == 7 for t in range(12)] and bool(ep["next_alive"][7, 0, 0])  # respawned
    assert not bool(ep["alive"][0, 0, 0]) and bool(ep["next_alive"][0, 0, 0])  # arrived at step 0
    r = np.asarray(ep["reward"])[:, 0, 0]
    np.testing.assert_allclose(r, [0, -0.01, -0.02, -0.03, -0.04, -0.05, -0.06, 0, -0.01, -0.02, -0.03, -0.04],
                               atol=1e-7)  # fmt: skip

    no = jnp.zeros((12, 1), bool)
    ret, _ = returns_lib.mc_returns(ep["reward"], no, ep["truncated"], ep["alive"], agent_end=ep["agent_end"],
                                    cut="episodes")  # fmt: skip
    # The first car's chain stops at its completion (step 7); the second car's penalties stay out.
    want = np.array([r[t:8].sum() if t <= 7 else r[t:].sum() for t in range(12)])
    np.testing.assert_allclose(np.asarray(ret)[:, 0, 0], want, atol=1e-6)

    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=4)
    params = policy.init(jax.random.key(0), 1)
    traj = R.Trajectory(
        obs=ep["obs"], alive=ep["alive"], action=jnp.zeros((12, 1, 1, 1), jnp.int32),
        comm_action=jnp.ones((12, 1, 1), jnp.int32), reward=ep["reward"], terminated=no, truncated=ep["truncated"],
        value=jnp.zeros((12, 1, 1)), log_prob=jnp.zeros((12, 1, 1)),
        policy_key=jax.random.split(jax.random.key(1), 12)[:, None], ep_step=jnp.arange(12)[:, None],
        density=jnp.zeros((12, 1, 1)), metrics={}, link_mask=None, trunc_value=None,
        init_carry=R.batched_initial_carry(policy, 1, 1), last_value=jnp.zeros((1, 1)),
        next_alive=ep["next_alive"], agent_end=ep["agent_end"],
    )  # fmt: skip
    value = np.asarray(R.replay(policy, env.action_spec, params, traj, detach_gap=10).value)[:, 0, 0]

    def value_loss(loss_alive):
        _, m = reinforce_loss(params, policy, env.action_spec, traj, cut="episodes", loss_alive=loss_alive)
        return float(m["value_loss"])

    # The reference weights step t with the alive mask after it: all 12 steps (step 0 included).
    assert value_loss("after") == pytest.approx(((value - want) ** 2).sum() / 12, rel=1e-5)
    before = np.asarray(ep["alive"])[:, 0, 0]
    assert value_loss("before") == pytest.approx((before * (value - want) ** 2).sum() / 12, rel=1e-5)
