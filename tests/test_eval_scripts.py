"""eval/ scripts: importable as a package (no sys.path edits), and gpu_bench.py fails loudly."""

import dataclasses
import json
import pathlib

import pytest

from magic_mj import bench

ROOT = pathlib.Path(__file__).resolve().parents[1]


def fake_result(scene, fidelity, batch, steps, physics_only=False, cpu_steps=0):
    if scene == "pursuit-10":
        raise RuntimeError("out of memory")
    return bench.BenchResult(device="cpu:cpu", scene=scene, fidelity=fidelity, batch=batch, steps=steps,
                             n_substeps=4, mode="physics" if physics_only else "task", compile_s=0.1,
                             control_steps_per_s=1.0, physics_steps_per_s=4.0, env_steps_per_s=None,
                             agent_steps_per_s=None, cpu_mujoco_control_steps_per_s=1.0, nv=3, ncon=1)  # fmt: skip


@pytest.mark.parametrize("only, rc", [("0,1", 0), ("0,4", 1)])
def test_gpu_bench_exits_nonzero_when_a_row_fails(tmp_path, monkeypatch, capsys, only, rc):
    from eval import gpu_bench

    monkeypatch.setattr(bench, "run", fake_result)
    out = tmp_path / "b.jsonl"
    assert gpu_bench.main(["--out", str(out), "--only", only, "--batch", "2"]) == rc
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["batch"] for r in rows] == [2, 2] and ("error" in rows[1]) == (rc == 1)
    assert dataclasses.is_dataclass(bench.BenchResult)


def test_eval_scripts_import_magic_mj_without_sys_path_edits():
    for name in ("gpu_bench.py", "table_comm_efficiency.py", "table_baselines.py", "bench_render.py", "bench_policies.py"):
        assert "sys.path" not in (ROOT / "eval" / name).read_text(), name
    from eval import table_comm_efficiency  # the shared helpers come from magic_mj.results

    assert table_comm_efficiency.mean_se([1.0, 3.0]) == (2.0, 1.0)


def test_soccer_curves_plots_labelled_runs_and_refuses_a_shared_label(tmp_path):
    import subprocess
    import sys

    cols = "update,env_steps,success,control_steps,feas/any_steps"
    for name, succ in (("a", 0.1), ("b", 0.5)):
        run = tmp_path / name / "run"
        run.mkdir(parents=True)
        rows = [f"{u},{2048 * u},{succ if u > 1 else 'nan'},512,{u % 2}" for u in range(1, 13)]
        (run / "metrics.csv").write_text("\n".join([cols, *rows]) + "\n")

    def plot(*runs):
        return subprocess.run([sys.executable, "docs/results/soccer_curves.py", str(tmp_path / "c.png"), *runs],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip

    p = plot(f"old={tmp_path / 'a' / 'run'}", f"new={tmp_path / 'b' / 'run'}")
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "c.png").stat().st_size > 1000
    import importlib.util

    spec = importlib.util.spec_from_file_location("soccer_curves", ROOT / "docs/results/soccer_curves.py")
    soccer_curves = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soccer_curves)  # importing it draws nothing
    steps, success, feasible = soccer_curves.curves(tmp_path / "b" / "run")
    assert steps[0] == pytest.approx(2.048) and success[-1] == pytest.approx(0.5)
    assert feasible[-1] == pytest.approx(1 - 0.5 / 512, abs=1e-3)  # 1 failing step in every other update
    p = plot(str(tmp_path / "a" / "run"), str(tmp_path / "b" / "run"))  # both folders are named "run"
    assert p.returncode == 1 and "share a label" in p.stderr
    # a run in two phases (b fine-tuned from a): b's env steps continue from a's last
    steps, success, _, starts = soccer_curves.chained([tmp_path / "a" / "run", tmp_path / "b" / "run"])
    assert starts == [pytest.approx(12 * 2.048)] and steps[12] == pytest.approx(13 * 2.048)
    assert success[11] == pytest.approx(0.1) and success[-1] == pytest.approx(0.5)
    p = plot(f"two-phase={tmp_path / 'a' / 'run'}+{tmp_path / 'b' / 'run'}")
    assert p.returncode == 0, p.stderr[-2000:]
    # long runs are committed with their metrics gzipped: the same curves
    import gzip

    csv_b = tmp_path / "b" / "run" / "metrics.csv"
    before = soccer_curves.curves(csv_b.parent)
    with gzip.open(csv_b.with_suffix(".csv.gz"), "wt") as f:
        f.write(csv_b.read_text())
    csv_b.unlink()
    assert repr(soccer_curves.curves(csv_b.parent)) == repr(before) and len(before[0]) == 12  # nan != nan
    p = plot(f"x={tmp_path / 'a' / 'run'}+{tmp_path / 'nope'}")
    assert p.returncode == 1 and "no metrics.csv" in p.stderr


def test_gpu_profile_writes_each_row_and_fails_loudly(tmp_path, monkeypatch):
    from eval import gpu_profile

    calls = []

    def fake(variant, batch):
        calls.append((variant, batch))
        if variant == "before":
            raise RuntimeError("out of memory")
        return {"ms_per_env_step": 1.0}

    monkeypatch.setattr(gpu_profile, "STAGES", {**gpu_profile.STAGES, "rollout": fake})
    out = tmp_path / "p.jsonl"
    assert gpu_profile.main(["--out", str(out), "--only", "rollout", "--batch", "2"]) == 1
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == len(calls) == sum(stage == "rollout" for stage, _, _ in gpu_profile.PLAN)
    assert all(r["batch"] == 2 and ("error" in r) == (r["variant"] == "before") for r in rows)
    with pytest.raises(SystemExit):
        gpu_profile.main(["--only", "nonsense"])


def test_gpu_profile_physics_row_on_the_cpu(tmp_path, monkeypatch):
    """One real row: the physics-only bench of the 'after' solver runs and reports a rate."""
    from eval import gpu_profile

    out = tmp_path / "p.jsonl"
    monkeypatch.setattr(gpu_profile, "PLAN", [("physics", "after", 2)])
    assert gpu_profile.main(["--out", str(out)]) == 0
    row = json.loads(out.read_text())
    assert row["stage"] == "physics" and row["control_steps_per_s"] > 0 and "error" not in row
