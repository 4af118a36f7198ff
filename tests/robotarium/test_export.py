"""`magic-mj export-robotarium`: the shipped barrier policy becomes the flat set of files the
Robotarium takes, which runs in the simulator V2 with numpy, matplotlib and the simulator only; bad
input gets one clear line and exit status 2."""

import ast
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from magic_mj import cli, runs
from magic_mj.robotarium import export

ALLOWED_IMPORTS = {"numpy", "scipy", "matplotlib", "cvxopt", "rps", "json", "os", "sys", "math", "dataclasses",
                   "__future__", "argparse", "random", "itertools", "barrier", "numpy_policy", "world", "experiment_config"}  # fmt: skip
ORIGIN = pathlib.Path(__file__).resolve().parents[2].parent / "shared" / "robotarium-v2" / "ORIGIN.md"


def accepted_types() -> set[str]:
    """The file types the testbed accepts, as ../shared/robotarium-v2/ORIGIN.md lists them."""
    if not ORIGIN.is_file():
        pytest.skip(f"no {ORIGIN}")
    text = " ".join(ORIGIN.read_text().split())
    listed = re.search(r"flat set of files \(no folders\) of types ([^;]+);", text)
    assert listed, "ORIGIN.md no longer lists the accepted types where this test reads them"
    return set(re.findall(r"\.\w+", listed[1]))


def test_export_is_flat_and_of_accepted_types_only(exported):
    types = accepted_types()
    assert types == set(export.UPLOAD_TYPES)
    entries = list(exported.iterdir())
    assert all(p.is_file() for p in entries), [p.name for p in entries if not p.is_file()]
    assert sorted(p.name for p in entries) == sorted(export.EXPORT_FILES)
    for p in entries:
        assert p.suffix in types, p.name


def test_export_of_the_demo_policy_writes_the_experiment(exported):
    config = export.load_config(exported)
    assert config["task"]["name"] == "soccer-3v2" and config["policy"]["method"] == "magic"
    assert config["task"]["n_robots"] == 5 and len(config["action"]["table"]) == 9
    assert config["task"]["ball"]["walls"]  # the ball's walls came from the MuJoCo scene
    assert (
        config["run"]["barrier"]["enabled"] and config["run"]["barrier"]["trained_with"]
    )  # the recipe's safety_filter=cbf
    assert config["task"]["soccer"]["start_spacing"] == export.EXPORT_START_SPACING
    flat = np.load(exported / "weights.npy")
    layout = {name: (tuple(shape), start) for name, shape, start in config["weights"]}
    assert flat.dtype == np.float32 and flat.size == sum(int(np.prod(s)) for s, _ in layout.values())
    shape, start = layout["obs_encoder/kernel"]
    assert shape == (66, 128) and "lstm_cell/kernel_ih" in layout
    params = runs.load_run(runs.pretrained_dir("soccer-3v2-magic-cbf")).params
    assert np.array_equal(
        flat[start : start + 66 * 128].reshape(shape), np.asarray(params["obs_encoder"]["kernel"])
    )
    assert (
        pathlib.Path(config["source"]["run"]).resolve()
        == runs.pretrained_dir("soccer-3v2-magic-cbf").resolve()
    )


def test_export_barrier_follows_the_training_unless_told(tmp_path):
    plain = export.export_robotarium(runs.pretrained_dir(), tmp_path / "plain")  # trained without the barrier
    assert not export.load_config(plain)["run"]["barrier"]["enabled"]
    forced = export.export_robotarium(
        runs.pretrained_dir(), tmp_path / "forced", barrier=True, start_spacing=0.0
    )
    config = export.load_config(forced)
    assert config["run"]["barrier"]["enabled"] and not config["run"]["barrier"]["trained_with"]
    assert config["task"]["soccer"]["start_spacing"] == 0.0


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
import runpy, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('jax', 'jaxlib', 'mujoco', 'magic_mj', 'flax', 'optax'):
            raise ImportError('blocked in this test: ' + name)
sys.meta_path.insert(0, Block())
import matplotlib; matplotlib.use('Agg')
sys.argv = ['main.py'] + sys.argv[1:]
runpy.run_path('main.py', run_name='__main__')
"""
TEST_SEED = 1
"""An episode whose initialization takes about 700 iterations (tests/robotarium/test_check.py)."""


def test_exported_main_runs_unmodified_in_the_v2_simulator(exported, rps_v2, tmp_path):
    """`python main.py` as the testbed runs it (initialization on, a figure drawn, here on Agg),
    cut to 150 iterations, with jax, MuJoCo and magic_mj unimportable: V2's debug() says it will
    run on the Robotarium."""
    folder = tmp_path / "copy"
    shutil.copytree(exported, folder)
    env = dict(os.environ, MPLBACKEND="Agg")
    if rps_v2 is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(rps_v2), env.get("PYTHONPATH", "")])
    args = ["--seed", str(TEST_SEED), "--max-iterations", "150", "--fast"]
    proc = subprocess.run(
        [sys.executable, "-c", BLOCKER, *args],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "At initial conditions... Starting Experiment" in proc.stdout
    assert "script will run on the Robotarium!" in proc.stdout, proc.stdout[-2000:]  # V2 debug()'s verdict
    assert "Errors detected" not in proc.stdout
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["iterations"] >= 3 and result["decisions"] >= 1 and result["init_iterations"] > 0
    assert result["outcome"] in ("goal", "possession_lost", "stuck", "own_goal", "none")
    assert result["errors"] == {
        "robots_outside_boundaries": 0,
        "robots_too_close": 0,
        "exceeded_actuator_limits": 0,
    }
    # The ball starts in front of attacker 0 where the initialization left it, not where it was sent.
    start, intended = np.array(result["start"]), np.array(result["intended_start"])
    task = export.load_config(exported)["task"]
    reach = task["robot"]["diameter"] / 2 + task["ball"]["radius"] + 0.005
    want = start[0, :2] + reach * np.array([np.cos(start[0, 2]), np.sin(start[0, 2])])
    assert np.allclose(result["ball_start"], want) and not np.allclose(start, intended)
    assert np.all(np.linalg.norm(start[:, :2] - intended[:, :2], axis=1) <= 0.05)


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


def test_nothing_names_the_v1_api():
    """The generated experiment uses V2 calls only (debug(), V2's error keys, kwargs constructor)."""
    here = pathlib.Path(export.__file__).parent
    text = (here / "template" / "main.py").read_text()
    assert "call_at_scripts_end" not in text and "r.debug()" in text
    for key in ("robots_outside_boundaries", "robots_too_close", "exceeded_actuator_limits"):
        assert f'"{key}"' in text
    for key in ('"collision"', '"actuator"', 'errors.get("boundary"'):  # V1's keys
        assert key not in text


@pytest.mark.parametrize(
    "cmd, flag", [("export-robotarium", "--barrier"), ("robotarium-check", "--episodes")]
)
def test_robotarium_commands_have_help(cmd, flag, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([cmd, "--help"])
    assert e.value.code == 0 and flag in capsys.readouterr().out
