"""The `magic-mj export-robotarium` and `magic-mj robotarium-check` subcommands (registered in
`magic_mj.cli`). Importing this module is cheap: the work is imported inside the handlers."""

from __future__ import annotations

import dataclasses
import json
from typing import Literal


@dataclasses.dataclass
class ExportRobotarium:
    """Write a trained run as a self-contained Robotarium experiment, exactly the files to upload
    (flat, .py and .npy): main.py written as the Robotarium's V2 examples are, the policy's weights
    (.npy) and its forward pass in numpy, the task's rules with a virtual ball or prey drawn on the
    figure, the barrier filter it was trained with, and a generated experiment_config.py."""

    run: str
    """Run directory (or exported policy, e.g. magic_mj/pretrained/soccer-3v2-magic)."""
    out: str
    """Folder to write the experiment into (created)."""
    step: int | None = None
    """Checkpoint update to export (default: the latest)."""
    barrier: Literal["as-trained", "on", "off"] = "as-trained"
    """Filter every robot's command through the barrier certificate: as the policy was trained (its
    recipe's safety_filter="cbf": on), or forced on / off."""
    stochastic: bool = False
    """Sample actions from the policy (default: its greedy action)."""
    seed: int = 0
    """Seed of the episode (its start, the policy's draws and the simulator's global RNGs)."""
    start_spacing: float | None = None
    """Soccer: m every two robots' starts keep (default: the run's, else 0.4 m, which V2's
    initialization reaches; 0: off)."""
    profile: str | None = None
    """Robotarium release whose wheel radius, base length and limit threshold the commands
    (magic_mj.feasibility.PROFILES; default: the one the testbed checks by)."""
    no_motor_model: bool = False
    """Send the clipped wheel command itself (the simulator's unicycles follow it at once) instead
    of the speeds magic_mj's MJX robot reaches under it (its motors' lag; world.motor_step)."""


def cmd_export_robotarium(a: ExportRobotarium) -> int:
    from magic_mj.robotarium import export

    barrier = {"as-trained": None, "on": True, "off": False}[a.barrier]
    path = export.export_robotarium(a.run, a.out, step=a.step, barrier=barrier, deterministic=not a.stochastic,
                                    seed=a.seed, profile=a.profile, start_spacing=a.start_spacing,
                                    motor_model=not a.no_motor_model)  # fmt: skip
    print(export.instructions(path, export.load_config(path)))
    print(json.dumps({"out": str(path), "files": list(export.EXPORT_FILES)}))
    return 0


@dataclasses.dataclass
class RobotariumCheck:
    """Run an exported experiment in the Robotarium simulator V2 (headless, initialization on) and
    report its boundary / collision / actuator error counts, started episodes and the task's success
    next to magic_mj's own evaluation of the same policy from the same starts (install the
    simulator V2 from github.com/robotarium/robotarium_python_simulator, docs/robotarium.md)."""

    export: str
    """Folder written by `magic-mj export-robotarium`."""
    run: str | None = None
    """The magic_mj run for magic_mj's side (default: the one the export was made from)."""
    episodes: int = 100
    barrier: Literal["as-exported", "on", "off"] = "as-exported"
    """Barrier filter in both runs: as the experiment's experiment_config.py says, or forced on / off."""
    actions: Literal["as-exported", "greedy", "sampled"] = "as-exported"
    seed: int = 0
    """First episode's seed (episode k uses seed + k)."""
    json: bool = False
    """Print the full result as JSON."""
    out: str | None = None
    """Also write the result JSON here."""
    log: str | None = None
    """Append each simulator episode's result to this file as a JSON line when it ends."""


def cmd_robotarium_check(a: RobotariumCheck) -> int:
    from magic_mj.robotarium import check

    barrier = {"as-exported": None, "on": True, "off": False}[a.barrier]
    deterministic = {"as-exported": None, "greedy": True, "sampled": False}[a.actions]
    progress = None
    if a.log is not None:

        def progress(res, path=a.log):
            with open(path, "a") as f:
                f.write(
                    json.dumps({k: v for k, v in res.items() if k not in ("poses", "commands", "replay")})
                    + "\n"
                )

    summary = check.robotarium_check(a.export, a.episodes, barrier=barrier, deterministic=deterministic,
                                     seed=a.seed, out=a.out, run=a.run, progress=progress)  # fmt: skip
    print(json.dumps(summary, indent=2) if a.json else check.format_table(summary))
    return 0
