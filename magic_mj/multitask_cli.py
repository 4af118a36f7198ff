"""`magic-mj train-multitask` and `magic-mj zeroshot`: the command-line side of chapter 4 (multi-task
and Meta-MAGIC training across team sizes, fine-tuning, zero-/few-shot tests).

The argument dataclasses live here, without JAX, so `magic_mj.cli` lists them before the process is
pinned to a core and JAX starts; the handlers import `magic_mj.learn.multitask` and
`magic_mj.zeroshot` when they run.

    magic-mj train-multitask --config train/mt-magic-pp10-456.toml --out runs/ch4/mt-magic-pp10-456-s0
    magic-mj train-multitask --config train/mt-ft-pp10-3.toml --init-from runs/ch4/mt-magic-pp10-456-s0 --out runs/ft
    magic-mj zeroshot --run runs/ch4/mt-magic-pp10-456-s0 --batches 100 --episodes 10
"""

from __future__ import annotations

import dataclasses
from typing import Literal


@dataclasses.dataclass
class TrainMultitask:
    """Train one policy over a task set of several team sizes (MT-MAGIC, Meta-MAGIC, MT-TarMAC-IC3Net),
    or fine-tune one from a multi-task run (--init-from); per-task logs, curves, checkpoints in --out."""

    config: str = ""
    """A multi-task recipe (train/mt-*.toml, train/meta-*.toml)."""
    out: str = "runs/multitask"
    resume: bool = False
    init_from: str | None = None
    """Fine-tuning: start from this run's latest parameters (overrides the recipe's init_from)."""
    seed: int | None = None
    total_steps: int | None = None
    batching: Literal["in_turn", "one_batch"] | None = None
    """in_turn (the thesis's: one task per update, in turn) or one_batch (all tasks, padded)."""
    time_budget: float | None = None
    """Stop (after a checkpoint) once training has run this many seconds."""
    train_override: tuple[str, ...] = ()
    """Other TrainConfig fields, key=value (e.g. num_envs=64 updates_per_chunk=5)."""
    progress: bool = True


def cmd_train_multitask(a: TrainMultitask) -> int:
    from magic_mj.learn import multitask

    if not a.config:
        raise ValueError("give --config, a multi-task recipe such as train/mt-magic-pp10-456.toml")
    recipe = multitask.recipe_with(multitask.load_multitask_recipe(a.config), seed=a.seed, total_steps=a.total_steps,
                                   batching=a.batching, init_from=a.init_from, train_override=a.train_override)  # fmt: skip
    callbacks = [] if a.time_budget is None else [lambda r, row, b=a.time_budget: row["time_s"] >= b]
    summary = multitask.run_multitask(
        recipe, a.out, resume=a.resume, progress=a.progress, callbacks=callbacks
    )
    final = summary["final"]
    report = {"out": a.out, "rounds": summary["rounds"], "env_steps": summary["env_steps"], "env_sps": summary["env_sps"],
              "stopped_by": summary.get("stopped_by")}  # fmt: skip
    for lb in recipe.labels:
        report.update({f"{lb}/{m}": final.get(f"{lb}/{m}") for m in ("steps_taken", "success")})
    from magic_mj import fileio

    print(fileio.dumps(report, indent=None, sort_keys=False))
    return 0


@dataclasses.dataclass
class ZeroShot:
    """Zero-/few-shot test of a multi-task run on unseen team sizes: batches of sequential episodes
    without updates (Meta-MAGIC keeps its hidden state across a batch); per-episode curves."""

    run: str = ""
    """A multi-task run directory (magic-mj train-multitask --out)."""
    task: tuple[str, ...] = ()
    """Unseen tasks, NAME[:key=value,...], several after one --task; default: the recipe's [[unseen]]."""
    batches: int = 100
    episodes: int = 10
    seed: int = 0
    deterministic: bool = False
    out: str | None = None
    """Result JSON (a PNG of the curves beside it); default <run>/zeroshot.json."""
    json: bool = False


def cmd_zeroshot(a: ZeroShot) -> int:
    from magic_mj import zeroshot
    from magic_mj.learn import checkpoint as ckpt_lib
    from magic_mj.learn.multitask import TaskSpec

    if not a.run:
        raise ValueError("give --run, a multi-task run directory")
    tasks = [TaskSpec.parse(t) for t in a.task]
    result = zeroshot.zero_shot(a.run, tasks, batches=a.batches, episodes=a.episodes, seed=a.seed,
                                deterministic=a.deterministic, out=a.out)  # fmt: skip
    print(ckpt_lib.dumps(result, sort_keys=False) if a.json else zeroshot.format_table(result))
    return 0
