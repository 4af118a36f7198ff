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
    for name in (
        "gpu_bench.py",
        "table_comm_efficiency.py",
        "table_baselines.py",
        "bench_render.py",
        "bench_policies.py",
    ):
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


def _fake_device(tmp_path: pathlib.Path) -> tuple[pathlib.Path, dict]:
    """A copy of eval/ with gpu_setup.sh stubbed, and python3 / nvidia-smi stubs on PATH that log
    their arguments and write what the real commands would (a run folder, an eval JSON)."""
    import shutil
    import stat

    work = tmp_path / "repo"
    shutil.copytree(ROOT / "eval", work / "eval")
    (work / "eval" / "gpu_setup.sh").write_text("echo gpu_setup: stub\n")
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    log = tmp_path / "calls.log"
    stubs = {
        "nvidia-smi": "echo 'NVIDIA H100 80GB HBM3, 81559 MiB, 580.0'\n",
        "python3": f"""echo "$*" >> {log}
prev=""; for a in "$@"; do
  if [ "$prev" = --out ]; then
    case "$*" in
      *" train "*) for s in 0 1 2; do mkdir -p "$a/seed$s/best" "$a/seed$s/candidates/u1" "$a/phase0-x/checkpoints";
                   echo p > "$a/seed$s/best/params.msgpack"; done ;;
      *) echo '{{"success": 0.5}}' > "$a" ;;
    esac
  fi; prev="$a"; done
""",
    }
    for name, body in stubs.items():
        p = bin_ / name
        p.write_text("#!/usr/bin/env bash\n" + body)
        p.chmod(p.stat().st_mode | stat.S_IEXEC)
    import os

    env = {**os.environ, "PATH": f"{bin_}:{os.environ['PATH']}", "OUT": str(tmp_path / "out")}
    return work, env | {"_log": str(log)}


@pytest.mark.parametrize("evaluate", ["1", "0"])
def test_gpu_call_10min_trains_then_evaluates_each_seed(tmp_path, evaluate):
    """The one-call script hands the recipe, seeds and budget to `train`, packs the run without its
    checkpoints, and (unless EVAL=0) evaluates every seed's selected policy on 1,000 episodes."""
    import subprocess
    import tarfile

    work, env = _fake_device(tmp_path)
    log = pathlib.Path(env.pop("_log"))
    env.update(SEEDS="0,2", BUDGET="77", EVAL=evaluate)
    r = subprocess.run(
        ["bash", "eval/gpu_call_10min.sh"], cwd=work, env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr + r.stdout
    calls = log.read_text().splitlines()
    assert "train --config train/soccer-3v2-gpu-10min.toml" in calls[0]
    assert "--seeds 0,2 --time-budget 77" in calls[0]
    out = tmp_path / "out"
    assert (out / "device.txt").read_text().startswith("NVIDIA H100")
    with tarfile.open(out / "run.tgz") as t:
        names = t.getnames()
    assert "gpu10/seed0/best/params.msgpack" in names
    assert not any("checkpoints" in n or "candidates" in n for n in names)
    evals = [c for c in calls[1:] if " eval " in f" {c} "]
    if evaluate == "0":
        assert evals == [] and not list(out.glob("eval-*.json"))
    else:
        assert [c.split("--run ")[1].split()[0].rsplit("/", 2)[-2] for c in evals] == ["seed0", "seed2"]
        assert all("--episodes 1000" in c and "--mode deterministic" in c for c in evals)
        assert json.loads((out / "eval-seed2.json").read_text()) == {"success": 0.5}


def test_gpu_call_eval_evaluates_a_carried_run_and_profiles_on_request(tmp_path):
    import subprocess

    work, env = _fake_device(tmp_path)
    log = pathlib.Path(env.pop("_log"))
    env.update(RUN=".runs/gpu10", SEEDS="1", PROFILE="1", PROFILE_ONLY="physics", PROFILE_VARIANTS="after")
    r = subprocess.run(
        ["bash", "eval/gpu_call_eval.sh"], cwd=work, env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr + r.stdout
    calls = log.read_text().splitlines()
    assert calls[0].startswith("-m magic_mj.cli eval --run .runs/gpu10/seed1/best --episodes 1000")
    assert calls[1].startswith("eval/gpu_profile.py") and "--only physics --variants after" in calls[1]
    env.pop("RUN")
    r = subprocess.run(
        ["bash", "eval/gpu_call_eval.sh"], cwd=work, env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode != 0 and "RUN" in r.stderr
