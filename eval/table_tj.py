"""Thesis Table 3.2 (Traffic Junction success) and the Fig. 3.9 convergence figure, from runs on disk.

    python eval/table_tj.py --runs runs/ --out docs/results/table_3_2

Success at convergence is the best training-batch success rate, smoothed over 10 logged updates
(one reference epoch), mean +- standard error over seeds; epochs to convergence is the first epoch
(10 updates of 8,000 env steps) whose smoothed success reaches 99% of that best value. Writes
<out>.md, <out>.json and <out>.png with the thesis's numbers beside ours.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict

from magic_mj.results import find_runs, mean_se, smooth, write_table
from magic_mj.results import run_log as load

THESIS = {  # Table 3.2, success % (mean +- SE)
    "grid-tj-easy": {"magic": (99.9, 0.1), "commnet": (99.3, 0.6), "ic3net": (97.8, 1.0), "tarmac": (84.8, 4.5), "gacomm": (95.9, 0.1)},
    "grid-tj-medium": {"magic": (99.9, 0.1), "commnet": (97.2, 0.3), "ic3net": (96.0, 0.7), "tarmac": (95.5, 1.3), "gacomm": (97.1, 0.7)},
    "grid-tj-hard": {"magic": (98.0, 0.8), "commnet": (66.7, 1.6), "ic3net": (85.4, 2.5), "tarmac": (88.1, 1.9), "gacomm": (95.8, 1.1)},
}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--out", default="docs/results/table_3_2")
    args = ap.parse_args()
    groups = defaultdict(list)
    for d in find_runs(args.runs):
        task, method, rows = load(d)
        if task.startswith("grid-tj"):
            groups[(task, method)].append(rows)
    table, lines = (
        {},
        [
            "| task | method | seeds | success % (ours) | epochs to converge | thesis % |",
            "|---|---|---|---|---|---|",
        ],
    )
    for (task, method), runs in sorted(groups.items()):
        best, epochs = [], []
        for rows in runs:
            s = smooth([r.get("success", math.nan) for r in rows])
            finite = [v for v in s if math.isfinite(v)]
            if not finite:
                continue
            b = max(finite)
            best.append(100 * b)
            first = next(i for i, v in enumerate(s) if math.isfinite(v) and v >= 0.99 * b)
            epochs.append(rows[first]["update"] / 10)
        m, se = mean_se(best)
        em, _ = mean_se(epochs)
        th = THESIS.get(task, {}).get(method)
        table[f"{task}/{method}"] = {
            "seeds": len(best),
            "best_success_pct": best,
            "mean": m,
            "se": se,
            "epochs_to_converge": epochs,
            "thesis": th,
        }
        lines.append(
            f"| {task} | {method} | {len(best)} | {m:.1f} +- {se:.1f} | {em:.0f} | {'' if th is None else f'{th[0]} +- {th[1]}'} |"
        )
    out = write_table(args.out, lines, table)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    methods = sorted({m for _, m in groups})
    tasks = sorted({t for t, _ in groups})
    width = 0.8 / max(len(methods), 1)
    for j, method in enumerate(methods):
        ys = [mean_se(table.get(f"{t}/{method}", {}).get("epochs_to_converge", []))[0] for t in tasks]
        ax.bar([i + j * width for i in range(len(tasks))], ys, width, label=method)
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(tasks))], tasks)
    ax.set_ylabel("epochs to convergence")
    ax.legend()
    fig.savefig(out.with_suffix(".png"), dpi=100)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
