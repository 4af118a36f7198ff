"""`magic-mj`: help texts, and bad input ends in one clear line (exit 2), never a traceback. Most
cases run `main` in this process (tests/cli_util.py); the fresh-process tests run the real command."""

import json
import os

import pytest

from tests.cli_util import ROOT, cli, main_in_process


def test_top_level_help_in_a_fresh_process():
    proc = cli("--help")
    assert proc.returncode == 0 and "usage" in proc.stdout.lower() and "train" in proc.stdout


@pytest.mark.parametrize(
    "cmd", ["train", "eval", "select-checkpoint", "render", "demo", "robustness", "bench"]
)
def test_every_subcommand_has_help(cmd, capsys):
    rc, out, _ = main_in_process(capsys, cmd, "--help")
    assert rc == 0 and "usage" in out.lower() and cmd in out


@pytest.mark.parametrize(
    "args, message",
    [
        (("train", "--task", "soccer-3on2", "--out", "/tmp/magic_mj_cli_x"), "unknown task"),
        (("train", "--algo", "dial", "--out", "/tmp/magic_mj_cli_x"), "unknown policy method"),
        (("train", "--out", "/proc/magic_mj_cannot_write"), "cannot"),
        (("train", "--config", "train/no-such-recipe.toml"), "no recipe file"),
        (("eval", "--run", "/tmp/magic_mj_no_such_run"), "not a magic_mj run"),
        (
            (
                "render",
                "--policy",
                "scripted",
                "--task",
                "soccer-3v2",
                "--camera",
                "drone",
                "--out",
                "/tmp/x.mp4",
            ),
            "unknown camera",
        ),
        (("render", "--policy", "random", "--out", "/proc/x.mp4"), "/proc"),
        (("robustness", "--run", "/tmp/r", "--param", "gravity"), "unknown perturbation parameter"),
        (("robustness", "--run", "/tmp/r", "--param", "mass", "--levels", "0,1.5"), "physical range"),
        (("bench", "--scene", "grid-pp-medium"), "no physics"),
    ],
)
def test_bad_input_is_one_clear_error(args, message, capsys):
    rc, out, err = main_in_process(capsys, *args)
    assert rc == 2, out + err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not os.path.exists("/tmp/magic_mj_cli_x/checkpoints")


def test_bad_input_in_a_fresh_process_is_one_line_without_traceback():
    proc = cli("train", "--task", "soccer-3on2", "--out", "/tmp/magic_mj_cli_x")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "unknown task" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_train_refuses_unknown_learner_at_parse_time(capsys):
    rc, _, err = main_in_process(capsys, "train", "--learner", "sarsa")
    assert rc not in (0, None) and "sarsa" in err


# --- happy paths: every command runs, in-process, on tiny settings; --json output parses --------

TINY = {"max_steps": 3, "decision_every": 1, "kind": "discrete"}
"""pursuit-2 overrides: three 0.033 s decisions, so a render compiles and runs in seconds."""


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    """A run directory of an untrained MAGIC policy on toy-comm (recipe.json + params.msgpack, the
    exported layout): what eval and robustness read, without training or compiling MJX."""
    import jax
    from flax import serialization

    from magic_mj import fileio, runs

    d = tmp_path_factory.mktemp("policy")
    recipe = runs.Recipe.from_dict(
        {"task": "toy-comm", "method": "magic", "policy_overrides": {"hid_size": 8}}
    )
    exp = runs.assemble(recipe)
    params = exp.policy.init(jax.random.key(0), exp.env.n_agents)
    runs.write_recipe(d, exp.recipe)
    fileio.atomic_write_bytes(d / "params.msgpack", serialization.to_bytes(params))
    return d


def run_cli(capsys, *args):
    from magic_mj import cli as cli_lib

    capsys.readouterr()
    rc = cli_lib.main([str(a) for a in args])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return out.out


def test_eval_of_a_run_prints_json(policy_dir, capsys):
    out = run_cli(
        capsys,
        "eval",
        "--run",
        policy_dir,
        "--episodes",
        2,
        "--batch",
        2,
        "--mode",
        "deterministic",
        "--json",
    )
    result = json.loads(out)
    assert result["task"] == "toy-comm" and result["results"]["deterministic"]["episodes"] == 2
    assert 0 <= result["results"]["deterministic"]["success"]["mean"] <= 1


def test_render_writes_a_video_and_says_so_in_json(tmp_path, capsys):
    out = run_cli(capsys, "render", "--policy", "scripted", "--task", "pursuit-2", "--out", tmp_path / "v.mp4",
                  "--width", 96, "--height", 64, "--json", "--task-override", *(f"{k}={v}" for k, v in TINY.items()))  # fmt: skip
    info = json.loads(out)
    assert info["frames"] == 3 and (tmp_path / "v.mp4").stat().st_size > 0  # 3 decisions of 1 control step


def test_robustness_writes_plot_and_json(policy_dir, tmp_path, capsys):
    out = run_cli(capsys, "robustness", "--run", policy_dir, "--param", "message_dropout", "--levels", "0.5",
                  "--episodes", 2, "--batch", 2, "--out", tmp_path / "r.png")  # fmt: skip
    result = json.loads(out)
    assert result["param"] == "message_dropout" and len(result["runs"][str(policy_dir)]) == 1
    assert (tmp_path / "r.png").stat().st_size > 0 and json.loads((tmp_path / "r.json").read_text())[
        "levels"
    ] == [0.5]


def test_bench_on_a_robot_scene_prints_json(capsys):
    out = run_cli(
        capsys, "bench", "--scene", "pursuit-2", "--batch", 2, "--steps", 2, "--cpu-steps", 10, "--json"
    )
    result = json.loads(out)
    assert result["fidelity"] == "planar" and result["mode"] == "task" and result["env_steps_per_s"] > 0


def test_export_policy_round_trips(policy_dir, tmp_path):
    from magic_mj import runs

    dest = runs.export_policy(policy_dir, tmp_path / "exported")
    again = runs.load_run(dest)
    assert again.recipe == runs.read_run_recipe(policy_dir) and again.env.name == "toy-comm"


def test_demo_renders_the_shipped_policy(tmp_path, capsys):
    out = run_cli(capsys, "demo", "--out", tmp_path / "d.mp4", "--task-override", "max_steps=2", "--json")
    assert json.loads(out)["frames"] == 6 and (tmp_path / "d.mp4").stat().st_size > 0  # 2 decisions x 3
    from magic_mj import cli as cli_lib

    # The default is the feasible policy (trained with the barrier certificate); a name that is not
    # shipped is refused with the names that are.
    assert cli_lib.Demo().policy == "soccer-3v2-magic-cbf"
    assert cli_lib.main(["demo", "--policy", "soccer-9v9", "--out", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err
    assert (
        "no shipped policy 'soccer-9v9'" in err
        and "soccer-3v2-magic-cbf" in err
        and not (tmp_path / "x.mp4").exists()
    )


def test_the_shipped_barrier_policy_loads_with_the_certificate_in_its_env():
    """magic_mj/pretrained/soccer-3v2-magic-cbf: MAGIC kickstarted for 1M env steps, fine-tuned under
    the barrier certificate at lr 1e-3 to 7.76M, then at lr 3e-4 to 10.00M in all; it must act in an
    env that applies the certificate (its recipe's safety_filter), each policy it started from is
    committed where its recipe says, the three phases add up to 10M env steps, and its
    selection.json names the checkpoint it is."""
    import dataclasses

    from magic_mj import runs

    shipped_dir = runs.pretrained_dir("soccer-3v2-magic-cbf")
    loaded = runs.load_run(shipped_dir)
    assert loaded.env.cfg.safety_filter == "cbf"
    assert loaded.recipe.init_from == "docs/results/soccer-10m/at776-s1/policy"
    start = runs.read_run_recipe(loaded.recipe.init_from)
    assert start.init_from == "docs/results/soccer-2m/ks-magic-s1/policy"
    kick = runs.load_recipe("train/soccer-3v2-magic-ppo-kickstart-1m.toml")
    assert runs.read_run_recipe(start.init_from) == dataclasses.replace(
        kick, train=dataclasses.replace(kick.train, seed=1)
    )
    phases = (start.init_from, loaded.recipe.init_from, shipped_dir)
    steps = [json.loads((ROOT / p / "summary.json").read_text())["env_steps"] for p in phases]
    assert steps[-1] == loaded.recipe.train.total_steps and abs(sum(steps) - 10_000_000) < 10_000
    picked = json.loads((shipped_dir / "selection.json").read_text())["selected"]
    assert picked["env_steps"] <= loaded.recipe.train.total_steps and picked["feasible"] == 1.0
    shipped = runs.load_run(runs.pretrained_dir())
    assert loaded.env.cfg.safety_filter != shipped.env.cfg.safety_filter
    assert runs.read_run_recipe(runs.pretrained_dir()).method == loaded.recipe.method == "magic"


@pytest.mark.parametrize("method", ["magic", "nocomm"])
def test_the_barrier_refund_recipes_are_what_the_shipped_policy_ran(method):
    """train/soccer-3v2-*-ppo-cbf-refund.toml: the certificate on and the progress reward repaid.
    The shipped barrier policy ran the MAGIC one twice: at its lr (seed 1, a checkpoint every 40
    updates, to 7.76M), then from there as train/soccer-3v2-magic-ppo-cbf-refund-lr3e4.toml, which
    is the shipped policy's recipe exactly and differs from the first only in lr, length and start."""
    import dataclasses

    from magic_mj import runs

    recipe = runs.load_recipe(f"train/soccer-3v2-{method}-ppo-cbf-refund.toml")
    env = runs.build_env(recipe)
    assert recipe.method == method and env.cfg.safety_filter == "cbf"
    assert dict(env.cfg.shaping)["progress_refund"] == dict(env.cfg.shaping)["ball_progress"] == 3.0
    assert (recipe.train.learner, recipe.train.teacher_coef, recipe.train.num_envs) == ("ppo", 0.0, 64)
    if method == "magic":
        shipped = runs.read_run_recipe(runs.pretrained_dir("soccer-3v2-magic-cbf"))
        assert runs.load_recipe("train/soccer-3v2-magic-ppo-cbf-refund-lr3e4.toml") == shipped
        assert (recipe.train.lr, shipped.train.lr) == (1e-3, 3e-4)
        start = runs.read_run_recipe(shipped.init_from)
        for ran, total in ((start, 9_000_000), (shipped, 2_242_560)):
            assert (ran.train.seed, ran.train.checkpoint_every, ran.train.total_steps) == (1, 40, total)
            train = dataclasses.replace(
                ran.train, seed=0, total_steps=2_000_000, checkpoint_every=20, lr=1e-3
            )
            assert dataclasses.replace(ran, init_from=None, train=train) == recipe


@pytest.mark.parametrize("path", sorted((ROOT / "train").glob("*.toml")), ids=lambda p: p.name)
def test_every_committed_recipe_loads_and_its_start_is_committed(path):
    """A recipe in train/ that no longer parses (a renamed field, a wrong type) or starts from a
    committed policy that is not there would fail only when a user runs it."""
    from magic_mj import runs
    from magic_mj.learn import multitask, pipeline

    multi = path.name.startswith(("mt-", "meta-"))  # train-multitask's recipes (learn/multitask.py)
    if pipeline.is_pipeline_file(path):  # phases of one command (learn/pipeline.py)
        recipes = [phase.recipe for phase in pipeline.load(path).phases]
    else:
        recipes = [multitask.load_multitask_recipe(path) if multi else runs.load_recipe(path)]
    for recipe in recipes:
        assert recipe.method and (multi or recipe.task)
        start = recipe.init_from
        if start is not None and not start.startswith("runs/"):  # runs/: another recipe's run, made first
            assert (ROOT / start / "params.msgpack").is_file(), start


def test_train_prints_json_and_writes_the_recipe_it_ran(tmp_path, capsys):
    out = run_cli(capsys, "train", "--task", "toy-comm", "--num-envs", 2, "--rollout-len", 2, "--total-steps", 4,
                  "--policy-override", "hid_size=8", "--out", tmp_path / "run", "--no-progress")  # fmt: skip
    assert json.loads(out.strip().splitlines()[-1])["updates"] == 1
    recipe = json.loads((tmp_path / "run" / "recipe.json").read_text())
    assert recipe["train"]["num_envs"] == 2 and recipe["policy_overrides"] == {"hid_size": 8}


def test_train_init_from_starts_from_the_given_parameters(policy_dir, tmp_path, capsys):
    """Fine-tuning: the new run's parameters start at the source's (one small-lr update away from
    them, far from the seed's own initialisation), and recipe.json records where they came from."""
    import jax
    import numpy as np

    from magic_mj import runs

    common = ("train", "--task", "toy-comm", "--num-envs", 2, "--rollout-len", 2, "--total-steps", 4, "--seed", 5,
              "--policy-override", "hid_size=8", "--train-override", "lr=1e-6", "--no-progress")  # fmt: skip
    run_cli(capsys, *common, "--out", tmp_path / "ft", "--init-from", policy_dir)
    run_cli(capsys, *common, "--out", tmp_path / "scratch")
    source = runs.load_run(policy_dir).params

    def gap(run):
        params = runs.load_run(tmp_path / run).params
        return max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in
                   zip(jax.tree.leaves(params), jax.tree.leaves(source), strict=True))  # fmt: skip

    assert gap("ft") < 1e-4 < 0.05 < gap("scratch")
    assert json.loads((tmp_path / "ft" / "recipe.json").read_text())["init_from"] == str(policy_dir)
    assert "init_from" not in json.loads((tmp_path / "scratch" / "recipe.json").read_text())


def test_train_init_from_refuses_another_policy_or_no_run_and_writes_nothing(policy_dir, tmp_path, capsys):
    base = (
        "train",
        "--task",
        "toy-comm",
        "--num-envs",
        2,
        "--rollout-len",
        2,
        "--total-steps",
        4,
        "--no-progress",
    )
    for extra, message in (((policy_dir, "--policy-override", "hid_size=16"), "do not fit this run's policy"),
                           ((tmp_path / "nothing",), "is not a run directory or exported policy")):  # fmt: skip
        rc, out, err = main_in_process(capsys, *base, "--out", tmp_path / "run", "--init-from", *extra)
        assert rc != 0 and message in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "run").exists()


def test_json_output_is_clean_in_a_fresh_process():
    """No line from mujoco-mjx's optional Warp backend ("Failed to import warp") on stdout."""
    proc = cli("eval", "--policy", "random", "--task", "toy-comm", "--episodes", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["algo"] == "random"
