"""`magic-mj select-checkpoint`: every kept checkpoint is evaluated on validation episodes by one
compiled program, the best is exported as a loadable policy, and bad requests are one clear line."""

import json

import jax
import numpy as np
import pytest

from magic_mj import acting, runs, selection
from tests.cli_util import main_in_process


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """MAGIC on toy-comm, 6 updates, a checkpoint after each (all kept)."""
    from magic_mj import cli as cli_lib

    d = tmp_path_factory.mktemp("sel") / "run"
    rc = cli_lib.main(["train", "--task", "toy-comm", "--num-envs", "4", "--rollout-len", "4", "--total-steps", "96",
                       "--policy-override", "hid_size=8", "--train-override", "checkpoint_every=1", "keep_checkpoints=20",
                       "updates_per_chunk=1", "lr=0.05", "--out", str(d), "--no-progress"])  # fmt: skip
    assert rc == 0
    return d


@pytest.fixture(scope="module")
def selected(run_dir):
    return selection.select_checkpoint(run_dir, episodes=16, batch=8, metric="return", progress=False)


def test_every_checkpoint_is_evaluated_and_the_best_is_chosen(run_dir, selected):
    rows = selected["checkpoints"]
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert all(b["env_steps"] > a["env_steps"] for a, b in zip(rows, rows[1:], strict=False))
    returns = [r["return"] for r in rows]
    assert len(set(returns)) > 1, "the checkpoints' validation returns should differ (lr 0.05)"
    best = selected["selected"]
    assert best["return"] == max(returns)
    assert best["update"] == max(
        r["update"] for r in rows if r["return"] == best["return"]
    )  # ties: the later one
    for name in ("selection.json", "selection.csv", "selection.png", "recipe.json", "params.msgpack"):
        assert (run_dir / "best" / name).is_file(), name
    assert (
        json.loads((run_dir / "best" / "selection.json").read_text())["selected"]["update"] == best["update"]
    )
    assert (run_dir / "best" / "selection.csv").read_text().count("\n") == 1 + len(rows)


def test_the_exported_policy_is_the_checkpoint_and_scores_what_selection_measured(run_dir, selected):
    """The compiled-once runner (parameters as an argument) and the ordinary run_episodes (an actor
    closing over them) give the same validation figures; the export holds that checkpoint's
    parameters."""
    best = selected["selected"]
    exported = runs.load_run(run_dir / "best")
    chosen = runs.load_run(run_dir, step=int(best["update"]))
    for a, b in zip(jax.tree.leaves(exported.params), jax.tree.leaves(chosen.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    actor = acting.policy_actor(exported.policy, exported.params, exported.env, deterministic=True)
    res = acting.run_episodes(exported.env, actor, 16, batch=8, seed=selection.VALIDATION_SEED)
    assert float(res.metrics["return"].mean()) == pytest.approx(best["return"], rel=1e-5, abs=1e-6)
    assert float(res.metrics["success"].mean()) == best["success"]
    # The validation seed is not eval's: the same policy on eval's episodes gives other episodes.
    other = acting.run_episodes(exported.env, actor, 16, batch=8, seed=1000)
    assert not np.array_equal(other.metrics["return"], res.metrics["return"])


def test_stride_keeps_the_newest_and_the_cli_prints_the_choice(run_dir, tmp_path, capsys):
    rc, out, err = main_in_process(capsys, "select-checkpoint", "--run", run_dir, "--episodes", 4, "--batch", 4,
                                   "--stride", 4, "--out", tmp_path / "b", "--no-progress")  # fmt: skip
    assert rc == 0, err
    line = json.loads(out.strip().splitlines()[-1])
    assert line["checkpoints"] == 2 and line["update"] in (2, 6) and line["out"] == str(tmp_path / "b")
    rows = json.loads((tmp_path / "b" / "selection.json").read_text())["checkpoints"]
    assert [int(r["update"]) for r in rows] == [2, 6]


@pytest.mark.parametrize(
    "extra, message",
    [
        (("--min-feasible", "0.9"), "no Robotarium feasibility checks"),
        (("--stride", "0"), "stride must be an integer >= 1"),
        (("--episodes", "0"), "n_episodes must be an integer >= 1"),
    ],
)
def test_bad_requests_are_one_line(run_dir, tmp_path, capsys, extra, message):
    rc, _, err = main_in_process(capsys, "select-checkpoint", "--run", run_dir, "--out", tmp_path / "b",
                                 "--no-progress", "--episodes", 2, *extra)  # fmt: skip
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_an_exported_policy_has_nothing_to_select(run_dir, selected, capsys):
    rc, _, err = main_in_process(capsys, "select-checkpoint", "--run", run_dir / "best", "--no-progress")
    assert rc == 2 and "has no checkpoints to select from" in err, err


def test_the_docs_figure_script_plots_a_selection(run_dir, selected, tmp_path):
    import subprocess
    import sys

    from tests.cli_util import ROOT

    out = tmp_path / "sel.png"
    p = subprocess.run([sys.executable, "docs/results/soccer_selection.py", str(out), f"toy={run_dir / 'best'}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    assert out.stat().st_size > 1000
