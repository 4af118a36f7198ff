"""Bad input ends in one line with exit status 2 (issue 37's smaller defects): argument-parser
errors, an exported policy asked for a checkpoint step, a policy evaluated on a task of another
layout, toy-comm's unknown keys; the "Event loop is closed" noise of a failed orbax restore."""

import jax
import pytest
from flax import serialization

from magic_mj import cli, runs
from magic_mj.config import ConfigError
from magic_mj.tasks.toy import make_env
from tests.cli_util import main_in_process


@pytest.mark.parametrize("args, shown, hidden", [
    (("train", "--learner", "x"), ["'--learner'", "'reinforce'", "'ppo'"], ["None"]),
    (("train", "--num-envs", "abc"), ["--num-envs", "int", "'abc'"], ["None", "NoneType"]),
    (("train", "--num-env", "3"), ["--num-env", "perhaps you meant --num-envs"], []),
    (("evall",), ["evall", "train", "select-checkpoint"], []),
    (("eval", "--mode", "x"), ["'both'", "'deterministic'"], []),
    (("train", "--task", "toy-comm", "--task-override", "--out", "r"), ["--task-override needs at least one key=value"], []),
    (("eval", "--policy", "random", "--task", "toy-comm", "--train-override"), ["--train-override needs"], []),
])  # fmt: skip
def test_argument_errors_are_one_line(capsys, args, shown, hidden):
    rc, out, err = main_in_process(capsys, *args)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert err.startswith("magic-mj") and ": error: " in err and "╭" not in err and "│" not in err, err
    for s in shown:
        assert s in err, (s, err)
    for s in hidden:
        assert s not in err, (s, err)


def test_help_is_still_printed(capsys):
    rc, out, _ = main_in_process(capsys, "train", "--help")
    assert rc == 0 and "--num-envs" in out


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A toy-comm MAGIC policy exported as recipe.json + params.msgpack (no training)."""
    recipe = runs.Recipe(task="toy-comm", method="magic", policy_preset="pp_medium",
                         policy_overrides=(("hid_size", 8),), task_overrides=(("max_steps", 4),))  # fmt: skip
    exp = runs.assemble(recipe)
    d = tmp_path_factory.mktemp("policy")
    runs.write_recipe(d, recipe)
    (d / "params.msgpack").write_bytes(
        serialization.to_bytes(exp.policy.init(jax.random.key(0), exp.env.n_agents))
    )
    return d


def test_an_exported_policy_has_no_checkpoint_steps(exported, capsys, tmp_path):
    with pytest.raises(ValueError, match="exported policy .* drop --step 999"):
        runs.load_run(exported, step=999)
    rc, _, err = main_in_process(
        capsys, "export-robotarium", "--run", exported, "--step", 999, "--out", tmp_path / "x"
    )
    assert rc == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists(), err


def test_eval_on_a_task_of_another_layout_names_both_layouts(exported, capsys):
    rc, _, err = main_in_process(
        capsys, "eval", "--run", exported, "--task", "toy-continuous", "--episodes", 2
    )
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert (
        "trained on toy-comm (3 observations and discrete" in err and "toy-continuous (2 observations" in err
    ), err
    assert "Structure" not in err and "unreadable" not in err
    runs.load_run(exported, n_agents=5)  # another team size, the same per-agent layout: fine


def test_a_runs_task_overrides_that_do_not_apply_to_the_other_task_are_named(tmp_path):
    recipe = runs.Recipe(task="pursuit-5", task_overrides=(("kind", "discrete"),))
    runs.write_recipe(tmp_path, recipe)
    with pytest.raises(
        ConfigError,
        match=r"trained on pursuit-5\) cannot act on toy-comm with the run's task overrides \(kind\)",
    ):
        runs.load_run(tmp_path, task="toy-comm")


def test_toy_comm_offers_only_its_own_keys():
    with pytest.raises(ConfigError) as e:
        make_env("toy-comm", bogus=1)
    assert "valid keys: max_steps, min_agents, n_agents" in str(e.value) and "tol" not in str(e.value)
    with pytest.raises(ConfigError, match="tol is toy-continuous's"):
        make_env("toy-comm", tol=0.1)
    assert make_env("toy-continuous", tol=0.1).tol == 0.1


def test_the_closed_event_loop_noise_of_a_failed_restore_is_dropped():
    seen = []
    hook = cli._quiet_closed_loop(seen.append)

    class U:
        def __init__(self, e):
            self.exc_value = e

    hook(U(RuntimeError("Event loop is closed")))
    assert seen == []
    other = U(RuntimeError("something else"))
    hook(other)
    hook(U(ValueError("Event loop is closed")))
    assert len(seen) == 2 and seen[0] is other
