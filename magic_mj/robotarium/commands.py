"""The `magic-mj export-robotarium` and `magic-mj robotarium-check` subcommands (registered in
`magic_mj.cli`). Importing this module is cheap: the work is imported inside the handlers."""

from __future__ import annotations

import dataclasses
import json
from typing import Literal


@dataclasses.dataclass
class ExportRobotarium:
    """Write a trained run as a self-contained Robotarium experiment: main.py written as the
    Robotarium's examples are, the policy's weights (.npz) and its forward pass in numpy, the task's
    rules with a virtual ball or prey drawn on the figure, and an optional barrier filter."""

    run: str
    """Run directory (or exported policy, e.g. magic_mj/pretrained/soccer-3v2-magic)."""
    out: str
    """Folder to write the experiment into (created)."""
    step: int | None = None
    """Checkpoint update to export (default: the latest)."""
    barrier: bool = False
    """Filter every robot's command through the Robotarium's unicycle barrier certificate."""
    stochastic: bool = False
    """Sample actions from the policy (default: its greedy action)."""
    seed: int = 0
    """Seed of the episode's start (numpy RNG)."""
    profile: str | None = None
    """Robotarium release whose wheel radius, base length and limit threshold the commands
    (magic_mj.feasibility.PROFILES; default: the one the testbed checks by)."""


def cmd_export_robotarium(a: ExportRobotarium) -> int:
    from magic_mj.robotarium import export

    path = export.export_robotarium(a.run, a.out, step=a.step, barrier=a.barrier, deterministic=not a.stochastic,
                                    seed=a.seed, profile=a.profile)  # fmt: skip
    files = sorted(p.name for p in path.iterdir())
    print(json.dumps({"out": str(path), "files": files}))
    return 0


@dataclasses.dataclass
class RobotariumCheck:
    """Run an exported experiment in the packaged Robotarium simulator (headless) and report its
    boundary / collision / actuator error counts and the task's success next to magic_mj's own
    evaluation of the same policy (install the simulator: pip install -e ".[robotarium]")."""

    export: str
    """Folder written by `magic-mj export-robotarium`."""
    episodes: int = 100
    barrier: Literal["as-exported", "on", "off"] = "as-exported"
    """Barrier filter in both runs: as the experiment's config.json says, or forced on / off."""
    actions: Literal["as-exported", "greedy", "sampled"] = "as-exported"
    seed: int = 0
    """First episode's seed (episode k uses seed + k)."""
    json: bool = False
    """Print the full result as JSON."""
    out: str | None = None
    """Also write the result JSON here."""


def cmd_robotarium_check(a: RobotariumCheck) -> int:
    from magic_mj.robotarium import check

    barrier = {"as-exported": None, "on": True, "off": False}[a.barrier]
    deterministic = {"as-exported": None, "greedy": True, "sampled": False}[a.actions]
    summary = check.robotarium_check(a.export, a.episodes, barrier=barrier, deterministic=deterministic,
                                     seed=a.seed, out=a.out)  # fmt: skip
    print(json.dumps(summary, indent=2) if a.json else check.format_table(summary))
    return 0
