"""The numpy task of an exported experiment (world.py) is magic_mj's task: the same observations,
scripted robots and rules on the same world state, and a virtual ball that behaves as the MuJoCo one.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import magic_mj
from magic_mj.robotarium import export, world
from magic_mj.tasks import robot_task
from magic_mj.tasks.pursuit import PursuitRule


def _physics_state(env, poses, vels, ball=None, ball_v=None):
    ps = env.physics.make_state(
        jnp.asarray(poses, jnp.float32), None if ball is None else jnp.asarray(ball, jnp.float32)
    )
    qvel = np.zeros(env.physics.mj_model.nv, np.float32)
    for i, adr in enumerate(env.scene.robot_qvel_adr):
        qvel[adr : adr + 3] = vels[i]
    if ball_v is not None:
        qvel[env.scene.ball_qvel_adr : env.scene.ball_qvel_adr + 2] = ball_v
    return ps.replace(qvel=jnp.asarray(qvel))


def _task_state(env, rule, last_wheels):
    return robot_task.RobotTaskState(rule=rule, last_wheels=jnp.asarray(last_wheels, jnp.float32), dr={},
                                     pending=jnp.zeros((1, env.n_agents, 2)))  # fmt: skip


@pytest.fixture(scope="module")
def soccer():
    env = magic_mj.make("soccer-3v2", kind="discrete")
    return env, world.make(export.task_config(env))


def _soccer_rule(env, poses, ball, hist, **fields):
    rule = env.initial_rule(jnp.asarray(poses, jnp.float32), jnp.asarray(ball, jnp.float32), None)
    return rule.replace(ball_hist=jnp.asarray(hist, jnp.float32), **fields)


def _soccer_state(env, rng):
    n = env.n_robots
    poses = np.stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-0.8, 0.8, n), rng.uniform(-np.pi, np.pi, n)], 1)
    vels = rng.uniform(-0.2, 0.2, (n, 3))
    ball, ball_v = np.array([1.3, 0.05]), rng.uniform(-0.3, 0.3, 2)
    poses[3, :2] = [1.38, 0.1]  # the keeper near a ball in the box: it comes out
    hist = np.stack([ball + 0.01 * k for k in range(env.cfg.defender_delay + 1)])
    return poses, vels, ball, ball_v, hist


def test_soccer_observations_and_defenders_match_the_task(soccer):
    env, w = soccer
    rng = np.random.default_rng(0)
    poses, vels, ball, ball_v, hist = _soccer_state(env, rng)
    last = rng.uniform(-12.5, 12.5, (env.n_agents, 2)) * (np.arange(env.n_agents) < 3)[:, None]
    rule = _soccer_rule(env, poses, ball, hist)
    ps = _physics_state(env, poses, vels, ball, ball_v)
    task = _task_state(env, rule, last)
    alive = env.agent_alive(rule)
    want = env.observe(ps, task, alive, jnp.int32(17))
    w.reset(np.random.default_rng(0))
    w.ball, w.ball_v, w.hist = ball.copy(), ball_v.copy(), hist.copy()
    got = w.observe(poses, vels, last, 17)
    np.testing.assert_allclose(got, np.asarray(want), atol=1e-5)
    want_wheels = env.scripted_wheels(ps, rule, jax.random.key(0))
    np.testing.assert_allclose(w.scripted_wheels(poses), np.asarray(want_wheels), atol=1e-4)
    assert np.abs(w.scripted_wheels(poses)[3]).max() > 1.0  # the keeper moves: the test compares motion


@pytest.mark.parametrize("case", ["goal", "own_goal", "lost", "stuck"])
def test_soccer_rules_match_the_task(soccer, case):
    env, w = soccer
    poses = np.array([[0.0, 0.0, 0.0], [-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0], [1.4, 0.0, 0.0], [0.8, 0.3, 0.0]])
    ball = {"goal": [1.53, 0.1], "own_goal": [-1.53, 0.0], "lost": [0.8, 0.3 + 0.08], "stuck": [0.3, 0.6]}[
        case
    ]
    touch = {"lost": env.cfg.possession_time - 1}.get(case, 0)
    still = {"stuck": env.cfg.stuck_time - 1}.get(case, 0)
    hist = np.broadcast_to(np.asarray(ball), (env.cfg.defender_delay + 1, 2))
    rule = _soccer_rule(env, poses, ball, hist, defender_touch=jnp.int32(touch), still=jnp.int32(still))
    ps = _physics_state(env, poses, np.zeros((5, 3)), ball, np.zeros(2))
    new, term, succ = env.control_rules(ps, rule, jax.random.key(0))
    w.reset(np.random.default_rng(0))
    w.ball, w.ball_v, w.hist = np.asarray(ball, float), np.zeros(2), hist.copy()
    w.defender_touch, w.still = touch, still
    done, success = w._rules(poses)
    assert (done, success, w.outcome) == (bool(term), bool(succ), int(new.outcome))
    assert done and w.outcome == {"goal": 1, "own_goal": 4, "lost": 2, "stuck": 3}[case]


def test_pursuit_observations_match_the_task():
    env = magic_mj.make("pursuit-5", kind="discrete")
    w = world.make(export.task_config(env))
    rng = np.random.default_rng(1)
    n = env.n_robots
    poses = np.stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-np.pi, np.pi, n)], 1)
    vels = rng.uniform(-0.2, 0.2, (n, 3))
    arrived = np.array([True, False, False, True, False])
    prey = np.array([0.1, -0.05])
    rule = PursuitRule(
        prey=jnp.asarray(prey, jnp.float32), arrived=jnp.asarray(arrived), captured=jnp.bool_(False)
    )
    last = rng.uniform(-12.5, 12.5, (env.n_agents, 2))
    want = env.observe(
        _physics_state(env, poses, vels), _task_state(env, rule, last), env.agent_alive(rule), jnp.int32(40)
    )
    w.reset(np.random.default_rng(0))
    w.prey, w.arrived = prey, arrived.copy()
    np.testing.assert_allclose(w.observe(poses, vels, last, 40), np.asarray(want), atol=1e-5)
    assert np.all(w.learner_wheels(np.ones((5, 2)))[arrived] == 0)  # arrived predators stop


def test_spawns_follow_the_task_distributions(soccer):
    env, w = soccer
    c = env.cfg
    starts = np.stack([w.reset(np.random.default_rng(s)) for s in range(300)])
    att, keeper, field = starts[:, :3], starts[:, 3], starts[:, 4]
    assert np.all((att[..., 0] >= c.attacker_x[0]) & (att[..., 0] <= c.attacker_x[1]))
    assert np.all(
        (att[..., 1] >= c.attacker_y[0]) & (att[..., 1] <= c.attacker_y[1]) & (np.abs(att[..., 2]) <= 0.4)
    )
    lanes = np.sort(att[..., 1], axis=1)
    assert np.all(np.diff(lanes, axis=1) > 0.2 * (c.attacker_y[1] - c.attacker_y[0]) / 3)  # distinct lanes
    np.testing.assert_allclose(
        keeper[:, [0, 2]], np.broadcast_to([c.field_half_length - 0.1, np.pi / 2], (300, 2))
    )
    assert np.all(
        (field[:, 0] >= c.defender_x[0]) & (field[:, 0] <= c.defender_x[1]) & (field[:, 2] == np.pi)
    )
    jax_starts = np.stack(
        [np.asarray(env.robot_poses(env.reset(k))) for k in jax.random.split(jax.random.key(0), 60)]
    )
    np.testing.assert_allclose(att[..., :2].mean((0, 1)), jax_starts[:, :3, :2].mean((0, 1)), atol=0.06)
    assert 0.08 < np.linalg.norm(w.ball - starts[-1, 0, :2]) < 0.09  # the ball just in front of attacker 0
    gaps = np.linalg.norm(starts[:, :, None, :2] - starts[:, None, :, :2], axis=-1) + 9 * np.eye(5)
    assert gaps.min() > 0.11  # no start is a collision (robotarium-check relies on it)


def _min_gaps(starts):
    gaps = np.linalg.norm(starts[:, :, None, :2] - starts[:, None, :, :2], axis=-1) + 9 * np.eye(
        starts.shape[1]
    )
    return gaps.min(axis=(1, 2))


def test_start_spacing_keeps_robots_apart_in_both_spawns(soccer):
    """SoccerConfig.start_spacing (the export's 0.4 m): every start keeps it, in MJX and in the
    exported world; a start that already kept it is the same draw as without the rule."""
    env, _ = soccer
    spaced = magic_mj.make("soccer-3v2", kind="discrete", start_spacing=0.4)
    keys = jax.random.split(jax.random.key(1), 64)
    plain = np.asarray(jax.vmap(lambda k: env.robot_poses(env.reset(k)))(keys))
    ruled = np.asarray(jax.vmap(lambda k: spaced.robot_poses(spaced.reset(k)))(keys))
    assert _min_gaps(ruled).min() >= 0.4 - 1e-6
    kept = _min_gaps(plain) >= 0.4
    assert 0 < kept.sum() < len(keys)  # the rule redrew some starts and left the others
    np.testing.assert_array_equal(ruled[kept], plain[kept])
    w = world.make(export.task_config(spaced))
    starts = np.stack([w.reset(np.random.default_rng(s)) for s in range(100)])
    assert _min_gaps(starts).min() >= 0.4
    with pytest.raises(ValueError, match="start_spacing"):
        magic_mj.make("soccer-3v2", start_spacing=0.6)


def test_pursuit_starts_are_apart_and_inside():
    env = magic_mj.make("pursuit-5", kind="discrete")
    w = world.make(export.task_config(env))
    starts = np.stack([w.reset(np.random.default_rng(s)) for s in range(300)])
    gaps = np.linalg.norm(starts[:, :, None, :2] - starts[:, None, :, :2], axis=-1) + 9 * np.eye(5)
    assert gaps.min() > 0.3 and np.all(np.abs(starts[..., 0]) < 1.6) and np.all(np.abs(starts[..., 1]) < 1.0)
    assert np.linalg.norm(starts[:, :, :2] - w.prey, axis=-1).min() > 0  # the prey has a cell of its own


def test_virtual_ball_is_pushed_then_rolls_out_like_the_mujoco_ball(soccer):
    _, w = soccer
    w.reset(np.random.default_rng(0))
    w.ball, w.ball_v = np.array([0.15, 0.0]), np.zeros(2)
    poses = np.array([[0.0, 0.0, 0.0], [-1.0, 0.5, 0.0], [-1.0, -0.5, 0.0], [1.4, 0.0, 0.0], [1.0, 0.6, 0.0]])
    uni = np.zeros((5, 2))
    uni[0, 0] = 0.2
    for _ in range(30):  # 1 s at 0.2 m/s: the robot meets the ball at 0.37 s, then pushes it
        nxt = poses.copy()
        nxt[0, 0] += 0.033 * 0.2
        w.advance(poses, nxt, uni)
        poses = nxt
    gap = w.ball[0] - poses[0, 0]
    assert abs(gap - (w.radius + w.b["radius"])) < 2e-3  # in contact, ahead of the hull
    assert abs(w.ball_v[0] - 0.2) < 0.01
    speed0 = w.ball_v[0]
    uni[:] = 0
    for _ in range(57):  # 1.88 s rolling free: C MuJoCo goes from 0.1916 to 0.0240 m/s (tau 0.9 s)
        w.advance(poses, poses, uni)
    assert w.ball_v[0] / speed0 == pytest.approx(np.exp(-57 * 0.033 / 0.9), rel=0.02)


def test_virtual_ball_bounces_off_the_side_wall(soccer):
    _, w = soccer
    w.reset(np.random.default_rng(0))
    poses = np.array([[0.0, 0.0, 0.0], [-1.0, 0.5, 0.0], [-1.0, -0.5, 0.0], [1.4, 0.0, 0.0], [1.0, 0.6, 0.0]])
    w.ball, w.ball_v = np.array([0.0, 0.85]), np.array([0.3, 0.6])
    ys = []
    for _ in range(20):
        w.advance(poses, poses, np.zeros((5, 2)))
        ys.append(w.ball[1])
    top = max(y for x0, y0, x1, y1, r in w.walls if abs(y0 - y1) < 1e-9 and y0 > 0 for y in [y0 - r])
    assert max(ys) <= top - w.b["radius"] + 1e-9  # never inside the wall
    assert -0.1 < w.ball_v[1] < 0 and w.ball_v[0] > 0.1  # bounced back softly, rolling on along x


def test_ball_and_goals_are_drawn_on_the_figure_and_follow_the_ball(soccer):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, w = soccer
    w.reset(np.random.default_rng(0))
    fig, ax = plt.subplots()
    w.draw(ax)
    ball = w.patches["ball"]
    assert ball.center == pytest.approx(tuple(w.ball)) and len(ax.patches) >= 3  # ball + two goals
    w.ball = w.ball + 0.3
    w.update_drawing()
    assert ball.center == pytest.approx(tuple(w.ball))
    plt.close(fig)
