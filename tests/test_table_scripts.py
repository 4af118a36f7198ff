"""eval/table_pp.py (Table 3.1) and eval/table_tj.py (Table 3.2) on hand-made runs: the best
10-row-smoothed value per run, mean +- standard error over seeds, the thesis's number beside it."""

import json
import math
import pathlib
import subprocess
import sys

from tests.cli_util import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]


def fake_run(d: pathlib.Path, task: str, method: str, column: str, values: list[float]) -> None:
    d.mkdir(parents=True)
    (d / "recipe.json").write_text(json.dumps({"task": task, "method": method}))
    lines = [f"update,env_steps,time_s,{column}"]
    lines += [f"{10 * (i + 1)},{1000 * (i + 1)},{i + 1},{v}" for i, v in enumerate(values)]
    (d / "metrics.csv").write_text("\n".join(lines) + "\n")


def run_script(name: str, runs: pathlib.Path, out: pathlib.Path) -> dict:
    p = subprocess.run([sys.executable, "-m", f"eval.{name}", "--runs", str(runs), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    assert out.with_suffix(".md").is_file() and out.with_suffix(".png").stat().st_size > 1000
    return json.loads(out.with_suffix(".json").read_text())


def test_table_3_1_takes_each_seeds_best_smoothed_steps(tmp_path):
    # Seed 0 falls from 40 to 13, seed 1 to 14; a 10-row trailing mean ends at the last ten rows' mean.
    fake_run(tmp_path / "runs/s0", "grid-pp-medium", "magic", "steps_taken", [40.0] * 5 + [13.0] * 10)
    fake_run(tmp_path / "runs/s1", "grid-pp-medium", "magic", "steps_taken", [40.0] * 5 + [14.0] * 12)
    fake_run(tmp_path / "runs/tj", "grid-tj-easy", "magic", "success", [0.5] * 3)  # not a pp run: skipped
    row = run_script("table_pp", tmp_path / "runs", tmp_path / "out/t31")["grid-pp-medium/magic"]
    assert row["seeds"] == 2 and sorted(row["best_steps_taken"]) == [13.0, 14.0]
    assert math.isclose(row["mean"], 13.5) and math.isclose(row["se"], 0.5)
    assert row["thesis"] == [12.72, 0.03] and row["env_steps"] == 17000
    # Runs of different lengths: each one's length and where its best was reached.
    by_run = dict(
        zip(row["runs"], zip(row["env_steps_per_run"], row["best_at_env_steps"], strict=True), strict=True)
    )
    assert by_run == {"s0": (15000, 15000), "s1": (17000, 15000)}
    assert "| 1.5e+04-1.7e+04 |" in (tmp_path / "out/t31.md").read_text()


def test_table_3_2_reports_success_beside_the_thesis(tmp_path):
    fake_run(tmp_path / "runs/s0", "grid-tj-easy", "magic", "success", [0.2] * 5 + [0.9] * 10)
    row = run_script("table_tj", tmp_path / "runs", tmp_path / "out/t32")["grid-tj-easy/magic"]
    assert math.isclose(row["best_success_pct"][0], 90.0) and row["thesis"] == [99.9, 0.1]
    # The smoothed curve first comes within 1% of its best at the 15th row (update 150 = 15 epochs).
    assert row["epochs_to_converge"] == [15.0]


def test_robotarium_table_from_the_committed_checks(tmp_path):
    """eval/robotarium_table.py over the committed robotarium-check results: one row per policy and
    barrier setting, and the same-trajectory agreement it reports is the files' own."""
    src = ROOT / "docs/results/robotarium"
    p = subprocess.run([sys.executable, "-m", "eval.robotarium_table", "--results", str(src), "--out", str(tmp_path / "t")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [ln for ln in (tmp_path / "t.md").read_text().splitlines()[2:] if ln.startswith("|")]
    files = sorted(src.glob("*-barrier-*.json"))
    assert len(rows) == len(files) >= 4
    for f in files:
        same = json.loads(f.read_text())["same_trajectories"]
        assert same["equal_episodes"] == same["episodes"] == 100
    p = subprocess.run([sys.executable, "-m", "eval.robotarium_table", "--results", str(tmp_path), "--out", str(tmp_path / "u")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode != 0 and "no robotarium-check results" in p.stderr


def test_baselines_table_from_the_committed_evaluations(tmp_path):
    """eval/table_baselines.py over the committed random/scripted evaluations: one row per file,
    success and steps as the files say, written atomically as .md and .csv."""
    import csv

    src = ROOT / "docs/results/baselines"
    p = subprocess.run([sys.executable, "-m", "eval.table_baselines", "--dir", str(src), "--out", str(tmp_path / "b")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    files = sorted(f for f in src.glob("*.json") if not f.name.endswith("_marl_eval.json"))
    rows = list(csv.DictReader((tmp_path / "b.csv").open()))
    assert len(rows) == len(files) >= 6
    soccer = next(r for r in rows if r["task"] == "soccer-3v2" and r["policy"] == "scripted")
    want = json.loads((src / "soccer-3v2-scripted.json").read_text())
    got = float(soccer["success"])
    assert any(math.isclose(got, v["success"]["mean"]) for v in want["results"].values())
    assert "| soccer-3v2 | scripted |" in (tmp_path / "b.md").read_text()


def test_comm_efficiency_table_evaluates_runs_with_and_without_links(tmp_path):
    """eval/table_comm_efficiency.py on a tiny trained toy-comm run: both evaluations run, the
    blocked one with no links, and the table's improvement is their difference."""
    run = tmp_path / "runs/magic-s0"
    recipe = tmp_path / "r.toml"
    recipe.write_text('task = "toy-comm"\nmethod = "magic"\n[task_overrides]\nmax_steps = 4\n[policy_overrides]\n'
                      'hid_size = 8\n[train]\nlearner = "ppo"\nnum_envs = 4\nrollout_len = 4\ntotal_steps = 32\n')  # fmt: skip
    p = cli("train", "--config", recipe, "--out", run, "--no-progress")
    assert p.returncode == 0, p.stderr[-2000:]
    out = tmp_path / "out/t34"
    p = subprocess.run([sys.executable, "-m", "eval.table_comm_efficiency", "--runs", str(tmp_path / "runs"),
                        "--episodes", "8", "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    data = json.loads(out.with_suffix(".json").read_text())
    (row,) = data["runs"]
    assert row["method"] == "magic" and row["env_steps"] == 32
    assert 0 < row["density"] <= 1 and 1 <= row["steps"] <= 4 and 1 <= row["steps_blocked"] <= 4
    assert math.isclose(row["improvement"], row["steps_blocked"] - row["steps"])
    assert (
        out.with_suffix(".png").stat().st_size > 1000
        and "| magic | 1 |" in out.with_suffix(".md").read_text()
    )
