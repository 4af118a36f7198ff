"""One export of the shipped barrier policy, and the Robotarium simulator V2 the tests run it in.

The simulator V2 is not on the package registry (its `robotarium-python-simulator` 0.0.0 is the
retired V1 API): the tests use the one installed (`eval/install_robotarium_v2.sh`, which CI runs),
or else install `../shared/robotarium-v2` (the V2 source beside the checkout) from a copy into a
temporary folder put first on sys.path, as its ORIGIN.md says (its setup.py builds in place)."""

import importlib
import pathlib
import shutil
import subprocess
import sys

import pytest

from magic_mj import cli, runs

ROOT = pathlib.Path(__file__).resolve().parents[2]
V2_SOURCE = ROOT.parent / "shared" / "robotarium-v2"
SHIPPED = runs.pretrained_dir("soccer-3v2-magic-cbf")
"""The shipped barrier policy (what `magic-mj demo` renders)."""


def _v2_importable() -> bool:
    try:
        robotarium = importlib.import_module("rps.robotarium")
    except ImportError:
        return False
    return hasattr(robotarium.Robotarium, "debug")


@pytest.fixture(scope="session")
def rps_v2(tmp_path_factory):
    """The folder V2 was installed into for these tests (first on sys.path; give it to a
    subprocess's PYTHONPATH), or None where V2 is the installed `rps`."""
    if _v2_importable():
        return None
    if not (V2_SOURCE / "setup.py").is_file():
        pytest.skip(f"the Robotarium simulator V2 is not installed and its source is not at {V2_SOURCE}")
    tmp = tmp_path_factory.mktemp("rps-v2")
    shutil.copytree(V2_SOURCE, tmp / "src")
    site = tmp / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(tmp / "src")],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    sys.path.insert(0, str(site))
    for name in [m for m in sys.modules if m == "rps" or m.startswith("rps.")]:
        del sys.modules[name]  # a V1 `rps` imported before
    assert _v2_importable(), "the installed copy of ../shared/robotarium-v2 is not the V2 API"
    return site


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """The folder `magic-mj export-robotarium --run <the shipped soccer-3v2 barrier policy>` writes."""
    out = tmp_path_factory.mktemp("robotarium") / "soccer"
    assert cli.main(["export-robotarium", "--run", str(SHIPPED), "--out", str(out)]) == 0
    return out
