"""Checkpoints: bit-identical resume after a kill, self-description, and clear errors."""

import csv
import dataclasses
import glob
import json
import os
import shutil

import jax
import numpy as np
import pytest

from magic_mj.learn import checkpoint as C
from magic_mj.learn.train import TrainConfig, config_from_dict, make_train, run_training
from magic_mj.tasks.toy import ToyComm
from tests.learn.toy_policy import ToyPolicy

CONFIG = TrainConfig(
    num_envs=4, rollout_len=8, total_steps=4 * 8 * 6, lr=1e-2, updates_per_chunk=2, checkpoint_every=2
)
TIMING = ("time_s", "env_sps", "agent_sps")


class Killed(Exception):
    """Stands in for SIGKILL: the run stops between updates without any cleanup."""


def _env_policy(max_steps=4, hidden=8):
    env = ToyComm(n_agents=3, max_steps=max_steps)
    return env, ToyPolicy(env.obs_size, env.action_spec, hidden=hidden)


def _rows(run):
    with open(run / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def _final_state(run, config=CONFIG):
    env, policy = _env_policy()
    like = jax.eval_shape(make_train(config, env, policy).init, jax.random.key(0))
    with C.Checkpointer(run / "checkpoints", read_only=True) as ck:
        return ck.restore(like)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """An uninterrupted 6-update run."""
    run = tmp_path_factory.mktemp("ckpt") / "full"
    run_training(CONFIG, *_env_policy(), run, progress=False)
    return run


def _copy(finished, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(finished, dst)
    return dst


def test_resume_after_kill_is_bit_identical(finished, tmp_path):
    run = tmp_path / "killed"

    def kill_at_3(update, row):
        if update == 3:
            raise Killed

    with pytest.raises(Killed):
        run_training(CONFIG, *_env_policy(), run, progress=False, callbacks=[kill_at_3])
    with C.Checkpointer(run / "checkpoints", read_only=True) as ck:
        assert ck.steps() == [2]  # update 3 was never checkpointed
    summary = run_training(CONFIG, *_env_policy(), run, progress=False, resume=True)
    assert summary["resumed_from"] == 2 and summary["updates"] == 6

    (state_a, meta_a), (state_b, meta_b) = _final_state(finished), _final_state(run)
    assert meta_a["update"] == meta_b["update"] == 6
    for a, b in zip(jax.tree.leaves(state_a), jax.tree.leaves(state_b), strict=True):
        if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The log has every update once, with the same numbers as the uninterrupted run.
    assert _rows(run) == _rows(finished)
    assert not glob.glob(str(run / "**" / "*tmp*"), recursive=True)


def test_stop_callback_saves_and_stops(tmp_path):
    summary = run_training(
        CONFIG, *_env_policy(), tmp_path / "r", progress=False, callbacks=[lambda u, row: u >= 1]
    )
    assert summary["stopped_early"] and summary["updates"] == 2  # the chunk in flight completes
    with C.Checkpointer(tmp_path / "r" / "checkpoints", read_only=True) as ck:
        assert ck.steps() == [2]


def test_resume_may_extend_total_steps(finished, tmp_path):
    run = _copy(finished, tmp_path)
    longer = dataclasses.replace(CONFIG, total_steps=CONFIG.total_steps + 2 * CONFIG.steps_per_update)
    summary = run_training(longer, *_env_policy(), run, progress=False, resume=True)
    assert summary["resumed_from"] == 6 and summary["updates"] == 8
    assert [int(float(r["update"])) for r in _rows(run)] == list(range(1, 9))


def test_existing_run_is_not_overwritten(finished):
    before = sorted(p for p in glob.glob(str(finished / "**"), recursive=True))
    with pytest.raises(C.OutputDirError, match="resume=True"):
        run_training(CONFIG, *_env_policy(), finished, progress=False)
    assert sorted(glob.glob(str(finished / "**"), recursive=True)) == before


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(config=dataclasses.replace(CONFIG, lr=5e-3)), "config.lr"),
        (dict(max_steps=5), "env.fields.max_steps"),
        (dict(hidden=16), "policy.fields.hidden"),
    ],
    ids=["lr", "env", "policy"],
)
def test_config_mismatch_is_refused(finished, tmp_path, change, match):
    run = _copy(finished, tmp_path)
    config = change.pop("config", CONFIG)
    with pytest.raises(C.ConfigMismatchError, match=match) as err:
        run_training(config, *_env_policy(**change), run, progress=False, resume=True)
    assert isinstance(err.value, ValueError)


def _garble(path):
    with open(path, "r+b") as f:
        f.write(b"\x00garbage\xff" * 8)


# Orbax's restore leaves an asyncio callback behind when it fails on garbage; harmless here.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("part", ["state-data", "meta", "checksum"])
def test_corrupt_checkpoint_is_reported(finished, tmp_path, part):
    run = _copy(finished, tmp_path)
    ckpt = run / "checkpoints" / "6"
    if part == "state-data":
        for p in glob.glob(str(ckpt / "state" / "**" / "d" / "*"), recursive=True):
            _garble(p)
    elif part == "meta":
        _garble(ckpt / "meta" / "metadata")
    else:  # readable files that don't agree: arrays replaced after the fact
        meta_file = ckpt / "meta" / "metadata"
        meta = json.loads(meta_file.read_text())
        meta["state_crc32"] ^= 1
        meta_file.write_text(json.dumps(meta))
    with pytest.raises(C.CorruptCheckpointError, match="corrupt|unreadable|checksum"):
        run_training(CONFIG, *_env_policy(), run, progress=False, resume=True)


def test_unwritable_output_dir(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(C.OutputDirError, match="not writable"):
        run_training(CONFIG, *_env_policy(), blocker / "run", progress=False)
    assert sorted(os.listdir(tmp_path)) == ["a_file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_output_dir(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(C.OutputDirError):
            run_training(CONFIG, *_env_policy(), ro, progress=False)
        assert os.listdir(ro) == []
    finally:
        ro.chmod(0o700)


def test_atomic_write_leaves_nothing_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    target.write_text("old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(C.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        C.atomic_write_text(target, "new")
    assert os.listdir(tmp_path) == ["summary.json"] and target.read_text() == "old"


def test_stale_temporary_checkpoint_is_ignored_and_removed(finished, tmp_path):
    run = _copy(finished, tmp_path)
    stale = run / "checkpoints" / "8.orbax-checkpoint-tmp-1700000000"
    (stale / "state").mkdir(parents=True)  # what a kill during a save leaves
    with C.Checkpointer(run / "checkpoints") as ck:
        assert ck.latest_step() == 6
    assert not stale.exists()


def test_checkpoint_describes_the_run(finished):
    meta = C.load_meta(finished)
    assert config_from_dict(meta["config"]) == CONFIG
    assert meta["env"]["name"] == "toy-comm" and meta["env"]["fields"]["max_steps"] == 4
    assert meta["policy"]["name"] == "toy-lstm" and meta["policy"]["fields"]["hidden"] == 8
    assert meta["policy"]["class"].endswith("ToyPolicy") and meta["update"] == 6
    # Params load without any template (for eval/render) and agree with the full state.
    state, _ = _final_state(finished)
    raw = C.load_params(finished)
    shaped = C.load_params(finished, like=state.params)
    for a, b, c in zip(
        jax.tree.leaves(raw), jax.tree.leaves(shaped), jax.tree.leaves(state.params), strict=True
    ):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, c)
    with pytest.raises(C.CorruptCheckpointError, match="no checkpoint for update 3"):
        C.load_params(finished, step=3)
