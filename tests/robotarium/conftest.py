"""One export of the shipped demo policy, shared by the Robotarium tests."""

import pytest

from magic_mj import cli, runs


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """The folder `magic-mj export-robotarium --run <the shipped soccer-3v2 policy>` writes."""
    out = tmp_path_factory.mktemp("robotarium") / "soccer"
    assert cli.main(["export-robotarium", "--run", str(runs.pretrained_dir()), "--out", str(out)]) == 0
    return out
