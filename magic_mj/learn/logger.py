"""The run directory's logs: metrics.csv, TensorBoard events and the learning-curve PNG.

Used by the training driver (`magic_mj.learn.driver`); one row per logged update, env steps on the
x axis. Writes are append-only during a run; on resume the rows after the checkpoint are dropped.
"""

from __future__ import annotations

import csv
import math
import os
import pathlib

import numpy as np

from magic_mj import fileio

_CURVES = (
    ("success", ("success",)),
    ("steps taken", ("steps_taken",)),
    ("episode return", ("return",)),
    ("graph density", ("density_r",)),
    ("gate openness", ("gate",)),
    ("entropy", ("entropy",)),
    ("losses", ("action_loss", "value_loss")),
    ("env steps/s", ("env_sps",)),
)


class RunLogger:
    """CSV + TensorBoard + JSON summary + learning-curve PNG for one run directory."""

    def __init__(self, out_dir: pathlib.Path, start_update: int, steps_per_update: int,
                 start_env_steps: int | None = None, write: bool = True):  # fmt: skip
        """write=False (a process other than the writer of a multi-host run, see
        `distributed.is_writer`): rows are kept in memory for the summary, no file is touched."""
        self.out_dir = out_dir
        self.csv_path = out_dir / "metrics.csv"
        self.write = write
        self.rows: list[dict[str, float]] = []
        if start_update > 0 and self.csv_path.exists():
            # Rows logged after the checkpoint we resume from are recomputed; drop them.
            with open(self.csv_path, newline="") as f:
                self.rows = [
                    {k: float(v) for k, v in r.items()}
                    for r in csv.DictReader(f)
                    if float(r["update"]) <= start_update
                ]
        self.columns: list[str] | None = list(self.rows[0]) if self.rows else None
        self.tb = None
        if not write:
            return
        if self.columns is not None:
            self._rewrite_csv()
        else:
            self.csv_path.unlink(missing_ok=True)
        if start_env_steps is None:
            start_env_steps = start_update * steps_per_update
        purge = start_env_steps + 1 if start_update > 0 else None
        from tensorboardX import SummaryWriter

        self.tb = SummaryWriter(str(out_dir / "tb"), purge_step=purge)

    def _rewrite_csv(self) -> None:
        tmp = self.csv_path.with_name(".metrics.csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns)
            w.writeheader()
            w.writerows(self.rows)
        os.replace(tmp, self.csv_path)

    def log(self, row: dict[str, float]) -> None:
        if not self.write:
            self.rows.append(row)
            return
        if self.columns is None:
            self.columns = list(row)
            with open(self.csv_path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.columns).writeheader()
        self.rows.append(row)
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(row)
        step = int(row["env_steps"])
        for k, v in row.items():
            if k not in ("update", "env_steps") and math.isfinite(v):
                self.tb.add_scalar(f"train/{k}", v, global_step=step)

    def flush(self) -> None:
        if self.tb is not None:
            self.tb.flush()

    def plot(self) -> pathlib.Path | None:
        """Learning curves against env steps (matplotlib's object API: no global pyplot state)."""
        if not self.rows or not self.write:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        x = np.array([r["env_steps"] for r in self.rows])
        fig = Figure(figsize=(16, 7), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, 4).ravel()
        for ax, (title, prefixes) in zip(axes, _CURVES, strict=True):
            for col in self.columns or ():
                if any(col == p or (p.endswith("_r") and col.startswith(p)) for p in prefixes):
                    ax.plot(x, [r[col] for r in self.rows], label=col)
            ax.set_title(title)
            ax.set_xlabel("env steps")
            if len(ax.lines) > 1:
                ax.legend(fontsize="small")
        path = self.out_dir / "learning_curves.png"
        fileio.save_figure(fig, path, dpi=80)
        return path

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
