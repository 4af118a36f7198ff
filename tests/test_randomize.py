"""Domain randomization, noise, latency and message dropout."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import magic_mj
from magic_mj import acting as actors
from magic_mj import randomize, spaces
from magic_mj.policies import make_policy

KEY = jax.random.key(3)
POSES = [[-0.5, 0.0, 0.0], [0.5, 0.3, np.pi]]


@functools.cache
def pursuit(**settings):
    """pursuit-2 with `settings`, one env object per settings, so that the tests sharing one (the
    nominal env) share its compiled step."""
    return magic_mj.make("pursuit-2", decision_every=1, **settings)


@functools.cache
def batched_step(env):
    return jax.jit(jax.vmap(env.step))


def run(env, actions_seq, batch=3):
    states = jax.vmap(env.reset)(jax.random.split(KEY, batch))
    step = batched_step(env)
    out = []
    for a in actions_seq:
        states = step(states, jnp.broadcast_to(a, (batch, *a.shape)))
        out.append(states)
    return out


def test_zero_levels_equal_the_nominal_env_step_for_step():
    nominal = pursuit()
    randomized = pursuit(enabled=True)  # DR code path, zero levels
    seq = [jnp.array([[12.0, 6.0], [-3.0, 9.0]])] * 8
    for a, b in zip(run(nominal, seq), run(randomized, seq), strict=True):
        np.testing.assert_array_equal(np.asarray(a.physics.qpos), np.asarray(b.physics.qpos))
        np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs))


def test_randomized_fields_vary_across_envs_within_range_and_stay_fixed():
    env = pursuit(dr_mass=0.3, dr_friction=0.2, dr_wheel_radius=0.05)
    states = run(env, [jnp.zeros((2, 2))] * 3, batch=64)
    first, last = states[0].task.dr, states[-1].task.dr
    mass = np.asarray(first["mass"])
    assert mass.min() >= 0.7 and mass.max() <= 1.3 and mass.std() > 0.05
    assert np.asarray(first["friction"]).min() >= 0.8 and np.asarray(first["friction"]).max() <= 1.2
    for k in first:
        np.testing.assert_array_equal(np.asarray(first[k]), np.asarray(last[k]))
    # The draws change the dynamics: a heavier robot with weaker traction accelerates slower.
    model = env.physics.randomized_model(jax.tree.map(lambda x: x[0], first))
    m0 = float(env.physics.model.body_mass[env.scene.robot_body[0]])
    assert float(model.body_mass[env.scene.robot_body[0]]) == pytest.approx(m0 * mass[0, 0], rel=1e-5)


def test_latency_shifts_the_applied_commands_by_exactly_k_control_steps():
    k = 2
    env = pursuit(latency=k)
    rng = np.random.default_rng(0)
    seq = [jnp.asarray(rng.uniform(-10, 10, (2, 2)), jnp.float32) for _ in range(6)]
    states = run(env, seq, batch=1)
    applied = [np.asarray(s.task.last_wheels[0]) for s in states]
    for t in range(6):
        expected = np.zeros((2, 2)) if t < k else np.asarray(seq[t - k])
        np.testing.assert_allclose(applied[t], expected, atol=1e-6)


def test_actuation_and_observation_noise_perturb():
    base = pursuit()
    noisy = pursuit(actuation_noise=0.1, obs_noise=0.05)
    seq = [jnp.full((2, 2), 6.0)] * 4
    a, b = run(base, seq)[-1], run(noisy, seq)[-1]
    assert np.abs(np.asarray(a.physics.qpos) - np.asarray(b.physics.qpos)).max() > 1e-4
    diff = np.asarray(a.obs) - np.asarray(b.obs)
    assert 0.01 < diff.std() < 0.2


def test_message_dropout_one_equals_no_comm():
    env = magic_mj.make("toy-comm")
    spec = env.action_spec
    assert spec == spaces.discrete(spec.n_actions)
    policy = make_policy(
        "magic", obs_size=env.obs_size, action_spec=spec, hid_size=16, gat_hid_size=8, gat_encoder_out_size=8
    )
    blocked = make_policy("magic", obs_size=env.obs_size, action_spec=spec, hid_size=16, gat_hid_size=8,
                          gat_encoder_out_size=8, comm_blocked=True)  # fmt: skip
    params = policy.init(KEY, env.n_agents)
    states = jax.vmap(env.reset)(jax.random.split(KEY, 4))
    drop = randomize.link_mask_fn(randomize.DomainRandomization(message_dropout=1.0))
    a1 = actors.policy_actor(policy, params, env, deterministic=True, link_mask_fn=drop)
    a2 = actors.policy_actor(blocked, params, env, deterministic=True)
    act1, _, info1 = a1.act(a1.init(4), states, KEY)
    act2, _, info2 = a2.act(a2.init(4), states, KEY)
    np.testing.assert_array_equal(np.asarray(act1), np.asarray(act2))
    assert float(jnp.sum(info1["graphs"])) == 0.0
    # ...while keeping every link changes the graphs.
    keep = randomize.link_mask_fn(randomize.DomainRandomization(message_dropout=1e-9))
    a3 = actors.policy_actor(policy, params, env, deterministic=True, link_mask_fn=keep)
    assert float(jnp.sum(a3.act(a3.init(4), states, KEY)[2]["graphs"])) > 0


def test_bad_parameters():
    with pytest.raises(ValueError, match="unknown perturbation parameter"):
        randomize.resolve("gravity")
    with pytest.raises(ValueError, match="outside the physical range"):
        randomize.with_level(randomize.DomainRandomization(), "mass", 1.2)
    with pytest.raises(ValueError, match="outside the physical range"):
        magic_mj.make("pursuit-2", dr_mass=-0.1)
    with pytest.raises(ValueError, match="latency"):
        randomize.with_level(randomize.DomainRandomization(), "latency", -1)
