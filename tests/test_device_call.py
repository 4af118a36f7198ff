"""The device kit and the one device call, on the CPU: `eval/gpu_call_all.sh` with DRY_RUN=1 runs
every stage at tiny sizes (so a broken stage shows here, not on the device), fails loudly, and
packs what the device would bring back; `eval/device_kit.sh` lists the wheels and checks the size."""

import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import tarfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def call(tmp_path, timeout=900, **env):
    out, runs = tmp_path / "out", tmp_path / "runs"
    full = {**os.environ, "DRY_RUN": "1", "PY": sys.executable, "OUT": str(out), "RUNS_DIR": str(runs), **env}
    # A session of its own, so that a timeout ends the script's background runs too.
    p = subprocess.Popen(["bash", "eval/gpu_call_all.sh"], cwd=ROOT, env=full, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True)  # fmt: skip
    try:
        text = p.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        raise
    return p.returncode, text, out


def check_call(rc, text, out, runs):
    """Every stage and the named runs passed, and what comes back is packed within the limits."""
    assert rc == 0, text[-4000:]
    status = (out / "status.txt").read_text()
    for line in ("bench", "policies", "render", "eval-soccer-magic", "video-soccer-magic", "export-soccer-magic",
                 *(f"train-{r}" for r in runs), *(f"export-{r}" for r in runs)):  # fmt: skip
        assert f"\n{line} rc=0 " in f"\n{status}", status
    assert "all stages passed" in status
    # What the device may bring back: at most 8 files, each at most 16 MiB, no deeper folders.
    files = sorted(f.name for f in out.iterdir())
    grid = ["policies-grid.tgz"] if any(r.startswith(("pp-", "tj-")) for r in runs) else []
    assert files == sorted(
        ["bench.tgz", "log.txt", *grid, "policies-robot.tgz", "runs.tgz", "status.txt", "videos.tgz"]
    )
    assert all(f.stat().st_size <= 16 * 2**20 for f in out.iterdir())
    with tarfile.open(out / "bench.tgz") as t:
        rows = [json.loads(line) for line in t.extractfile("./bench.jsonl").read().decode().splitlines()]
        assert rows and rows[0]["control_steps_per_s"] > 0 and rows[0]["cpu_mujoco_control_steps_per_s"] > 0
        render = json.loads(t.extractfile("./render.json").read())
        assert render["results"] and render["results"][0]["frames"] == 2
    with tarfile.open(out / "runs.tgz") as t:
        names = t.getnames()
        ev = json.loads(t.extractfile("runs/eval-soccer-magic.json").read())
    assert "runs/soccer-magic/metrics.csv" in names and not any("checkpoints" in n for n in names)
    assert ev["results"]["stochastic"]["episodes"] == 4
    with tarfile.open(out / "policies-robot.tgz") as t:
        assert "exports/soccer-magic/params.msgpack" in t.getnames()
    with tarfile.open(out / "videos.tgz") as t:
        assert any(n.endswith("soccer-magic.gif") and t.getmember(n).size > 0 for n in t.getnames())


def test_dry_run_runs_every_stage_and_packs_what_comes_back(tmp_path):
    """Every stage, with one robot-task run (MJX: train, eval, video, export). (A grid run trains
    through the same `launch` in the slow test below, and through eval/gpu_call_long.sh in
    test_long_call_... here; it adds ~100 s of compiles to the default suite.)"""
    runs = ("soccer-magic",)
    check_call(*call(tmp_path, ONLY=" ".join(runs)), runs)


@pytest.mark.slow
def test_dry_run_of_the_default_runs(tmp_path):
    """The call as it runs by default in a dry run: a robot task, grid predator-prey and traffic junction."""
    check_call(*call(tmp_path), ("soccer-magic", "pp-magic-s0", "tj-easy-magic-s0"))


def test_a_failed_stage_is_loud_and_fails_the_call(tmp_path):
    rc, text, out = call(tmp_path, timeout=120, STAGES="bench", BENCH_ONLY="99")
    assert rc == 1
    assert "!!! FAILED: bench" in text
    assert "FAILED: bench" in (out / "status.txt").read_text().splitlines()[-1]
    assert (out / "bench.tgz").is_file()  # packed even though the stage failed


KIT_MIB = 25
"""What eval/device_kit.sh builds (.whl and .gl), rounded up."""


def kit(**env):
    return subprocess.run(["bash", "eval/device_kit.sh"], cwd=ROOT, env={**os.environ, **env}, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def test_device_kit_lists_what_the_device_lacks_and_checks_the_carried_size():
    p = kit(LIST_ONLY="1", PY=sys.executable)
    assert p.returncode == 0, p.stderr
    wheels = p.stdout.split()
    assert "mujoco-mjx==3.17.0" in wheels and "mujoco==4.0.1" in wheels
    # The device runs its own jax 0.11 (with its CUDA plugin) and numpy; ffmpeg's 68 MB wheel cannot travel.
    assert not any(w.split("==")[0] in ("jax", "jaxlib", "numpy", "imageio-ffmpeg") for w in wheels)
    assert "skip imageio-ffmpeg" in p.stderr
    p = kit(SIZE_ONLY="1", PY=sys.executable)
    assert p.returncode == 0 and "of the 64 MiB limit" in p.stdout, p.stderr
    # The tree travels with every call beside the kit (.whl and .gl: 23.9 MiB, 2026-12-18), so
    # committed results must leave it room: packed checkpoints once pushed a call over the limit.
    tree_mib = float(re.search(r"tree ([0-9.]+)", p.stdout).group(1))
    assert tree_mib <= 64 - KIT_MIB, (
        f"the tracked tree is {tree_mib} MiB: a device call carrying the kit would exceed 64 MiB"
    )
    p = kit(SIZE_ONLY="1", LIMIT_MIB="1", PY=sys.executable)
    assert p.returncode == 1 and "FAILED" in p.stderr and "over the 1 MiB limit" in p.stderr


def long_call(tmp_path, **env):
    # RESUME_DIR defaults to an empty folder: the checkout's own .device/resume/ may hold real
    # packed runs from an earlier device call, which a first call would otherwise unpack.
    (tmp_path / "no-resume").mkdir(exist_ok=True)
    full = {**os.environ, "DRY_RUN": "1", "PY": sys.executable, "OUT": str(tmp_path / "out"),
            "RUNS_DIR": str(tmp_path / "runs"), "RESUME_DIR": str(tmp_path / "no-resume"), **env}  # fmt: skip
    p = subprocess.run(["bash", "eval/gpu_call_long.sh"], cwd=ROOT, env=full, capture_output=True, text=True,
                       timeout=600, start_new_session=True)  # fmt: skip
    return p.returncode, p.stdout + p.stderr


def test_long_call_trains_resumes_on_the_next_call_and_packs_each_run(tmp_path):
    """eval/gpu_call_long.sh: a second call resumes the first's run (on a fresh machine, from the
    packed run of the first call) and every run comes back with its newest checkpoint only."""
    rc, text = long_call(tmp_path, RUNS="t31-s0", TB="600")
    assert rc == 0 and "FAILED" not in text, text[-3000:]
    first = tmp_path / "out" / "run-t31-s0.tgz"
    with tarfile.open(first) as t:
        names = t.getnames()
    assert "t31-s0/metrics.csv" in names and "t31-s0.log" in names
    assert (
        len({n.split("/")[2] for n in names if n.startswith("t31-s0/checkpoints/") and n.count("/") > 2}) == 1
    )
    # A fresh machine: no runs dir, the first call's packed run carried in .device/resume/.
    resume = tmp_path / "repo-resume"
    resume.mkdir()
    (resume / first.name).write_bytes(first.read_bytes())
    out2 = tmp_path / "out2"
    rc, text = long_call(tmp_path, RUNS="t31-s0", TB="600", RUNS_DIR=str(tmp_path / "runs2"), OUT=str(out2),
                         RESUME_DIR=str(resume))  # fmt: skip
    assert rc == 0 and "FAILED" not in text, text[-3000:]
    assert "unpacked: t31-s0" in text
    with tarfile.open(out2 / "run-t31-s0.tgz") as t:
        rows = t.extractfile("t31-s0/metrics.csv").read().decode().splitlines()
        log = t.extractfile("t31-s0.log").read().decode()
    assert float(rows[-1].split(",")[1]) >= 128  # resumed to the higher step target (64 -> 128 env steps)
    assert log.count("exit 0 (t31-s0)") == 2
