"""Multi-task training across team sizes (MT-MAGIC / Meta-MAGIC / MT-TarMAC-IC3Net), its recipes,
bad input, and the command line: train on 4/5/6 agents, test zero-shot on 3 and 8, fine-tune."""

import dataclasses
import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from magic_mj import make, policies
from magic_mj.learn import multitask as mt
from magic_mj.learn.reinforce import reinforce_loss
from magic_mj.learn.rollout import init_rollout_state, rollout
from magic_mj.learn.train import TrainConfig
from magic_mj.tasks.toy import make_env
from tests.cli_util import cli, main_in_process
from tests.learn.toy_policy import ToyPolicy

ROOT = pathlib.Path(__file__).resolve().parents[2]
LABELS = ["n2", "n3", "n4"]


@pytest.fixture(scope="module")
def toy_set():
    envs = [make_env("toy-comm", n_agents=n, max_steps=3) for n in (2, 3, 4)]
    return envs, ToyPolicy(envs[0].obs_size, envs[0].action_spec, hidden=8)


# one_batch's batching is also checked by the union-batch test below (default suite).
@pytest.mark.parametrize("batching", ["in_turn", pytest.param("one_batch", marks=pytest.mark.slow)])
def test_every_task_is_visited_uniformly(toy_set, batching):
    envs, policy = toy_set
    fns = mt.make_multitask_train(TrainConfig(num_envs=4, rollout_len=6, lr=1e-2), envs, policy, LABELS,
                                  batching=batching)  # fmt: skip
    state = jax.jit(fns.init)(jax.random.key(0))
    round_fn = jax.jit(fns.round)
    for r in range(3):
        state, metrics = round_fn(state)
        for lb in LABELS:  # every round, every task's batch was collected (24 steps of 3-step episodes)
            assert float(metrics[f"{lb}/episodes"]) >= 4 * 6 / 3, (r, lb)
        learners = LABELS if batching == "in_turn" else ["all"]
        assert all(float(metrics[f"{lb}/grad_norm"]) > 0 for lb in learners)
    assert state.task_updates.tolist() == [3, 3, 3] and int(state.update) == 3
    assert fns.steps_per_round == 3 * 4 * 6


def _pad_agents(traj, width, key):
    """`traj` with its agent axis padded to `width` rows of random content that is not alive."""
    n = traj.obs.shape[2]
    keys = iter(jax.random.split(key, 16))

    def pad(x, axis, dead=False):
        if x is None:
            return None
        shape = list(x.shape)
        shape[axis] = width - n
        if x.dtype == jnp.bool_:
            extra = jnp.zeros(shape, bool) if dead else jax.random.bernoulli(next(keys), 0.5, shape)
        elif jnp.issubdtype(x.dtype, jnp.integer):
            extra = jax.random.randint(next(keys), shape, 0, 2).astype(x.dtype)
        else:
            extra = 10.0 * jax.random.normal(next(keys), shape, x.dtype)
        return jnp.concatenate([x, extra], axis)

    time_major = ("obs", "action", "comm_action", "reward", "value", "log_prob", "trunc_value", "agent_end")
    changes = {f: pad(getattr(traj, f), 2) for f in time_major if hasattr(traj, f)}
    changes.update(
        {f: pad(getattr(traj, f), 2, dead=True) for f in ("alive", "next_alive") if hasattr(traj, f)}
    )
    changes["init_carry"] = jax.tree.map(lambda x: pad(x, 1), traj.init_carry)
    changes["last_value"] = pad(traj.last_value, 1)
    return dataclasses.replace(traj, **changes)


PADDING_CASES = [  # (method, config, padding rows leave the real agents' outputs unchanged)
    # MAGIC in the default suite; the others (another ~12 s compile each) in the slow one.
    pytest.param("tarmac", policies.TarMACConfig(hid_size=8), True, marks=pytest.mark.slow),
    (
        "magic",
        policies.tj(
            hid_size=8, gat_hid_size=8, gat_num_heads=2, first_gat_normalize=True, second_gat_normalize=True
        ),
        True,
    ),  # fmt: skip
    # The reference's masking without renormalisation: each padding row adds exp(0) to a real
    # agent's attention denominator, so padding is not neutral (one_batch refuses to pad it).
    pytest.param(
        "magic", policies.tj(hid_size=8, gat_hid_size=8, gat_num_heads=2), False, marks=pytest.mark.slow
    ),
]


@pytest.mark.parametrize("method, config, exact", PADDING_CASES)
def test_masked_padding_agents_change_neither_the_loss_nor_the_gradients(method, config, exact):
    # Complete graphs (no sampled graph), so padded and unpadded batches are comparable step by step.
    env = make_env("toy-comm", n_agents=3, max_steps=3)
    policy = policies.make_policy(method, config, obs_size=env.obs_size, action_spec=env.action_spec)
    assert mt.padding_is_exact(policy) == exact
    params = policy.init(jax.random.key(0), 3)
    rs = init_rollout_state(env, policy, jax.random.key(1), num_envs=3)
    _, traj = jax.jit(lambda rs: rollout(env, policy, params, rs, jax.random.key(2), 7))(rs)
    grad = jax.jit(jax.value_and_grad(lambda p, t: reinforce_loss(p, policy, env.action_spec, t)[0]))
    loss, g = grad(params, traj)
    assert float(optax.tree.norm(g)) > 0
    for seed in (3, 4):  # two different paddings with random content
        loss_p, g_p = grad(params, _pad_agents(traj, 5, jax.random.key(seed)))
        if not exact:
            assert abs(float(loss_p) - float(loss)) > 1e-4
            continue
        np.testing.assert_allclose(float(loss_p), float(loss), rtol=1e-5)
        for a, b in zip(jax.tree.leaves(g_p), jax.tree.leaves(g), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


def test_one_batch_reinforce_is_the_update_of_the_union_batch(toy_set):
    envs, policy = toy_set
    env = envs[1]
    config = TrainConfig(lr=1e-2)
    params = policy.init(jax.random.key(0), 3)
    trajs = [rollout(env, policy, params, init_rollout_state(env, policy, jax.random.key(s), num_envs=2 + s),
                     jax.random.key(9 + s), 5)[1] for s in (0, 1)]  # fmt: skip
    sgd = optax.sgd(1.0)
    learn = mt.union_learner(config, env.action_spec, policy, sgd)
    new, _, metrics = jax.jit(learn)(params, sgd.init(params), trajs, jax.random.key(0))
    loss, g = jax.value_and_grad(
        lambda p: reinforce_loss(p, policy, env.action_spec, mt.concat_envs(trajs))[0]
    )(params)
    np.testing.assert_allclose(float(metrics["loss"]), float(loss), rtol=1e-5)
    for a, b, p in zip(jax.tree.leaves(new), jax.tree.leaves(g), jax.tree.leaves(params), strict=True):
        np.testing.assert_allclose(np.asarray(p - a), np.asarray(b), rtol=1e-4, atol=1e-6)  # sgd(1): p - grad


# --- bad input: one clear error each ------------------------------------------------------------


def test_an_empty_task_set_is_refused(toy_set):
    with pytest.raises(ValueError, match="task set is empty"):
        mt.MultiTaskRecipe(tasks=())
    with pytest.raises(ValueError, match="task set is empty"):
        mt.make_multitask_train(TrainConfig(), [], toy_set[1], [])


def test_a_set_mixing_observation_layouts_is_refused():
    envs = [make("grid-pp-medium", n_predators=4), make("grid-pp-easy")]
    with pytest.raises(ValueError, match="mixes observation layouts"):
        mt.check_task_set(envs, ["10x10", "5x5"])


def test_an_unseen_team_beyond_the_padding_is_refused():
    trained = [make(f"soccer-{t}") for t in ("2v2", "3v2", "3v3")]  # observations padded to 4 attackers
    assert len({e.obs_size for e in trained}) == 1
    mt.check_unseen(make("soccer-4v3"), trained[0].obs_size, trained, "4v3")  # within the padding
    with pytest.raises(ValueError, match="exceeds the padding"):
        mt.check_unseen(make("soccer-5v2"), trained[0].obs_size, trained, "5v2")
    with pytest.raises(ValueError, match="differs from the trained"):
        mt.check_unseen(make("grid-pp-easy"), 936, [make("grid-pp-medium", n_predators=6)], "5x5")


def test_other_bad_sets(toy_set):
    envs, policy = toy_set
    with pytest.raises(ValueError, match="GA-Comm"):
        mt.MultiTaskRecipe(tasks=(mt.TaskSpec("grid-pp-medium"),), method="gacomm")
    ppo = TrainConfig.for_learner("ppo")
    with pytest.raises(ValueError, match="smaller than the team"):
        mt.make_multitask_train(ppo, envs, policy, LABELS, batching="one_batch", pad_agents=3)
    magic = policies.make_policy(
        "magic", policies.pp_medium(hid_size=8), obs_size=3, action_spec=envs[0].action_spec
    )
    with pytest.raises(ValueError, match="padding rows change"):  # its GAT encoder does not renormalise
        mt.make_multitask_train(ppo, envs, magic, LABELS, batching="one_batch")
    with pytest.raises(ValueError, match="unique"):
        mt.MultiTaskRecipe(tasks=(mt.TaskSpec("toy-comm"), mt.TaskSpec("toy-comm")))
    with pytest.raises(ValueError, match="key=value"):
        mt.TaskSpec.parse("grid-pp-medium:n_predators")


def test_recipes_load_and_the_grid_sets_build():
    names = sorted(p.name for p in (ROOT / "train").glob("m*-*.toml") if p.name.startswith(("mt-", "meta-")))
    assert {"mt-magic-pp10-456.toml", "meta-magic-pp10-456.toml", "mt-tarmac-pp10-456.toml", "mt-ft-pp10-3.toml",
            "mt-scratch-pp10-8.toml", "mt-magic-soccer-3set.toml"} <= set(names)  # fmt: skip
    for name in names:
        recipe = mt.load_multitask_recipe(ROOT / "train" / name)
        assert recipe.train.total_steps > 0 and recipe.tasks
        if "pp10" in name:
            envs = mt.build_envs(recipe)
            assert [e.n_agents for e in envs] == [dict(t.overrides)["n_predators"] for t in recipe.tasks]
            policy = mt.build_policy(recipe, envs[0])
            mt.check_agent_agnostic(policy, [3, 8])
            assert policy.obs_size == 936 + (7 if recipe.meta else 0)  # meta-state: 5 actions, reward, done
    assert mt.load_multitask_recipe(ROOT / "train" / "mt-magic-soccer-3set.toml").unseen[1].label == "4v3"


# --- the command line: train on 4/5/6 agents, act on 3 and 8 --------------------------------------


def _task(table: str, n: int) -> str:
    return f'[[{table}]]\ntask = "grid-pp-easy"\nlabel = "n{n}"\noverrides = {{ n_predators = {n}, max_steps = 5 }}\n'


# A 5x5 grid (vision 0) keeps the compile small; MAGIC with complete graphs and tiny layers.
TINY = (
    'method = "magic"\npolicy_preset = "tj"\npolicy_overrides = { hid_size = 8, gat_hid_size = 8, gat_num_heads = 1 }\n'
    + "".join(_task("tasks", n) for n in (4, 5, 6))
    + _task("unseen", 3)
    + "[train]\nnum_envs = 2\nrollout_len = 5\ntotal_steps = 30\nupdates_per_chunk = 1\ncheckpoint_every = 1\n"
)


@pytest.fixture(scope="module")
def mt_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("mt")
    (d / "tiny.toml").write_text(TINY)
    p = cli("train-multitask", "--config", d / "tiny.toml", "--out", d / "run", "--no-progress", timeout=2400)
    assert p.returncode == 0, p.stderr[-3000:]
    return d / "run", json.loads(p.stdout.strip().splitlines()[-1])


def test_train_multitask_logs_every_task(mt_run):
    run, report = mt_run
    assert report["rounds"] == 1 and report["env_steps"] == 30
    summary = json.loads((run / "summary.json").read_text())
    for lb in ("n4", "n5", "n6"):
        assert (
            summary["final"][f"{lb}/steps_taken"] is not None
            and 1 <= summary["final"][f"{lb}/steps_taken"] <= 5
        )
    assert (run / "learning_curves.png").stat().st_size > 1000
    assert mt.load_multitask_recipe(run / "multitask.json").labels == ("n4", "n5", "n6")


@pytest.fixture(scope="module")
def zeroshot_out(mt_run):
    """The zero-shot test of the tiny run on 3 and 8 predators (its zeroshot.json)."""
    run, _ = mt_run
    out = run / "zeroshot.json"
    p = cli("zeroshot", "--run", run, "--task", "grid-pp-easy:n_predators=3,max_steps=5",
            "grid-pp-easy:n_predators=8,max_steps=5", "--batches", 3, "--episodes", 2, "--out", out, timeout=2400)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return out


def test_a_checkpoint_of_4_5_6_agents_acts_on_3_and_8(zeroshot_out):
    out = zeroshot_out
    result = json.loads(out.read_text())
    for label, n in (("max_steps=5,n_predators=3", 3), ("max_steps=5,n_predators=8", 8)):
        r = result["tasks"][label]
        assert r["n_agents"] == n
        steps, arrived = r["metrics"]["steps_taken"], r["metrics"]["n_arrived"]
        assert len(steps["curve"]) == 2 and all(1 <= v <= 5 for v in steps["curve"])
        assert 0 <= arrived["mean"] <= n
    assert out.with_suffix(".png").stat().st_size > 1000


def test_table_scripts_read_the_runs(mt_run, zeroshot_out, tmp_path):
    run, _ = mt_run
    for table, family in (("table_4_2", "grid-pp-easy"), ("table_4_4", "grid-pp-easy")):
        p = subprocess.run([sys.executable, f"eval/{table}.py", "--runs", str(run), "--family", family, "--out",
                            str(tmp_path / table)], capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
        assert p.returncode == 0, p.stderr[-2000:]
        md = (tmp_path / f"{table}.md").read_text()
        assert "| MT-MAGIC | 1 |" in md and (tmp_path / f"{table}.png").stat().st_size > 1000


def test_fine_tuning_starts_from_the_multitask_parameters(mt_run):
    run, _ = mt_run
    recipe = mt.load_multitask_recipe(run / "multitask.json")
    loaded = mt.load_multitask_run(run)
    env = make("grid-pp-easy", n_predators=3, max_steps=5)
    like = jax.eval_shape(lambda k: mt.build_policy(recipe, env).init(k, 3), jax.random.key(0))
    params = mt.load_init_params(run, like)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(loaded.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = dataclasses.replace(recipe, policy_overrides=(("hid_size", 16),))
    with pytest.raises(ValueError, match="do not fit"):
        mt.load_init_params(
            run, jax.eval_shape(lambda k: mt.build_policy(other, env).init(k, 3), jax.random.key(0))
        )


@pytest.mark.parametrize("n", [3, 8])
def test_committed_mt_magic_parameters_load_into_the_fine_tuning_recipes(n):
    """docs/results/chapter4/mt-magic-pp10-456-s1 keeps its round-198 parameters (params item only)
    so that Table 4.5's fine-tuning can start from them (`--init-from`) in a later session."""
    recipe = mt.load_multitask_recipe(ROOT / f"train/mt-ft-pp10-{n}.toml")
    env = mt.build_envs(recipe)[0]
    like = jax.eval_shape(lambda k: mt.build_policy(recipe, env).init(k, n), jax.random.key(0))
    params = mt.load_init_params(ROOT / "docs/results/chapter4/mt-magic-pp10-456-s1", like)
    assert sum(x.size for x in jax.tree.leaves(params)) == 323_114  # pp_medium at obs 936
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(params))


def test_command_line_bad_input_is_one_line(tmp_path, capsys):
    (tmp_path / "empty.toml").write_text('method = "magic"\n')
    rc, _, err = main_in_process(
        capsys, "train-multitask", "--config", tmp_path / "empty.toml", "--out", tmp_path / "o"
    )
    assert rc == 2 and "task set is empty" in err and len(err.strip().splitlines()) == 1, err
    rc, _, err = main_in_process(capsys, "zeroshot", "--run", tmp_path)
    assert rc == 2 and "not a multi-task run" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("cmd", ["train-multitask", "zeroshot"])
def test_help(cmd, capsys):
    rc, out, _ = main_in_process(capsys, cmd, "--help")
    assert rc == 0 and "usage" in out.lower()


@pytest.mark.slow
@pytest.mark.parametrize("batching", ["in_turn", "one_batch"])
def test_multitask_learns_to_communicate_on_every_team_size(toy_set, batching):
    envs, policy = toy_set
    config = TrainConfig(num_envs=16, rollout_len=12, lr=1e-2)
    fns = mt.make_multitask_train(config, envs, policy, LABELS, batching=batching)
    state = jax.jit(fns.init)(jax.random.key(0))
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: fns.round(c), s, None, length=60))
    state, metrics = run(state)
    for lb in LABELS:
        assert float(np.nanmean(np.asarray(metrics[f"{lb}/success"])[-10:])) > 0.9, lb
