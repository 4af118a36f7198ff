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
