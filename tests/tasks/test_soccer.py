"""Soccer rules, observations and feasibility counters, on hand-placed worlds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import magic_mj
from magic_mj import feasibility, robot
from magic_mj.tasks import soccer

KEY = jax.random.key(0)
R = robot.ROBOT_DIAMETER / 2


@pytest.fixture(scope="module")
def env():
    return magic_mj.make("soccer-3v2")


@pytest.fixture(scope="module")
def short_env():
    return magic_mj.make("soccer-3v2", max_steps=3)


def world(ball=(0.0, 0.0)):
    """Attackers on the left half, keeper on its line, defender mid-field."""
    poses = [[-1.0, 0.5, 0.0], [-1.0, 0.0, 0.0], [-1.0, -0.5, 0.0], [1.4, 0.0, np.pi / 2], [0.6, 0.6, np.pi]]
    return poses, ball


def zeros(env):
    return jnp.zeros((env.n_agents, 2))


def test_goal_is_success_with_reward_for_every_attacker(env):
    poses, _ = world()
    past_line = env.cfg.field_half_length + env.cfg.params.ball_radius + 0.02
    s = env.place(KEY, poses, ball=(past_line, 0.2))
    s = env.step(s, zeros(env))
    assert bool(s.terminated) and not bool(s.truncated)
    np.testing.assert_array_equal(np.asarray(s.reward), [1.0, 1.0, 1.0, 0.0])  # padding row gets 0
    assert float(s.metrics["success"]) == 1.0
    # Beside the goal mouth the same depth is no goal (it is the wall's far side, unreachable,
    # but the rule must not count it).
    s = env.place(KEY, poses, ball=(0.0, 0.0))
    s = env.step(s, zeros(env))
    assert not bool(s.terminated) and float(s.reward.sum()) == 0.0


def test_time_limit_truncates(short_env):
    poses, ball = world()
    s = short_env.place(KEY, poses, ball=(-0.2, 0.0))
    for _ in range(3):
        assert not bool(s.truncated)
        s = short_env.step(s, zeros(short_env))
    assert bool(s.truncated) and not bool(s.terminated)
    assert float(s.metrics["timeout"]) == 1.0 and float(s.metrics["success"]) == 0.0


def test_defender_winning_the_ball_ends_in_failure(env):
    # The ball against the top wall with the field defender right under it; attackers far away.
    y_ball = robot.ARENA_BOUNDS[3] - env.cfg.params.ball_radius - 0.001
    poses = [
        [-1.2, 0.5, 0.0],
        [-1.2, 0.0, 0.0],
        [-1.2, -0.5, 0.0],
        [1.4, 0.0, np.pi / 2],
        [0.5, y_ball - 0.08, np.pi / 2],
    ]
    s = env.place(KEY, poses, ball=(0.5, y_ball))
    for _ in range(20):
        s = env.step(s, zeros(env))
        if bool(s.terminated):
            break
    assert bool(s.terminated)
    assert float(s.metrics["possession_lost"]) == 1.0 and float(s.metrics["success"]) == 0.0
    np.testing.assert_array_equal(np.asarray(s.reward), 0.0)


def test_contested_ball_is_not_lost(env):
    # Attacker 0 and the defender both press on the ball: no possession change.
    poses = [[0.0, 0.0, 0.0], [-1.2, 0.5, 0.0], [-1.2, -0.5, 0.0], [1.4, 0.0, np.pi / 2], [0.16, 0.0, np.pi]]
    s = env.place(KEY, poses, ball=(0.08, 0.0))
    for _ in range(8):
        s = env.step(s, jnp.zeros((4, 2)).at[0].set(robot.MAX_WHEEL_SPEED))
    assert float(s.metrics["possession_lost"]) == 0.0


def slot_flags(obs, start, n_slots, size=7):
    return np.asarray(obs[:, start : start + n_slots * size].reshape(obs.shape[0], n_slots, size)[..., -1])


def test_masks_and_padding_2v2_and_4v3():
    env22 = magic_mj.make("soccer-2v2")
    env43 = magic_mj.make("soccer-4v3")
    assert env22.n_agents == env43.n_agents == 4 and env22.obs_size == env43.obs_size
    s22 = env22.reset(KEY)
    s43 = env43.reset(KEY)
    np.testing.assert_array_equal(np.asarray(s22.alive), [True, True, False, False])
    assert np.all(np.asarray(s43.alive))
    obs22, obs43 = np.asarray(s22.obs), np.asarray(s43.obs)
    assert np.all(obs22[2:] == 0) and np.all(np.abs(obs22[:2]).sum(1) > 0)
    mates, opps = 9 + 6, 9 + 6 + 7 * 3
    np.testing.assert_array_equal(slot_flags(obs22[:2], mates, 3), [[1, 0, 0]] * 2)
    np.testing.assert_array_equal(slot_flags(obs22[:2], opps, 3), [[1, 1, 0]] * 2)
    np.testing.assert_array_equal(slot_flags(obs43, mates, 3), np.ones((4, 3)))
    np.testing.assert_array_equal(slot_flags(obs43, opps, 3), np.ones((4, 3)))


def test_observation_is_the_same_function_for_every_learner(env):
    poses, _ = world()
    poses = np.array(poses)
    poses[:3] = [[-0.7, 0.3, 0.4], [-0.2, -0.4, -1.0], [0.1, 0.6, 2.0]]
    perm = np.array([2, 0, 1])  # attacker i of the permuted world is attacker perm[i] here
    permuted = poses.copy()
    permuted[:3] = poses[perm]
    a = np.asarray(env.place(KEY, poses, ball=(0.3, 0.1)).obs)
    b = np.asarray(env.place(KEY, permuted, ball=(0.3, 0.1)).obs)
    np.testing.assert_allclose(b[:3], a[perm], atol=1e-5)
    # ...and it is not trivially constant across learners.
    assert np.abs(a[0] - a[1]).max() > 0.1


def test_feasibility_checks_on_hand_placed_cases():
    # Offset centres 0.13 m apart: collision; 0.2 m apart: safe.
    close = jnp.array([[0.0, 0.0, 0.0], [0.13, 0.0, 0.0]])
    far = jnp.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    w = jnp.zeros((2, 2))
    assert np.all(np.asarray(feasibility.check(close, w)["collision"]))
    assert not np.any(np.asarray(feasibility.check(far, w)["collision"]))
    # The offset matters: facing each other the offset centres are 0.05 m closer.
    facing = jnp.array([[0.0, 0.0, 0.0], [0.17, 0.0, np.pi]])
    assert np.all(np.asarray(feasibility.check(facing, w)["collision"]))
    edge = jnp.array([[1.61, 0.0, 0.0], [1.59, 0.5, 0.0]])
    np.testing.assert_array_equal(np.asarray(feasibility.check(edge, w)["boundary"]), [True, False])
    cmd = jnp.array([[13.0, 0.0], [12.5, -12.5]])
    np.testing.assert_array_equal(np.asarray(feasibility.check(far, cmd)["wheel_limit"]), [True, False])


def test_env_counts_wheel_limit_and_collisions(env):
    poses, ball = world()
    s = env.place(KEY, poses, ball=(-0.2, -0.8))
    cmd = jnp.zeros((4, 2)).at[0].set(13.0)  # above the limit, before clipping
    s = env.step(s, cmd)
    assert float(s.metrics["feas/wheel_limit_steps"]) == env.decision_every
    assert float(s.metrics["feas/collision_steps"]) == 0.0
    # Two attackers placed touching: every control step of the decision is a collision step.
    poses = np.array(poses)
    poses[1] = [-1.0, 0.5 - 0.12, 0.0]
    s = env.place(KEY, poses, ball=(-0.2, -0.8))
    s = env.step(s, zeros(env))
    assert float(s.metrics["feas/collision_steps"]) == env.decision_every


def test_bad_input():
    with pytest.raises(ValueError, match="unknown task"):
        magic_mj.make("soccer-3on2")
    with pytest.raises(ValueError, match="team sizes out of range"):
        magic_mj.make("soccer-9v2")
    with pytest.raises(ValueError, match="unknown override"):
        magic_mj.make("soccer-3v2", defender_sped=0.3)
    env = magic_mj.make("soccer-2v2")
    s = env.reset(KEY)
    with pytest.raises(ValueError, match="shape"):
        env.step(s, jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match="NaN"):
        env.step(s, jnp.full((4, 2), jnp.nan))


def test_scripted_attackers_and_shaping_terms_are_named():
    cfg = soccer.SoccerConfig(shaping=(("ball_progress", 1.0),))
    env = soccer.Soccer(cfg)
    assert "reward/ball_progress" in env.metric_names
    with pytest.raises(ValueError, match="unknown shaping term"):
        soccer.Soccer(soccer.SoccerConfig(shaping=(("goals", 1.0),)))


def test_collision_penalty_is_the_share_of_colliding_control_steps():
    env = magic_mj.make("soccer-3v2", shaping=(("collision_penalty", 0.5), ("boundary_penalty", 1.0)))
    poses, ball = world(ball=(-0.2, -0.8))
    step = jax.jit(env.step)
    s = step(env.place(KEY, poses, ball=ball), zeros(env))
    np.testing.assert_allclose(np.asarray(s.reward[: env.n_attackers]), 0.0, atol=1e-6)
    # Two attackers placed touching (offset centres 0.12 m apart) collide in every control step.
    poses = np.array(poses)
    poses[1] = [-1.0, 0.5 - 0.12, 0.0]
    s = step(env.place(KEY, poses, ball=ball), zeros(env))
    np.testing.assert_allclose(np.asarray(s.reward[: env.n_attackers]), -0.5, atol=1e-6)
    assert float(s.metrics["reward/collision_penalty"]) == pytest.approx(-0.5)
    assert float(s.metrics["reward/boundary_penalty"]) == 0.0


def test_advance_moves_the_start_towards_the_goal_and_zero_keeps_it():
    base = soccer.Soccer(soccer.SoccerConfig())
    adv = soccer.Soccer(soccer.SoccerConfig(advance=0.5))
    keys = jax.random.split(KEY, 256)
    p0, b0, _ = jax.vmap(base.sample_world)(keys)
    p1, b1, _ = jax.vmap(adv.sample_world)(keys)
    shift = np.asarray(b1[:, 0] - b0[:, 0])
    assert shift.min() >= 0 and shift.max() <= 0.5 and shift.mean() == pytest.approx(0.25, abs=0.05)
    np.testing.assert_allclose(
        np.asarray(p1[:, :3, 0] - p0[:, :3, 0]), np.repeat(shift[:, None], 3, 1), atol=1e-5
    )
    # The field defender stays ahead of every attacker, short of the keeper's line.
    assert np.all(np.asarray(p1[:, 4, 0]) <= base.cfg.field_half_length - 0.3 + 1e-6)
    assert np.all(np.asarray(p1[:, 4, 0] - p1[:, :3, 0].max(axis=1)) >= 0.19)
    with pytest.raises(ValueError, match="advance"):
        soccer.SoccerConfig(advance=0.8).validate()


def test_scripted_striker_dribbles_into_an_empty_goal_from_off_the_line():
    """The striker drives through the ball from behind it at full speed: from 1.3 m out and 0.3 m
    off the goal line's centre, with the ball beside it (it must go round first), it scores within
    15 s (150 decisions; 1.3 m at the top speed of 0.2 m/s takes 6.5 s)."""
    env = magic_mj.make("soccer-1v0")
    poses = np.zeros((env.n_robots, 3))
    poses[0] = [0.2, 0.3, np.pi / 2]
    ball = (0.2 + R + 0.05, 0.3)  # to its right, not in front of it

    def run(s):
        def body(s, _):
            nxt = env.step(s, env.scripted_action(s))
            return jax.tree.map(lambda a, b: jnp.where(s.terminated, a, b), s, nxt), nxt.task.rule.outcome

        return jax.lax.scan(body, s, None, length=150)

    s, outcomes = jax.jit(run)(env.place(KEY, poses, ball=ball))
    assert bool(s.terminated) and soccer.OUTCOMES[int(s.task.rule.outcome)] == "goal"
    first_goal = int(np.argmax(np.asarray(outcomes) == 1))
    assert 40 < first_goal < 150  # not faster than the robot can drive


def test_progress_refund_repays_ball_progress_at_every_end_but_a_goal():
    shaping = (("ball_progress", 1.0), ("progress_refund", 1.0))
    env = magic_mj.make("soccer-3v2", max_steps=4, shaping=shaping)
    step = jax.jit(env.step)
    # Attacker 1 drives straight through the ball: it moves towards the goal, then time runs out.
    poses, _ = world()
    s = env.place(KEY, poses, ball=(-1.0 + R + env.cfg.params.ball_radius + 0.003, 0.0))
    drive = zeros(env).at[1].set(robot.MAX_WHEEL_SPEED)
    rewards = []
    for _ in range(4):
        assert not bool(s.truncated)
        s = step(s, drive)
        rewards.append(float(s.reward[1]))
    assert bool(s.truncated) and float(s.metrics["success"]) == 0.0
    progress = float(s.metrics["reward/ball_progress"])
    assert progress > 0.02  # the ball was pushed forward ...
    assert all(r > 0 for r in rewards[:3]) and rewards[3] < 0  # ... paid as it went, repaid at the end
    assert float(s.metrics["reward/progress_refund"]) == pytest.approx(-progress, abs=1e-5)
    assert sum(rewards) == pytest.approx(0.0, abs=1e-5)
    # A goal keeps what the ball's progress earned: no refund.
    past_line = env.cfg.field_half_length + env.cfg.params.ball_radius + 0.02
    s = step(env.place(KEY, poses, ball=(past_line, 0.2)), zeros(env))
    assert bool(s.terminated) and float(s.metrics["success"]) == 1.0
    assert float(s.metrics["reward/progress_refund"]) == 0.0
