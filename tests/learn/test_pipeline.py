"""Pipeline recipes: phases in turn, seeds vmapped in one process, checkpoint selection, resume."""

import json
import tomllib

import numpy as np
import pytest

from magic_mj import fileio, runs
from magic_mj.learn import pipeline
from tests.cli_util import main_in_process

TOY = """
seeds = [3, 4]
time_budget = 900

[select]
episodes = 2
candidates = 2
reserve_s = 5

[[phase]]
name = "first"
time_share = 0.5
task = "toy-comm"
method = "magic"
[phase.policy_overrides]
hid_size = 8
[phase.train]
learner = "ppo"
num_envs = 2
rollout_len = 2
total_steps = 8
checkpoint_every = 1
updates_per_chunk = 1
[phase.train.ppo]
num_minibatches = 1
epochs = 1

[[phase]]
name = "second"
time_share = 0.5
task = "toy-comm"
method = "magic"
[phase.policy_overrides]
hid_size = 8
[phase.train]
learner = "ppo"
num_envs = 2
rollout_len = 2
total_steps = 8
lr = 1e-2
lr_schedule = "linear"
checkpoint_every = 1
updates_per_chunk = 2
[phase.train.ppo]
num_minibatches = 1
epochs = 1
"""


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """The toy pipeline trained once, through the CLI as a user runs it (two seeds side by side)."""
    d = tmp_path_factory.mktemp("pipe")
    recipe = d / "toy.toml"
    recipe.write_text(TOY)
    out = d / "run"
    from magic_mj import cli as cli_lib

    rc = cli_lib.main(["train", "--config", str(recipe), "--out", str(out), "--no-progress"])
    assert rc == 0
    return recipe, out, json.loads((out / "summary.json").read_text())


def test_phases_run_in_turn_for_every_seed(toy_run):
    _, out, summary = toy_run
    assert [p["name"] for p in summary["phases"]] == ["first", "second"]
    assert all(p["updates"] == 2 and p["stopped_by"] == "total_steps" for p in summary["phases"])
    for s in (3, 4):
        _, rows = fileio.read_metrics_csv(out / f"seed{s}" / "metrics.csv")
        # two updates per phase, numbered on across phases, env steps and wall time growing
        assert [r["phase"] for r in rows] == [0, 0, 1, 1] and [r["update"] for r in rows] == [1, 2, 3, 4]
        assert np.all(np.diff([r["env_steps"] for r in rows]) > 0) and np.all(
            np.diff([r["time_s"] for r in rows]) >= 0
        )
        assert all(np.isfinite(r["loss"]) for r in rows)
        best = out / f"seed{s}" / "best"
        assert (best / "params.msgpack").is_file() and json.loads((best / "selection.json").read_text())[
            "seed"
        ] == s
        assert runs.read_run_recipe(best).train.seed == s
    assert (out / "curves.png").stat().st_size > 1000
    assert summary["wall_s"] > 0 and json.loads((out / "summary.json").read_text())["device"].startswith(
        "cpu"
    )


def test_seeds_differ_and_phase_two_starts_from_phase_one(toy_run):
    _, out, _ = toy_run
    a = runs.load_run(out / "seed3" / "best").params
    b = runs.load_run(out / "seed4" / "best").params
    import jax

    assert any(not np.allclose(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))
    # the second phase's first loss is not a fresh init's: seed rows continue (update 3 follows 2)
    _, rows = fileio.read_metrics_csv(out / "seed3" / "metrics.csv")
    assert rows[2]["phase_update"] == 1 and rows[2]["update"] == 3


def test_resume_of_a_finished_pipeline_trains_nothing_more(toy_run):
    recipe, out, summary = toy_run
    again = pipeline.run_pipeline(
        pipeline.load(recipe), out, resume=True, progress=False, report=lambda line: None
    )
    _, rows = fileio.read_metrics_csv(out / "seed3" / "metrics.csv")
    assert len(rows) == 4 and again["wall_s"] >= summary["wall_s"]


def test_refusals(tmp_path):
    recipe = tmp_path / "toy.toml"
    recipe.write_text(TOY.replace("seeds = [3, 4]", "seeds = [3, 3]"))
    with pytest.raises(pipeline.PipelineError, match="distinct"):
        pipeline.load(recipe)
    recipe.write_text(TOY.replace("time_share = 0.5", "time_share = 0.8"))
    with pytest.raises(pipeline.PipelineError, match="add up"):
        pipeline.load(recipe)
    recipe.write_text(TOY.replace("[select]", "[select]\nbogus = 1"))
    with pytest.raises(pipeline.PipelineError, match="bogus"):
        pipeline.load(recipe)
    recipe.write_text(TOY)
    with pytest.raises(pipeline.PipelineError, match="no pipeline run"):
        pipeline.run_pipeline(pipeline.load(recipe), tmp_path / "nothing", resume=True, progress=False)


def test_gpu_recipe_loads():
    p = pipeline.load("train/soccer-3v2-gpu-10min.toml")
    assert [ph.name for ph in p.phases] == ["kickstart", "barrier"]
    assert (
        p.time_budget == 600
        and p.phases[1].recipe.task_overrides
        and dict(p.phases[1].recipe.task_overrides)["safety_filter"] == "cbf"
    )
    assert all(ph.recipe.train.learner == "ppo" for ph in p.phases)


def test_cli_refuses_what_a_pipeline_does_not_take(tmp_path, capsys):
    recipe = tmp_path / "toy.toml"
    recipe.write_text(TOY)
    for bad, what in ((("--task", "soccer-3v2"), "--task"), (("--seeds", "1,x"), "comma-separated"),
                      (("--lr-scales", "1,fast"), "--lr-scales takes comma-separated numbers"),
                      (("--lr-scales", "1,-2"), "lr_scales must be distinct finite numbers > 0")):  # fmt: skip
        rc, out, err = main_in_process(
            capsys, "train", "--config", recipe, "--out", tmp_path / "r", *bad, "--no-progress"
        )
        assert rc == 2 and what in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "r").exists()
    rc, _, err = main_in_process(
        capsys, "train", "--config", recipe, "--out", tmp_path / "r2", "--resume", "--no-progress"
    )
    assert rc == 2 and "no pipeline run" in err


def test_selection_runner_compiled_ahead_runs_without_another_trace():
    """The pipeline compiles its validation episodes during training (`_selection_runner`): a run
    with parameters of the compiled structure must reuse that executable (no second trace) and
    give what the plain runner gives."""
    import jax

    from magic_mj import acting

    exp = runs.assemble(pipeline.from_dict(tomllib.loads(TOY)).phases[-1].recipe)
    params = exp.policy.init(jax.random.key(0), exp.env.n_agents)
    traces = []

    def make_actor(p):
        traces.append(1)
        return runs.run_actor(exp, p, True)

    ahead = acting.episode_runner(exp.env, make_actor, 3, batch=2)
    ahead.compile_ahead(jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), params))
    assert len(traces) == 1
    got = ahead(params, 5)
    assert len(traces) == 1, "the run traced again instead of using the executable compiled ahead"
    want = acting.episode_runner(exp.env, lambda p: runs.run_actor(exp, p, True), 3, batch=2)(params, 5)
    np.testing.assert_array_equal(got.metrics["success"], want.metrics["success"])
    np.testing.assert_array_equal(got.lengths, want.lengths)


def test_lr_sweep_trains_each_factor_side_by_side_from_the_same_draws(tmp_path):
    """--lr-scales: every seed once per learning-rate factor in one vmapped program. Factor 0 of
    seed 3 and factor 1 start from the same draws (same initial loss), end with different
    parameters, and each member's candidate records the learning rate it trained with."""
    recipe = tmp_path / "toy.toml"
    one_phase = TOY.split("[[phase]]")
    recipe.write_text(one_phase[0].replace("seeds = [3, 4]", "seeds = [3]") + "[[phase]]" + one_phase[2])
    out = tmp_path / "run"
    from magic_mj import cli as cli_lib

    rc = cli_lib.main(
        ["train", "--config", str(recipe), "--out", str(out), "--no-progress", "--lr-scales", "1,0.001"]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pipeline"]["lr_scales"] == [1.0, 0.001]
    assert sorted(summary["best"]) == ["seed3-lr0.001", "seed3-lr1"]
    rows = {x: fileio.read_metrics_csv(out / f"seed3-lr{x}" / "metrics.csv")[1] for x in ("1", "0.001")}
    assert rows["1"][0]["loss"] == pytest.approx(rows["0.001"][0]["loss"], rel=1e-5)
    fast, slow = (runs.load_run(out / f"seed3-lr{x}" / "best") for x in ("1", "0.001"))
    assert fast.experiment.recipe.train.lr == pytest.approx(
        1e-2
    ) and slow.experiment.recipe.train.lr == pytest.approx(1e-5)
    import jax

    from magic_mj.learn import train as train_lib

    exp = fast.experiment  # the members' initial parameters: the init of seed 3's key
    p0 = jax.jit(train_lib.make_train(exp.recipe.train, exp.env, exp.policy).init)(jax.random.key(3)).params
    moved = [float(sum(np.abs(np.asarray(a) - np.asarray(b)).sum() for a, b in zip(jax.tree.leaves(r.params), jax.tree.leaves(p0), strict=True)))
             for r in (fast, slow)]  # fmt: skip
    assert moved[1] < 0.01 * moved[0], moved
    sel = json.loads((out / "seed3-lr0.001" / "best" / "selection.json").read_text())
    assert sel["seed"] == 3 and sel["lr_scale"] == 0.001
