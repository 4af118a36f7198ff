"""Thesis Table 3.1 (predator-prey steps taken) and the Fig. 3.7 learning curves, from runs on disk.

    python eval/table_pp.py --runs runs/ --out docs/results/table_3_1

Each run directory holds a recipe.json (task, method) and metrics.csv (training-batch statistics,
as the thesis reports them). "At convergence" follows the thesis: the best value of the per-run
learning curve smoothed over 10 logged rows (with log_every = 10: 10 reference epochs), then mean +-
standard error over the seeds of a method. Writes <out>.md, <out>.json and <out>.png, with the
thesis's numbers beside ours.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict

from magic_mj.results import find_runs, mean_se, run_log, smooth, write_table

THESIS = {  # Table 3.1, steps taken (mean +- SE over 5 seeds)
    "grid-pp-medium": {"magic": (12.72, 0.03), "commnet": (13.16, 0.04), "ic3net": (15.60, 0.35),
                       "tarmac": (13.32, 0.11), "gacomm": (13.06, 0.09)},
    "grid-pp-hard": {"magic": (32.88, 0.14), "commnet": (73.12, 0.68), "ic3net": (55.13, 4.80),
                     "tarmac": (36.16, 0.97), "gacomm": (35.78, 0.37)},
}  # fmt: skip


load = run_log  # (task, method, metrics rows) of a run directory


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="run directories or folders of them")
    ap.add_argument("--out", default="docs/results/table_3_1")
    args = ap.parse_args()
    curves = defaultdict(list)
    for d in find_runs(args.runs):
        task, method, rows = load(d)
        if not task.startswith("grid-pp"):
            continue
        x = [r["env_steps"] for r in rows]
        y = smooth([r.get("steps_taken", math.nan) for r in rows])
        curves[(task, method)].append(
            {"run": d.name, "env_steps": x, "steps_taken": y, "time_s": rows[-1]["time_s"] if rows else 0}
        )
    table = {}
    lines = [
        "| task | method | seeds | env steps | steps taken (ours) | thesis |",
        "|---|---|---|---|---|---|",
    ]
    for (task, method), runs in sorted(curves.items()):
        runs = [r for r in runs if any(math.isfinite(v) for v in r["steps_taken"])]
        at = [
            min((v, x) for v, x in zip(r["steps_taken"], r["env_steps"], strict=True) if math.isfinite(v))
            for r in runs
        ]
        best = [v for v, _ in at]
        n = len(best)
        mean, se = mean_se(best)
        per_run = [r["env_steps"][-1] for r in runs]
        steps = max(per_run)
        th = THESIS.get(task, {}).get(method)
        table[f"{task}/{method}"] = {"seeds": n, "best_steps_taken": best, "mean": mean, "se": se, "env_steps": steps,
                                     "env_steps_per_run": per_run, "best_at_env_steps": [x for _, x in at],
                                     "thesis": th, "runs": [r["run"] for r in runs]}  # fmt: skip
        ours = f"{mean:.2f} +- {se:.2f}" if n > 1 else f"{mean:.2f}"
        span = f"{min(per_run):.3g}" if min(per_run) == steps else f"{min(per_run):.3g}-{steps:.3g}"
        lines.append(
            f"| {task} | {method} | {n} | {span} | {ours} | {'' if th is None else f'{th[0]} +- {th[1]}'} |"
        )
    out = write_table(args.out, lines, table)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    tasks = sorted({t for t, _ in curves})
    fig = Figure(figsize=(6 * max(len(tasks), 1), 4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, max(len(tasks), 1), squeeze=False)[0]
    for ax, task in zip(axes, tasks, strict=False):
        for (t, method), runs in sorted(curves.items()):
            if t != task:
                continue
            for i, r in enumerate(runs):
                ax.plot(r["env_steps"], r["steps_taken"], color=f"C{sorted({m for _, m in curves}).index(method)}",
                        alpha=0.8, label=method if i == 0 else None)  # fmt: skip
        ax.set_title(f"{task}: steps taken (training batches)")
        ax.set_xlabel("env steps")
        ax.set_ylabel("steps taken")
        ax.legend()
    fig.savefig(out.with_suffix(".png"), dpi=100)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
