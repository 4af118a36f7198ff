"""Kickstarting from a scripted teacher (`TrainConfig.teacher_coef`): the rollout records the
teacher's actions at the states the policy visits, the PPO loss adds their cross-entropy, and the
weight decays as configured. On the toy majority game a teacher that always answers 0 pulls the
policy away from the reward-optimal answer: proof that the term acts, not just that it runs."""

import math

import jax
import jax.numpy as jnp
import pytest

from magic_mj.learn import rollout as R
from magic_mj.learn.train import TrainConfig, make_train
from magic_mj.tasks.toy import ToyComm
from tests.learn.toy_policy import ToyPolicy


class ZeroTeacherToy(ToyComm):
    """The majority game with a scripted heuristic that always answers 0."""

    def scripted_action(self, state):
        return jnp.zeros(self.n_agents, jnp.int32)


def _run(coef, updates, teacher_steps=0):
    env = ZeroTeacherToy(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    cfg = TrainConfig.for_learner(
        "ppo",
        num_envs=8,
        rollout_len=6,
        lr=1e-2,
        teacher_coef=coef,
        teacher_steps=teacher_steps,
        entropy_coef=0.0,
    )
    fns = make_train(cfg, env, policy)
    state = jax.jit(fns.init)(jax.random.key(0))
    update = jax.jit(fns.update)
    history = []
    for _ in range(updates):
        state, m = update(state)
        history.append({k: float(v) for k, v in m.items() if k.startswith("teacher") or k == "success"})
    return history


def test_rollout_records_the_teachers_action_at_each_visited_state():
    env = ZeroTeacherToy(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8, gated=False)
    params = policy.init(jax.random.key(0), env.n_agents)
    rs = R.init_rollout_state(env, policy, jax.random.key(1), 4)
    _, traj = R.rollout(env, policy, params, rs, jax.random.key(2), 5, teacher=jax.vmap(env.scripted_action))
    assert traj.teacher_action.shape == traj.action.shape == (5, 4, 3)
    assert int(jnp.abs(traj.teacher_action).sum()) == 0 and int(traj.action.sum()) > 0
    out = R.replay(policy, env.action_spec, params, traj, detach_gap=10)
    assert out.teacher_log_prob.shape == (5, 4, 3) and bool(jnp.all(out.teacher_log_prob < 0))
    # Where the policy itself played 0 (no gate: log_prob is the action's alone) the two agree.
    took_zero = traj.action == 0
    assert bool(took_zero.any())
    assert jnp.allclose(jnp.where(took_zero, out.teacher_log_prob - out.log_prob, 0.0), 0.0, atol=1e-6)
    _, plain = R.rollout(env, policy, params, rs, jax.random.key(2), 5)
    assert (
        plain.teacher_action is None
        and R.replay(policy, env.action_spec, params, plain, detach_gap=10).teacher_log_prob is None
    )


def test_teacher_term_pulls_the_policy_to_the_teacher_and_its_weight_decays_linearly():
    steps_per_update = 8 * 6
    hist = _run(coef=5.0, updates=40, teacher_steps=200 * steps_per_update)
    assert [h["teacher_coef"] for h in hist[:3]] == pytest.approx([5.0, 4.975, 4.95])
    assert hist[-1]["teacher_coef"] == pytest.approx(5.0 * (1 - 39 / 200))
    first, last = hist[0]["teacher_loss"], hist[-1]["teacher_loss"]
    # The first update's loss is a mean over its 16 minibatch steps, from log 2 (a fresh policy).
    assert 0.3 < first < math.log(2.0) + 0.1
    # -mean log pi(0) < 0.1: the policy answers 0 in over 90% of agent-steps, against the reward
    # (the majority bit is 0 about half the time).
    assert last < 0.1, hist[-1]


def test_no_teacher_no_teacher_metrics():
    env = ZeroTeacherToy(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    fns = make_train(TrainConfig.for_learner("ppo", num_envs=8, rollout_len=6), env, policy)
    _, metrics = jax.eval_shape(fns.update, jax.eval_shape(fns.init, jax.random.key(0)))
    assert "teacher_loss" not in metrics and "action_loss" in metrics


def test_teacher_needs_ppo_and_a_scripted_heuristic():
    with pytest.raises(ValueError, match="learner='ppo' only"):
        TrainConfig(learner="reinforce", teacher_coef=1.0)
    with pytest.raises(ValueError, match=">= 0"):
        TrainConfig.for_learner("ppo", teacher_coef=-1.0)
    env = ToyComm(n_agents=3, max_steps=3)
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    with pytest.raises(ValueError, match="no scripted heuristic|has none"):
        make_train(TrainConfig.for_learner("ppo", num_envs=4, teacher_coef=1.0), env, policy)


@pytest.mark.parametrize("method", ["magic", "nocomm"])
def test_soccer_teacher_recipes_load_with_the_teacher_on(method):
    from magic_mj import runs

    recipe = runs.load_recipe(f"train/soccer-3v2-{method}-ppo-teacher.toml")
    cfg = recipe.train
    assert (cfg.learner, cfg.teacher_coef, cfg.teacher_steps) == ("ppo", 1.0, 1_000_000)
    env = runs.build_env(recipe)
    assert env.has_scripted_action and env.action_spec.kind == "discrete"


@pytest.mark.parametrize("method", ["magic", "nocomm"])
def test_soccer_2m_recipe_is_1m_kickstart_then_1m_under_the_certificate(method):
    """The 2M-env-step recipe of issue 20: train/soccer-3v2-*-ppo-kickstart-1m.toml is the teacher
    recipe at 64 envs, lr 1e-3, a constant teacher, stopped at 1M env steps; its fine-tuning phase is
    the *-cbf-refund recipe, the same task and policy but for the certificate and progress_refund."""
    import dataclasses

    from magic_mj import runs

    kick = runs.load_recipe(f"train/soccer-3v2-{method}-ppo-kickstart-1m.toml")
    teacher = runs.load_recipe(f"train/soccer-3v2-{method}-ppo-teacher.toml")
    overrides = dict(num_envs=64, total_steps=1_000_000, lr=1e-3, teacher_steps=0)
    assert kick == dataclasses.replace(teacher, train=dataclasses.replace(teacher.train, **overrides))
    ft = runs.load_recipe(f"train/soccer-3v2-{method}-ppo-cbf-refund.toml")
    ft_task, kick_task = dict(ft.task_overrides), dict(kick.task_overrides)
    assert ft_task.pop("safety_filter") == "cbf" and "safety_filter" not in kick_task
    ft_shaping, kick_shaping = ft_task.pop("shaping"), kick_task.pop("shaping")
    assert ft_task == kick_task
    assert [tuple(t) for t in ft_shaping if t[0] != "progress_refund"] == [tuple(t) for t in kick_shaping]
    same = ("task", "method", "policy_preset")
    assert [getattr(ft, k) for k in same] == [getattr(kick, k) for k in same]
    assert (ft.train.num_envs, ft.train.lr, ft.train.teacher_coef) == (64, 1e-3, 0.0)
