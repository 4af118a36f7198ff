"""Helpers of the result tables in `eval/` (run discovery, seed statistics, smoothing), so that
the scripts share them by importing magic_mj rather than each other.

    dirs = find_runs(["runs/easy"])                  # run directories, or their children that are
    task, method, rows = run_log(dirs[0])            # recipe.json's task and method, metrics.csv rows
    mean, se = mean_se([13.1, 12.9, 13.4])            # over seeds
    write_table("docs/results/t", lines, table)       # t.md (the lines) and t.json (the table)
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Iterable, Sequence
from typing import Any

from magic_mj import fileio


def find_runs(
    paths: Iterable[str | pathlib.Path], needs: Sequence[str] = ("recipe.json", "metrics.csv")
) -> list[pathlib.Path]:
    """Each path that is a run directory (holds every file in `needs`), else its children that are."""

    def is_run(d: pathlib.Path) -> bool:
        return all((d / name).is_file() for name in needs)

    dirs: list[pathlib.Path] = []
    for p in map(pathlib.Path, paths):
        dirs += [p] if is_run(p) else sorted(q for q in p.iterdir() if is_run(q)) if p.is_dir() else []
    return dirs


def run_log(run: str | pathlib.Path) -> tuple[str, str, list[dict[str, float]]]:
    """(task, method, metrics.csv rows as floats) of a run directory; a damaged row names the file."""
    run = pathlib.Path(run)
    recipe = json.loads((run / "recipe.json").read_text())
    return recipe["task"], recipe["method"], fileio.read_metrics_csv(run / "metrics.csv")[1]


def mean_se(xs: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean over seeds (nan where undefined)."""
    n = len(xs)
    if not n:
        return math.nan, math.nan
    m = sum(xs) / n
    return m, (math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1)) / math.sqrt(n)) if n > 1 else math.nan


def smooth(values: Sequence[float], window: int = 10) -> list[float]:
    """Trailing mean over the last `window` finite values at each point."""
    out = []
    for i in range(len(values)):
        chunk = [v for v in values[max(0, i - window + 1) : i + 1] if math.isfinite(v)]
        out.append(sum(chunk) / len(chunk) if chunk else math.nan)
    return out


def write_table(out: str | pathlib.Path, lines: Sequence[str], table: Any) -> pathlib.Path:
    """A result table as `<out>.md` (the markdown lines) and `<out>.json` (its data), both written
    atomically, the folder created; returns `out` as a path."""
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fileio.atomic_write_text(out.with_suffix(".md"), "\n".join(lines) + "\n")
    fileio.atomic_write_text(out.with_suffix(".json"), fileio.dumps(table, sort_keys=False))
    return out
