"""Nothing a user types loses a run or silently changes it (issue 15).

`magic-mj train` runs in-process (`cli.main`) with training replaced by a stub that records what
would have been trained, so each case checks the recipe handling in well under a second: a refused
command leaves recipe.json as it was, `--resume` continues the run's own recipe, wrongly typed
values end in one line (exit 2) with no half-made run directory, and a damaged newest checkpoint
falls back to the previous one.
"""

import json
import pathlib

import jax
import pytest

from magic_mj import cli, config, fileio, rundir, runs
from magic_mj.learn import checkpoint as ckpt_lib
from magic_mj.learn import train as train_lib

RECIPE = {
    "task": "toy-comm",
    "method": "magic",
    "task_overrides": {"max_steps": 4},
    "policy_overrides": {"hid_size": 8},
    "train": {"learner": "ppo", "num_envs": 4, "rollout_len": 4, "total_steps": 64, "checkpoint_every": 2,
              "ppo": {"epochs": 1, "num_minibatches": 2}},
}  # fmt: skip


@pytest.fixture
def trained(monkeypatch):
    """Training replaced by a stub; `trained.calls` lists the TrainConfigs it was given."""
    calls = []

    def fake_run_training(config, env, policy, out, *, resume=False, callbacks=(), **kw):
        calls.append({"config": config, "env": env, "out": pathlib.Path(out), "resume": resume})
        return {"updates": 0, "env_steps": 0, "env_sps": 0.0, "final": {}}

    monkeypatch.setattr(train_lib, "run_training", fake_run_training)
    return calls


def train(capsys, *args):
    rc = cli.main(["train", "--no-progress", *map(str, args)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def write(path: pathlib.Path, recipe: dict) -> pathlib.Path:
    path.write_text(json.dumps(recipe))
    return path


def snapshot(d: pathlib.Path) -> dict:
    return {
        str(p.relative_to(d)): (p.read_bytes(), p.stat().st_mtime_ns) for p in d.rglob("*") if p.is_file()
    }


@pytest.fixture
def run_dir(tmp_path, trained, capsys):
    rc, _, err = train(capsys, "--config", write(tmp_path / "r.json", RECIPE), "--out", tmp_path / "run")
    assert rc == 0, err
    trained.clear()
    return tmp_path / "run"


def test_a_refused_train_leaves_the_runs_recipe_alone(run_dir, trained, capsys):
    before = snapshot(run_dir)
    rc, _, err = train(capsys, "--out", run_dir, "--task", "toy-comm", "--task-override", "n_agents=5")
    assert rc == 2 and "already holds a run" in err and "--resume" in err
    rc, _, err = train(capsys, "--out", run_dir, "--resume", "--task-override", "n_agents=5")
    assert rc == 2 and "--resume" in err and "n_agents" in err and len(err.strip().splitlines()) == 1
    assert snapshot(run_dir) == before and not trained
    assert runs.build_env(runs.read_run_recipe(run_dir)).n_agents == 3  # eval would rebuild the original


def test_bare_resume_continues_the_runs_own_recipe(run_dir, trained, capsys):
    rc, _, err = train(capsys, "--out", run_dir, "--resume")
    assert rc == 0, err
    cfg = trained[0]["config"]
    assert (cfg.num_envs, cfg.rollout_len, cfg.learner, cfg.ppo.epochs) == (4, 4, "ppo", 1)
    assert trained[0]["env"].max_steps == 4 and trained[0]["resume"]


def test_resume_may_change_what_does_not_alter_an_update(run_dir, trained, capsys):
    rc, _, err = train(capsys, "--out", run_dir, "--resume", "--total-steps", "128")
    assert rc == 0, err
    assert runs.read_run_recipe(run_dir).train.total_steps == 128  # the recipe says what ran


@pytest.mark.parametrize(
    "change, message",
    [
        ({"num_envs": "a lot"}, "num_envs = 'a lot': expected an integer"),
        ({"num_envs": 8.5}, "num_envs = 8.5: expected an integer"),
        ({"ppo": {"epochs": 1, "clip": 0.1}}, "unknown key 'clip'"),
        ({"lr": -1.0}, "lr must be > 0"),
        ({"seed": -3}, "seed must be >= 0"),
    ],
)
def test_wrongly_typed_train_values_are_one_line_and_make_no_run_dir(
    tmp_path, trained, capsys, change, message
):
    recipe = {**RECIPE, "train": {**RECIPE["train"], **change}}
    rc, _, err = train(capsys, "--config", write(tmp_path / "r.json", recipe), "--out", tmp_path / "new")
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "new").exists() and not trained


def test_toml_float_for_an_int_is_refused(tmp_path, trained, capsys):
    (tmp_path / "r.toml").write_text('task = "toy-comm"\n[train]\nnum_envs = 8.5\n')
    rc, _, err = train(capsys, "--config", tmp_path / "r.toml", "--out", tmp_path / "new")
    assert rc == 2 and "num_envs = 8.5: expected an integer" in err and not (tmp_path / "new").exists()


@pytest.mark.parametrize(
    "flags, message",
    [
        (("--train-override", "checkpoint_every=abc"), "checkpoint_every = 'abc': expected an integer"),
        (("--task-override", "max_steps=abc"), "max_steps = 'abc': expected an integer"),
        (
            ("--task", "pursuit-2", "--task-override", "decision_every=2.5"),
            "decision_every = 2.5: expected an integer",
        ),
        (("--train-override", "ppo.epochs=0"), "epochs >= 1"),
        (("--train-override", "nosuch=1"), "unknown key 'nosuch'"),
        (("--resume-step", "3"), "--resume-step needs --resume"),
    ],
)
def test_wrongly_typed_flags_are_one_line(tmp_path, trained, capsys, flags, message):
    rc, _, err = train(capsys, "--task", "toy-comm", "--out", tmp_path / "new", *flags)
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("batch", ["0", "-1"])
def test_eval_refuses_an_empty_batch(capsys, batch):
    rc = cli.main(["eval", "--policy", "random", "--task", "toy-comm", "--batch", batch])
    err = capsys.readouterr().err
    assert rc == 2 and "--batch must be an integer >= 1" in err


def _checkpointed_run(run_dir: pathlib.Path, steps=(2, 4)) -> None:
    """Real checkpoints of the run's config (the initial state saved at `steps`), no training."""
    exp = runs.assemble(runs.read_run_recipe(run_dir))
    cfg = exp.recipe.train
    state = jax.jit(train_lib.make_train(cfg, exp.env, exp.policy).init)(jax.random.key(cfg.seed))
    meta = train_lib.run_meta(cfg, exp.env, exp.policy)
    with ckpt_lib.Checkpointer(run_dir / "checkpoints", max_to_keep=5) as ck:
        for s in steps:
            ck.save(s, state, state.params, {**meta, "update": s, "env_steps": s * cfg.steps_per_update})
    rows = "".join(f"{u},{u * 16},{u * 0.5},0.1\r\n" for u in range(1, steps[-1] + 1))
    (run_dir / "metrics.csv").write_text(
        "update,env_steps,time_s,success\r\n" + rows + "5,80,2."
    )  # torn last row


def test_a_damaged_newest_checkpoint_resumes_from_the_previous_one(run_dir, trained, capsys):
    _checkpointed_run(run_dir)
    for f in (run_dir / "checkpoints" / "4" / "state").rglob("*"):
        if f.is_file() and f.stat().st_size > 100:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])  # a save cut short
    rc, _, err = train(capsys, "--out", run_dir, "--resume")
    assert rc == 0, err
    assert "skipped checkpoint 4" in err and (run_dir / "damaged_checkpoints" / "4").is_dir()
    assert rundir.checkpoint_steps(run_dir) == [2]  # what run_training resumes from
    _, rows = fileio.read_metrics_csv(run_dir / "metrics.csv")
    assert [r["update"] for r in rows] == [1.0, 2.0]  # rows after the checkpoint are recomputed


def test_resume_step_picks_an_older_checkpoint(run_dir, trained, capsys):
    _checkpointed_run(run_dir)
    rc, _, err = train(capsys, "--out", run_dir, "--resume", "--resume-step", "3")
    assert rc == 2 and "no checkpoint for update 3" in err
    rc, _, err = train(capsys, "--out", run_dir, "--resume", "--resume-step", "2")
    assert rc == 0, err
    assert rundir.checkpoint_steps(run_dir) == [2] and (run_dir / "superseded_checkpoints" / "4").is_dir()


def test_a_torn_metrics_row_names_the_file(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("update,success\n1,0.5\n2,x\n3,0.7\n")
    with pytest.raises(fileio.MetricsFileError, match=r"metrics.csv: line 3"):
        fileio.truncate_metrics_csv(path, 3)


def test_a_gzipped_metrics_log_reads_as_the_log_and_names_a_damaged_row(tmp_path):
    import gzip

    log = "update,success\n1,0.5\n2,nan\n"
    (tmp_path / "metrics.csv").write_text(log)
    (tmp_path / "metrics.csv.gz").write_bytes(gzip.compress(log.encode()))
    plain, packed = (fileio.read_metrics_csv(tmp_path / n) for n in ("metrics.csv", "metrics.csv.gz"))
    assert packed[0] == plain[0] == ["update", "success"] and packed[1][0] == plain[1][0] == {
        "update": 1.0,
        "success": 0.5,
    }
    assert len(packed[1]) == 2 and packed[1][1]["success"] != packed[1][1]["success"]  # nan
    (tmp_path / "metrics.csv.gz").write_bytes(gzip.compress((log + "3,x\n").encode()))
    with pytest.raises(fileio.MetricsFileError, match=r"metrics.csv.gz: line 4"):
        fileio.read_metrics_csv(tmp_path / "metrics.csv.gz")


def test_override_helper_routes_flat_keys_and_types_values():
    from magic_mj.tasks.soccer import SoccerConfig

    cfg = config.replace(SoccerConfig(), {"decision_every": 2, "robot_mass": 0.3, "attacker_x": [0, 0.4]})
    assert (cfg.action.decision_every, cfg.params.robot_mass, cfg.attacker_x) == (2, 0.3, (0.0, 0.4))
    assert config.parse_text("kind", "discrete", config.annotation_of(SoccerConfig, "kind")) == "discrete"
    with pytest.raises(config.ConfigError, match="expected one of 'continuous', 'discrete'"):
        config.replace(SoccerConfig(), {"kind": "analog"})


def test_message_perturbations_are_assembled_once_and_recorded(tmp_path, trained, capsys, monkeypatch):
    seen = {}
    real = train_lib.run_training

    def spy(config, env, policy, out, **kw):
        seen["link_mask_fn"] = kw.get("link_mask_fn")
        return real(config, env, policy, out, **kw)

    monkeypatch.setattr(train_lib, "run_training", spy)
    rc, _, err = train(capsys, "--task", "pursuit-2", "--out", tmp_path / "run", "--task-override", "message_dropout=0.5",
                       "message_noise=0.1")  # fmt: skip
    assert rc == 0, err
    assert trained[0]["config"].message_noise == 0.1 and seen["link_mask_fn"] is not None
    recorded = runs.read_run_recipe(tmp_path / "run")
    assert recorded.train.message_noise == 0.1  # the written recipe is the one that ran
    exp = runs.assemble(recorded)  # what eval, render and robustness build
    assert exp.link_mask_fn is not None and exp.message_noise == 0.1
    with pytest.raises(config.ConfigError, match="message_noise"):
        runs.assemble(runs.Recipe.from_dict({"task": "pursuit-2", "task_overrides": {"message_noise": 0.1},
                                             "train": {"message_noise": 0.3}}))  # fmt: skip
