"""eval/table_4_*.py on hand-written multi-task runs (multitask.json + metrics.csv, zeroshot.json):
per-epoch curves, best-of-smoothed values and the epochs fine-tuning takes to reach the
from-scratch result."""

import csv
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def fake_run(d: pathlib.Path, labels, curve, *, meta=None, init_from=None, method="magic", zeroshot=None):
    """A run whose every task logs `curve[e]` steps taken in each of the 5 rounds of epoch e."""
    d.mkdir(parents=True)
    tasks = [{"task": "grid-pp-medium", "label": lb, "overrides": {}} for lb in labels]
    recipe = {"tasks": tasks, "method": method, "meta": meta, "init_from": init_from, "rounds_per_epoch": 5}
    (d / "multitask.json").write_text(json.dumps(recipe))
    with open(d / "metrics.csv", "w", newline="") as f:
        cols = ["update", "env_steps"] + [f"{lb}/steps_taken" for lb in (*labels, "avg")]
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in range(1, 5 * len(curve) + 1):
            w.writerow({"update": r, "env_steps": 1000 * r, **{c: curve[(r - 1) // 5] for c in cols[2:]}})
    if zeroshot is not None:
        (d / "zeroshot.json").write_text(json.dumps(zeroshot))
    return d


def table(name, runs, out):
    p = subprocess.run([sys.executable, f"eval/{name}.py", "--runs", str(runs), "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(out.with_suffix(".json").read_text())


def test_fine_tuning_epochs_to_reach_the_from_scratch_result(tmp_path):
    scratch = [20.0 - 0.2 * e for e in range(30)]  # best smoothed: mean of its last 10 epochs = 15.1
    fine = [15.55 - 0.2 * e for e in range(30)]
    fake_run(tmp_path / "runs" / "scratch", ["n3"], scratch)
    fake_run(tmp_path / "runs" / "ft", ["n3"], fine, init_from="runs/mt")
    got = table("table_4_5", tmp_path / "runs", tmp_path / "t45")
    target = sum(scratch[-10:]) / 10
    assert abs(got["n3/scratch"]["mean"] - target) < 1e-9 and got["n3/scratch"]["best_epochs"] == [30]
    # Fine-tuning's trailing mean: 15.55, 15.45, 15.35, 15.25, 15.15, 15.05: <= 15.1 first at epoch 6.
    assert got["n3/fine-tuning"]["epochs_to_scratch_result"] == [6]
    assert got["n3/fine-tuning"]["thesis"] == [13.15, 0.03, 129]


def test_multitask_and_zeroshot_tables_group_by_method(tmp_path):
    curve = [15.0 - 0.1 * e for e in range(20)]
    zs = {"batches": 100, "episodes": 10, "tasks": {"n3": {"metrics": {"steps_taken": {"mean": 14.0, "se": 0.1,
                                                                                     "curve": [15.0] + [14.0] * 9}}}}}  # fmt: skip
    for s in (0, 1):
        fake_run(tmp_path / "runs" / f"mt{s}", ["n4", "n5"], [c + s for c in curve], zeroshot=zs)
        fake_run(tmp_path / "runs" / f"meta{s}", ["n4", "n5"], curve, meta={"steps": 1000}, zeroshot=zs)
    fake_run(tmp_path / "runs" / "tarmac0", ["n4", "n5"], curve, method="tarmac")
    got = table("table_4_2", tmp_path / "runs", tmp_path / "t42")
    assert set(got) == {"MT-MAGIC", "Meta-MAGIC", "MT-TarMAC-IC3Net"}
    best = sum(curve[-10:]) / 10
    assert (
        abs(got["MT-MAGIC"]["n4"]["mean"] - (best + 0.5)) < 1e-9
        and abs(got["MT-MAGIC"]["n4"]["se"] - 0.5) < 1e-9
    )
    assert got["Meta-MAGIC"]["n5"]["thesis"] == [12.93, 0.04] and got["MT-MAGIC"]["seeds"] == 2
    got = table("table_4_4", tmp_path / "runs", tmp_path / "t44")
    assert (
        got["Meta-MAGIC"]["n3"]["mean"] == 14.0 and "MT-TarMAC-IC3Net" not in got
    )  # it has no zero-shot result
    assert (tmp_path / "t44.png").stat().st_size > 1000
