"""`magic-mj`: help texts, and bad input ends in one clear line (exit 2), never a traceback."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args, timeout=300):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(
        [sys.executable, "-m", "magic_mj.cli", *args], capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout
    )


@pytest.mark.parametrize("cmd", ["train", "eval", "render", "demo", "robustness", "bench"])
def test_every_subcommand_has_help(cmd):
    proc = cli(cmd, "--help")
    assert proc.returncode == 0 and "usage" in proc.stdout.lower()


@pytest.mark.parametrize(
    "args, message",
    [
        (("train", "--task", "soccer-3on2", "--out", "/tmp/magic_mj_cli_x"), "unknown task"),
        (("train", "--algo", "dial", "--out", "/tmp/magic_mj_cli_x"), "unknown policy method"),
        (("train", "--out", "/proc/magic_mj_cannot_write"), "cannot"),
        (("train", "--config", "train/no-such-recipe.toml"), "no recipe file"),
        (("eval", "--run", "/tmp/magic_mj_no_such_run"), "not a magic_mj run"),
        (("render", "--policy", "scripted", "--task", "soccer-3v2", "--camera", "drone", "--out", "/tmp/x.mp4"), "unknown camera"),
        (("render", "--policy", "random", "--out", "/proc/x.mp4"), "/proc"),
        (("robustness", "--run", "/tmp/r", "--param", "gravity"), "unknown perturbation parameter"),
        (("robustness", "--run", "/tmp/r", "--param", "mass", "--levels", "0,1.5"), "physical range"),
        (("bench", "--scene", "grid-pp-medium"), "no physics"),
    ],
)
def test_bad_input_is_one_clear_error(args, message):
    proc = cli(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not os.path.exists("/tmp/magic_mj_cli_x/checkpoints")


def test_train_refuses_unknown_learner_at_parse_time():
    proc = cli("train", "--learner", "sarsa")
    assert proc.returncode != 0 and "sarsa" in proc.stderr
