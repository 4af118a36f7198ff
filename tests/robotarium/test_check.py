"""`magic-mj robotarium-check`: exported episodes run in the Robotarium simulator V2 (initialization
on), and magic_mj's Robotarium counts equal the simulator's own on the same trajectories."""

import numpy as np
import pytest

from magic_mj import cli
from magic_mj.robotarium import check

V2_KEYS = {"robots_outside_boundaries", "robots_too_close", "exceeded_actuator_limits"}


@pytest.fixture(scope="module")
def episode(exported, rps_v2):
    """One recorded episode of the exported policy in the simulator V2, skipping its initialization
    (so that it is short), cut short: its poses and commands."""
    main = check.load_experiment(exported)
    with check._headless():
        return main.run_episode(seed=2, show_figure=False, sim_in_real_time=False, record=True, initialize=False,
                                max_iterations=240, report=False)  # fmt: skip


def test_a_short_exported_episode_runs_in_the_v2_simulator(episode):
    assert set(episode["errors"]) == V2_KEYS
    assert episode["decisions"] >= 1 and episode["iterations"] == len(episode["commands"])
    assert episode["poses"].shape[1:] == (5, 3)
    moved = np.linalg.norm(episode["poses"][-1, :3, :2] - episode["poses"][0, :3, :2], axis=1)
    assert np.all(moved > 0.01)  # the policy drove its robots


def test_magic_mj_counts_equal_the_simulators_on_the_exported_trajectory(episode):
    counts = check.replay_counts(episode["poses"][: len(episode["commands"])], episode["commands"])
    assert counts["magic_mj"] == counts["robotarium"]
    live = {short: episode["errors"][key] for key, short, _ in check.KEYS}
    assert counts["robotarium"] == live  # the replay is what the simulator counted live
    assert (counts["clean_iterations"] == episode["iterations"]) == (
        live["collision"] == 0 == live["boundary"]
    )


def test_magic_mj_counts_equal_the_simulators_when_every_check_fires(rps_v2):
    rng = np.random.default_rng(0)
    t_len, n = 300, 5
    poses = np.zeros((t_len, n, 3))
    poses[0] = np.stack([np.linspace(-1.4, 1.4, n), np.full(n, 0.8), rng.uniform(-np.pi, np.pi, n)], 1)
    cmds = np.stack([rng.uniform(-0.25, 0.25, (t_len, n)), rng.uniform(-4.5, 4.5, (t_len, n))], -1)
    for t in range(1, t_len):  # unicycles wandering over the top boundary, two of them side by side
        p, (v, w) = poses[t - 1], cmds[t - 1].T
        poses[t] = p + 0.033 * np.stack([v * np.cos(p[:, 2]), np.abs(v) * 0.7, w], 1)
    poses[:, 1, :2] = poses[:, 0, :2] + np.linspace(0.05, 0.2, t_len)[:, None] / np.sqrt(2)
    counts = check.replay_counts(poses, cmds)
    assert counts["magic_mj"] == counts["robotarium"]
    assert all(v > 0 for v in counts["robotarium"].values()), counts


def test_mjx_trajectory_counts_are_the_replayed_ones():
    import magic_mj

    env = magic_mj.make("soccer-3v2")
    rng = np.random.default_rng(3)
    t_len = 40
    poses = np.stack([np.stack([rng.uniform(-1.7, 1.7, 5), rng.uniform(-1.1, 1.1, 5), rng.uniform(-3, 3, 5)], 1)
                      for _ in range(t_len)])  # fmt: skip
    poses[:, 1, :2] = poses[:, 0, :2] + 0.05  # a pair in collision at every step
    qpos = np.stack([np.asarray(env.physics.make_state(p.astype(np.float32)).qpos) for p in poses])
    steps = 30  # live control steps: the checks saw the start, then qpos[:28] (qpos[k]: after step k)
    counts = check.trajectory_robotarium_counts(env, qpos[None], np.array([steps]))
    want = check.magic_mj_counts(poses[: steps - 1], np.zeros((steps - 1, 5, 2)))
    assert counts["sim/collision"][0] == want["collision"] >= steps - 1
    assert counts["sim/boundary"][0] == want["boundary"] > 0
    assert counts["sim/clean"][0] == 1  # only the start: a collision in every later step


def test_robotarium_check_compares_from_the_same_starts(exported, rps_v2, monkeypatch):
    """The check's bookkeeping on two simulated episodes (cut short, initialization skipped, to
    keep the suite fast; `robotarium_check` runs full ones with it on): magic_mj plays from the
    very starts the simulator's episodes had, and both sides' rows are there."""
    main = check.load_experiment(exported)
    run_episode = main.run_episode

    def short(**kw):
        return run_episode(**{**kw, "initialize": False, "max_iterations": 60})

    monkeypatch.setattr(
        check, "load_experiment", lambda path: type("M", (), {"run_episode": staticmethod(short)})
    )
    out = check.robotarium_check(exported, 2, own_draws=False)
    rows = out["rows"]
    assert out["episodes"] == 2 == out["started"] and out["task"] == "soccer-3v2" and out["barrier"]
    for name in ("success", "boundary_errors", "collision_errors", "actuator_errors", "steps_taken"):
        assert set(rows[name]) == {"robotarium", "magic_mj"}
    assert rows["steps_taken"]["robotarium"]["mean"] >= 1 and rows["steps_taken"]["magic_mj"]["mean"] >= 1
    assert out["paired"]["episodes"] == 2 and len(out["per_episode"]) == 2
    # The simulator's own trajectories through both checkers: equal counts, episode by episode, and
    # the same totals as the simulator reported live.
    same = out["same_trajectories"]
    assert same["episodes"] == 2 and same["equal_episodes"] == 2
    for key, row in (("boundary", "boundary_errors"), ("collision", "collision_errors")):
        assert same[key]["robotarium"] == same[key]["magic_mj"] == round(rows[row]["robotarium"]["total"])


def test_an_initialization_that_never_ends_is_an_episode_not_started(exported, rps_v2, monkeypatch):
    import rps.robotarium

    step = rps.robotarium.Robotarium.step
    monkeypatch.setattr(check, "INIT_LIMIT", 5)
    res = check.run_simulator(exported, 1, seed=0)
    assert res == [{"seed": 0, "started": False, "init_iterations": 5}]
    assert rps.robotarium.Robotarium.step is step  # the limit is lifted after the check


def test_robotarium_check_without_the_run_is_one_line(exported, tmp_path, capsys):
    folder = tmp_path / "moved"
    folder.mkdir()
    for p in exported.iterdir():
        (folder / p.name).write_bytes(p.read_bytes())
    text = (folder / "experiment_config.py").read_text()
    (folder / "experiment_config.py").write_text(text.replace("'run': '/", "'run': '/nowhere/"))
    rc = cli.main(["robotarium-check", "--export", str(folder), "--episodes", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "pass --run DIR" in err and len(err.splitlines()) == 1


def test_robotarium_check_of_a_folder_that_is_no_export_is_one_line(tmp_path, capsys):
    rc = cli.main(["robotarium-check", "--export", str(tmp_path), "--episodes", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "is not an exported Robotarium experiment" in err and len(err.splitlines()) == 1
