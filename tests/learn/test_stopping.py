"""SIGTERM / Ctrl-C during training: the chunk in flight finishes, a checkpoint is written at the
update reached (not only the last periodic one), the summary says why it stopped, and --resume
continues from there. A second signal stops at once."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from magic_mj.learn.stopping import GracefulStop

ROOT = pathlib.Path(__file__).resolve().parents[2]
RECIPE = ('task = "toy-comm"\nmethod = "magic"\n[task_overrides]\nmax_steps = 4\n[policy_overrides]\nhid_size = 8\n'
          '[train]\nlearner = "ppo"\nnum_envs = 4\nrollout_len = 4\ntotal_steps = 160000\nupdates_per_chunk = 1\n'
          'checkpoint_every = 100000\nlog_every = 1\n')  # fmt: skip


def _rows(run: pathlib.Path) -> int:
    try:
        return len((run / "metrics.csv").read_text().splitlines()) - 1
    except FileNotFoundError:
        return 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_a_signal_stops_training_with_a_checkpoint_and_resume_goes_on(tmp_path, sig):
    (tmp_path / "r.toml").write_text(RECIPE)
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "magic_mj.cli", "train", "--no-progress"]
    p = subprocess.Popen([*cmd, "--config", str(tmp_path / "r.toml"), "--out", str(run)], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.time() + 240
    while _rows(run) < 3 and p.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()[1][-2000:]
    p.send_signal(sig)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err[-2000:]
    assert f"{sig.name} received" in err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stopped_by"] == sig.name and summary["stopped_early"]
    assert json.loads(out.splitlines()[-1])["stopped_by"] == sig.name
    stopped_at = summary["updates"]
    assert 3 <= stopped_at < 10000
    # The checkpoint is at the update reached (the periodic one would be at 100,000).
    assert [int(c.name) for c in (run / "checkpoints").iterdir() if c.name.isdigit()] == [stopped_at]
    p = subprocess.run([*cmd, "--out", str(run), "--resume", "--total-steps", str(16 * (stopped_at + 2))], cwd=ROOT,
                       capture_output=True, text=True, timeout=240)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["resumed_from"] == stopped_at and summary["updates"] == stopped_at + 2
    assert summary["stopped_by"] is None


def test_graceful_stop_records_the_first_signal_and_restores_the_handlers():
    before = signal.getsignal(signal.SIGTERM)
    with GracefulStop() as stop:
        assert stop.requested is None
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert stop.requested == "SIGTERM"
        with pytest.raises(KeyboardInterrupt):  # the second signal acts at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
    assert signal.getsignal(signal.SIGTERM) == before
