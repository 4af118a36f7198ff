"""`magic-mj export-robotarium`: the shipped demo policy becomes a folder that runs on the Robotarium
with numpy, matplotlib and the simulator only; bad input gets one clear line and exit status 2."""

import ast
import json
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from magic_mj import cli, runs
from magic_mj.robotarium import export

ALLOWED_IMPORTS = {"numpy", "scipy", "matplotlib", "cvxopt", "rps", "json", "os", "sys", "math", "dataclasses",
                   "__future__", "barrier", "numpy_policy", "world"}  # fmt: skip


def test_export_of_the_demo_policy_writes_the_experiment(exported):
    names = {p.name for p in exported.iterdir()}
    assert {"main.py", "numpy_policy.py", "world.py", "barrier.py", "config.json", "weights.npz", "README.md", "policy"} <= names
    config = json.loads((exported / "config.json").read_text())
    assert config["task"]["name"] == "soccer-3v2" and config["policy"]["method"] == "magic"
    assert config["task"]["n_robots"] == 5 and len(config["action"]["table"]) == 9
    assert config["task"]["ball"]["walls"]  # the ball's walls came from the MuJoCo scene
    with np.load(exported / "weights.npz") as w:
        assert "lstm_cell/kernel_ih" in w.files and w["obs_encoder/kernel"].shape == (66, 128)
    assert (exported / "policy" / "recipe.json").is_file() and (exported / "policy" / "params.msgpack").is_file()


def test_exported_folder_imports_only_the_robotarium_stack(exported):
    for path in exported.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""]
            else:
                continue
            for m in mods:
                assert m.split(".")[0] in ALLOWED_IMPORTS, f"{path.name} imports {m}"


BLOCKER = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('jax', 'jaxlib', 'mujoco', 'magic_mj', 'flax', 'optax'):
            raise ImportError('blocked in this test: ' + name)
sys.meta_path.insert(0, Block())
import matplotlib; matplotlib.use('Agg')
sys.path.insert(0, '.')
import json, main
r = main.run_episode(show_figure=True, sim_in_real_time=False)  # falls back to no figure on matplotlib >= 3.6
print(json.dumps({k: v for k, v in r.items() if k not in ('poses', 'commands')}))
"""


def test_exported_episode_runs_without_magic_mj_jax_or_mujoco(exported, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(exported, folder, ignore=shutil.ignore_patterns("policy", "__pycache__"))
    proc = subprocess.run([sys.executable, "-c", BLOCKER], cwd=folder, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["iterations"] >= 3 and result["decisions"] >= 1
    assert result["outcome"] in ("goal", "possession_lost", "stuck", "own_goal", "none")
    assert "DEBUG OUTPUT" in proc.stdout  # call_at_scripts_end ran


def _run_copy(tmp_path, **recipe_changes):
    run = tmp_path / "run"
    shutil.copytree(runs.pretrained_dir(), run)
    recipe = json.loads((run / "recipe.json").read_text())
    recipe.update(recipe_changes)
    (run / "recipe.json").write_text(json.dumps(recipe))
    return run


@pytest.mark.parametrize(
    "change, message",
    [
        ("no_checkpoint", "has no checkpoint yet"),
        ("method", "method 'qmix' cannot be exported"),
        ("team", "needs 22 robots; the Robotarium runs at most 20"),
        ("grid", "has no robots to put on the Robotarium"),
    ],
)
def test_bad_exports_get_one_clear_line(tmp_path, capsys, change, message):
    if change == "no_checkpoint":
        run = _run_copy(tmp_path)
        (run / "params.msgpack").unlink()
    else:
        run = _run_copy(tmp_path, **{"method": {"method": "qmix"}, "team": {"task": "soccer-12v10"},
                                     "grid": {"task": "grid-pp-medium"}}[change])  # fmt: skip
    rc = cli.main(["export-robotarium", "--run", str(run), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out" / "main.py").exists()


def test_robots_needed_counts_every_robot():
    assert export.robots_needed("soccer-3v2") == 5
    assert export.robots_needed("pursuit-evade-7") == 8
    assert export.robots_needed("pursuit-10") == 10
    assert export.robots_needed("grid-pp-easy") is None


def test_template_is_what_the_export_writes(exported):
    here = pathlib.Path(export.__file__).parent
    assert (exported / "main.py").read_text() == (here / "template" / "main.py").read_text()
    assert (exported / "world.py").read_text() == (here / "world.py").read_text()


@pytest.mark.parametrize("cmd, flag", [("export-robotarium", "--barrier"), ("robotarium-check", "--episodes")])
def test_robotarium_commands_have_help(cmd, flag, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([cmd, "--help"])
    assert e.value.code == 0 and flag in capsys.readouterr().out
