"""A run whose loss or parameters turn non-finite stops with one line naming the update and keeps
its last finite checkpoint (issue 37, D3); `train` reports the last window's success and the best
so far, not a mean that early empty windows drag down (issue 34, item 4)."""

import csv
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.learn import driver
from magic_mj.learn import train as train_lib
from magic_mj.learn.checkpoint import Checkpointer
from magic_mj.tasks.toy import make_env
from tests.learn.toy_policy import ToyPolicy

CONFIG = train_lib.TrainConfig(
    num_envs=4, rollout_len=4, total_steps=16 * 6, checkpoint_every=2, updates_per_chunk=2
)


def _spoiled(at: int, what: str):
    """make_train whose update spoils its loss (or its parameters) from update `at` on."""
    real = train_lib.make_train

    def make(config, env, policy, **kw):
        fns = real(config, env, policy, **kw)

        def update(state):
            new, m = fns.update(state)
            bad = new.update >= at
            if what == "loss":
                m = {**m, "loss": jnp.where(bad, jnp.nan, m["loss"])}
            else:
                new = new.replace(params=jax.tree.map(lambda p: jnp.where(bad, jnp.inf, p), new.params))
            return new, m

        return fns._replace(update=update)

    return make


def _rows(run):
    with open(run / "metrics.csv") as f:
        return [int(float(r["update"])) for r in csv.DictReader(f)]


@pytest.mark.parametrize("what, at, message, kept", [
    ("loss", 3, "loss is not finite at update 3", [2]),
    ("params", 2, "parameters after update 2 are not finite", []),
])  # fmt: skip
def test_a_non_finite_update_stops_the_run_and_keeps_the_last_finite_checkpoint(tmp_path, monkeypatch, what, at,
                                                                                  message, kept):  # fmt: skip
    monkeypatch.setattr(driver, "make_train", _spoiled(at, what))
    env = make_env("toy-comm")
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    run = tmp_path / "run"
    with pytest.raises(driver.NonFiniteError) as e:
        driver.run_training(CONFIG, env, policy, run, progress=False)
    assert message in str(e.value) and "\n" not in str(e.value)
    ckpt = Checkpointer(run / "checkpoints", read_only=True)
    try:
        assert ckpt.steps() == kept
        for step in kept:
            assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(ckpt.restore_params(step)))
    finally:
        ckpt.close()
    assert max(_rows(run)) < (at if what == "loss" else at + 1)  # no row of a spoiled update
    assert not (run / "summary.json").exists()


def test_first_non_finite_finds_the_first_spoiled_update():
    m = {"loss": np.array([1.0, 2.0, np.inf, np.nan]), "grad_norm": np.array([1.0, np.nan, 1.0, 1.0]),
         "success": np.array([np.nan] * 4)}  # fmt: skip
    assert driver._first_non_finite(m, 4) == (1, "grad_norm")
    assert driver._first_non_finite({"loss": np.ones(3), "success": np.full(3, np.nan)}, 3) is None


def test_the_reported_success_is_the_last_window_and_the_best():
    rows = [{"update": float(u), "success": s} for u, s in
            enumerate([math.nan, 0.0, 0.1, math.nan, 0.95, 0.92, math.nan], start=1)]  # fmt: skip
    won = driver.window_success(rows)
    assert won == {"last": 0.92, "last_update": 6, "best": 0.95, "best_update": 5}
    mean = np.nanmean([r["success"] for r in rows])
    assert won["last"] - mean > 0.3  # what the mean over rows would have said instead
    assert driver.window_success([{"update": 1.0, "success": math.nan}])["last"] is None


def test_train_reports_the_last_windows_success(tmp_path, monkeypatch, capsys):
    env = make_env("toy-comm")
    policy = ToyPolicy(env.obs_size, env.action_spec, hidden=8)
    summary = driver.run_training(CONFIG, env, policy, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "metrics.csv") as f:
        successes = [float(r["success"]) for r in csv.DictReader(f)]
    finite = [s for s in successes if math.isfinite(s)]
    assert summary["success"]["last"] == pytest.approx(finite[-1])
    assert summary["success"]["best"] == pytest.approx(max(finite))
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["success"] == summary["success"]

    # what `magic-mj train` prints: that success, and the best; the run directory locked meanwhile
    from magic_mj import cli, rundir

    def fake(config, env, policy, out, **kw):
        assert (out / rundir.LOCK_NAME).read_text().strip() == str(os.getpid())
        return {**summary, "success": {"last": 0.92, "best": 0.95}, "final": {"success": 0.51}}

    monkeypatch.setattr(train_lib, "run_training", fake)
    args = ["train", "--task", "toy-comm", "--num-envs", "4", "--rollout-len", "4", "--total-steps", "64",
            "--no-progress", "--out", str(tmp_path / "cli")]  # fmt: skip
    capsys.readouterr()
    assert cli.main(args) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["success"] == 0.92 and printed["success_best"] == 0.95
    assert not (tmp_path / "cli" / rundir.LOCK_NAME).exists()  # released when the run ends
