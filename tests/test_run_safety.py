"""No run is silently wrong (issue 37): `--resume` refuses a directory without a run (D2),
non-finite and out-of-range values are refused before anything is written (D3, D4), one writer
per run directory (D5), strict JSON on stdout and in the run's files (D6). Training is a stub:
what is checked is what happens before and around it."""

import json
import math
import os
import pathlib
import subprocess
import sys

import pytest

from magic_mj import cli, fileio, rundir, runs
from magic_mj.learn import train as train_lib

TOY = ["--task", "toy-comm", "--task-override", "max_steps=4", "--num-envs", "4", "--rollout-len", "4",
       "--total-steps", "64", "--no-progress"]  # fmt: skip


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def stub(monkeypatch):
    calls = []

    def fake(config, env, policy, out, **kw):
        calls.append(pathlib.Path(out))
        return {"updates": 4, "env_steps": 64, "env_sps": math.nan, "final": {"success": math.nan},
                "success": {"last": math.nan, "best": math.inf}, "last": {"return": -math.inf}}  # fmt: skip

    monkeypatch.setattr(train_lib, "run_training", fake)
    return calls


def _train(capsys, *args):
    capsys.readouterr()
    rc = cli.main(["train", *map(str, args)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _one_line(err: str) -> bool:
    return len(err.strip().splitlines()) == 1 and err.startswith("magic-mj train: error:")


@pytest.mark.parametrize("make", ["missing", "empty", "only-logs"])
def test_resume_refuses_a_directory_without_a_run(tmp_path, capsys, stub, make):
    out = tmp_path / "out"
    if make != "missing":
        out.mkdir()
    if make == "only-logs":
        (out / "notes.txt").write_text("x")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    rc, _, err = _train(capsys, "--out", out, "--resume")
    assert (
        rc == 2 and _one_line(err) and "--resume" in err and ("no run" in err or "does not exist" in err)
    ), err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before and not stub


@pytest.mark.parametrize("args, why", [
    (("--lr", "inf"), "finite"), (("--lr", "nan"), "finite"), (("--lr", "-inf"), "finite"),
    (("--train-override", "lr=inf"), "finite"), (("--train-override", "lr=Infinity"), "finite"),
    (("--train-override", "lr=NaN"), "finite"), (("--train-override", "entropy_coef=inf"), "finite"),
    (("--train-override", "ppo.clip_eps=nan", "--learner", "ppo"), "finite"),
    (("--task", "toy-continuous", "--task-override", "tol=nan"), "finite"),
    (("--num-envs", "1000000000000"), "num_envs must be <="), (("--num-envs", "4000000", "--rollout-len", "500"), "GiB"),
    (("--rollout-len", str(10**9)), "rollout_len must be <="), (("--total-steps", str(10**20)), "total_steps must be <="),
    (("--seed", str(2**40)), "seed must be <="),
])  # fmt: skip
def test_non_finite_huge_and_unfitting_values_are_refused_before_anything_is_written(tmp_path, capsys, stub, args,
                                                                                     why):  # fmt: skip
    out = tmp_path / "run"
    rc, _, err = _train(capsys, *TOY, "--out", out, *args)
    assert rc == 2 and _one_line(err) and why in err, err
    assert not out.exists() and not stub


def test_memory_check_names_the_sizes_and_the_memory():
    recipe = runs.Recipe(task="toy-comm", train=runs.train_config({"num_envs": 1024, "rollout_len": 1000}))
    exp = runs.assemble(recipe)
    runs.check_fits_memory(exp, available=2**40)
    with pytest.raises(runs.config_lib.ConfigError, match=r"num_envs 1,024 x rollout_len 1,000 .* GiB"):
        runs.check_fits_memory(exp, available=2**20)


def test_stdout_json_and_run_files_are_strict(tmp_path, capsys, stub):
    rc, printed, err = _train(capsys, *TOY, "--out", tmp_path / "run")
    assert rc == 0, err
    line = _strict(printed.strip().splitlines()[-1])
    assert line["env_sps"] is None and line["success"] is None and line["success_best"] is None
    assert line["return"] is None
    _strict((tmp_path / "run" / "recipe.json").read_text())
    assert (
        fileio.dumps({"a": math.nan, "b": [math.inf, 1.5]})
        == '{\n  "a": null,\n  "b": [\n    null,\n    1.5\n  ]\n}'
    )


def test_a_second_trainer_of_a_live_run_is_refused_and_a_stale_lock_is_replaced(tmp_path, capsys, stub):
    run = tmp_path / "run"
    assert _train(capsys, *TOY, "--out", run)[0] == 0
    assert not (run / rundir.LOCK_NAME).exists()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (run / rundir.LOCK_NAME).write_text(f"{live.pid}\n")
        before = {p.name: p.read_bytes() for p in run.rglob("*") if p.is_file()}
        rc, _, err = _train(capsys, "--out", run, "--resume")
        assert rc == 2 and _one_line(err) and f"pid {live.pid}" in err, err
        assert {p.name: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
        with pytest.raises(rundir.RunDirError, match="another"):
            rundir.acquire_lock(run)
    finally:
        live.kill()
        live.wait()
    # the holder has ended: its lock is stale, the resume goes ahead and releases it at the end
    rc, _, err = _train(capsys, "--out", run, "--resume")
    assert rc == 0, err
    assert not (run / rundir.LOCK_NAME).exists() and len(stub) == 2
    path = rundir.acquire_lock(run)
    assert path.read_text().strip() == str(os.getpid()) and rundir.lock_holder(run) is None
    rundir.release_lock(run)
    assert not path.exists()


def test_a_gpu_sized_recipe_on_a_cpu_gets_a_note(tmp_path, capsys, stub):
    rc, _, err = _train(capsys, *TOY, "--out", tmp_path / "long", "--total-steps", 60_000_000)
    assert rc == 0 and "note: 60,000,000 env steps is a GPU-sized run" in err and "--time-budget" in err, err
    rc, _, err = _train(capsys, *TOY, "--out", tmp_path / "short")
    assert rc == 0 and "note" not in err, err
    rc, _, err = _train(
        capsys, *TOY, "--out", tmp_path / "budget", "--total-steps", 60_000_000, "--time-budget", 60
    )
    assert rc == 0 and "note" not in err, err
