"""What the chapter-4 table scripts share (eval/table_4_1.py ... table_4_5.py): multi-task runs on
disk, their per-task epoch curves, zero-shot results, and the tables with the thesis's numbers beside.

A multi-task run is a directory written by `magic-mj train-multitask` (multitask.json, metrics.csv
with `<label>/<metric>` columns, zeroshot.json once `magic-mj zeroshot` ran). Its method is named
as the thesis does: MT-MAGIC, Meta-MAGIC (a recipe with [meta]), MT-TarMAC-IC3Net. "At
convergence" follows eval/table_pp.py: per run the best of the per-epoch curve (an epoch =
`rounds_per_epoch` rounds, the thesis's 5 x M batches) smoothed over 10 epochs, then mean +-
standard error over the seeds.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections import defaultdict
from collections.abc import Sequence

from magic_mj import fileio
from magic_mj.results import find_runs, mean_se, smooth, write_table

METHOD_NAMES = {"magic": "MT-MAGIC", "tarmac": "MT-TarMAC-IC3Net"}


def method_name(recipe: dict) -> str:
    if recipe.get("meta"):
        return "Meta-MAGIC" if recipe["method"] == "magic" else f"Meta-{recipe['method']}"
    return METHOD_NAMES.get(recipe["method"], f"MT-{recipe['method']}")


def load_runs(paths: Sequence[str]) -> list[dict]:
    """Every multi-task run under `paths`: {dir, recipe, rows}."""
    out = []
    for d in find_runs(paths, needs=("multitask.json", "metrics.csv")):
        recipe = json.loads((d / "multitask.json").read_text())
        out.append({"dir": d, "recipe": recipe, "rows": fileio.read_metrics_csv(d / "metrics.csv")[1]})
    return out


def epoch_curve(run: dict, column: str) -> tuple[list[float], list[float]]:
    """(env steps at each epoch's end, mean of `column` over the epoch's logged rounds)."""
    per = run["recipe"].get("rounds_per_epoch", 5)
    groups: dict[int, list[dict]] = defaultdict(list)
    for row in run["rows"]:
        groups[math.ceil(row["update"] / per)].append(row)
    xs, ys = [], []
    for _, rows in sorted(groups.items()):
        vals = [r[column] for r in rows if column in r and math.isfinite(r[column])]
        xs.append(rows[-1]["env_steps"])
        ys.append(sum(vals) / len(vals) if vals else math.nan)
    return xs, ys


def best_of(values: Sequence[float], lower_is_better: bool) -> tuple[float, int]:
    """(best value of the 10-epoch smoothed curve, its epoch, counted from 1)."""
    s = smooth(list(values))
    finite = [(v, i) for i, v in enumerate(s) if math.isfinite(v)]
    if not finite:
        return math.nan, 0
    v, i = min(finite) if lower_is_better else max(finite, key=lambda p: (p[0], -p[1]))
    return v, i + 1


def fmt(mean: float, se: float, scale: float = 1.0, unit: str = "") -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean * scale:.2f}{unit}" + ("" if not math.isfinite(se) else f" +- {se * scale:.2f}{unit}")


def multitask_table(runs: list[dict], metric: str, thesis: dict, lower_is_better: bool, scale=1.0, unit=""):
    """Per method and task: best-of-curve mean +- SE over seeds, env steps, thesis beside.
    Returns (markdown lines, JSON-able dict)."""
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        by_method[method_name(r["recipe"])].append(r)
    labels = sorted({t["label"] for r in runs for t in r["recipe"]["tasks"]})
    lines = [
        "| method | seeds | env steps | " + " | ".join(labels) + " | avg |",
        "|---" * (len(labels) + 4) + "|",
    ]
    table = {}
    for method, rs in sorted(by_method.items()):
        cells, entry = [], {"seeds": len(rs), "runs": [str(r["dir"]) for r in rs]}
        for lb in (*labels, "avg"):
            best = [best_of(epoch_curve(r, f"{lb}/{metric}")[1], lower_is_better)[0] for r in rs]
            m, se = mean_se([b for b in best if math.isfinite(b)])
            th = thesis.get(method, {}).get(lb)
            entry[lb] = {"mean": m, "se": se, "per_seed": best, "thesis": th}
            cells.append(fmt(m, se, scale, unit) + ("" if th is None else f" (thesis {th[0]} +- {th[1]})"))
        entry["env_steps"] = max(r["rows"][-1]["env_steps"] for r in rs if r["rows"])
        table[method] = entry
        lines.append(
            f"| {method} | {len(rs)} | {entry['env_steps'] / 1e6:.1f}M | " + " | ".join(cells) + " |"
        )
    return lines, table


def plot_curves(runs: list[dict], metric: str, path: pathlib.Path, title: str) -> None:
    """Per-task epoch curves of every run (one panel per task, one colour per method)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    labels = sorted({t["label"] for r in runs for t in r["recipe"]["tasks"]})
    methods = sorted({method_name(r["recipe"]) for r in runs})
    fig = Figure(figsize=(4.5 * max(len(labels), 1), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, max(len(labels), 1), squeeze=False)[0]
    for ax, lb in zip(axes, labels, strict=False):
        for r in runs:
            x, y = epoch_curve(r, f"{lb}/{metric}")
            ax.plot(x, y, color=f"C{methods.index(method_name(r['recipe']))}", label=method_name(r["recipe"]))
        ax.set_title(f"{title}: {lb}")
        ax.set_xlabel("env steps")
        handles, names = ax.get_legend_handles_labels()
        uniq = dict(zip(names, handles, strict=True))
        ax.legend(uniq.values(), uniq.keys(), fontsize="small")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def zeroshot_table(runs: list[dict], metric: str, thesis: dict, scale=1.0, unit=""):
    """Per method and unseen task: the zero-/few-shot mean over all episodes, mean +- SE over seeds
    (one seed: +- the SE over its batches), thesis beside. Returns (lines, dict, curves)."""
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        zs = r["dir"] / "zeroshot.json"
        if zs.is_file():
            by_method[method_name(r["recipe"])].append(json.loads(zs.read_text()))
    labels = sorted({lb for zs in (z for rs in by_method.values() for z in rs) for lb in zs["tasks"]})
    lines = [
        "| method | seeds | batches x episodes | " + " | ".join(labels) + " |",
        "|---" * (len(labels) + 3) + "|",
    ]
    table, curves = {}, {}
    for method, zss in sorted(by_method.items()):
        cells, entry = [], {"seeds": len(zss)}
        for lb in labels:
            got = [z["tasks"][lb]["metrics"][metric] for z in zss if lb in z["tasks"]]
            m, se = mean_se([g["mean"] for g in got])
            if len(got) == 1:
                se = got[0]["se"]
            th = thesis.get(method, {}).get(lb)
            entry[lb] = {"mean": m, "se": se, "thesis": th}
            curves[(method, lb)] = [sum(c) / len(c) for c in zip(*[g["curve"] for g in got], strict=True)]
            cells.append(fmt(m, se, scale, unit) + ("" if th is None else f" (thesis {th[0]} +- {th[1]})"))
        table[method] = entry
        lines.append(
            f"| {method} | {len(zss)} | {zss[0]['batches']} x {zss[0]['episodes']} | "
            + " | ".join(cells)
            + " |"
        )
    return lines, table, curves


def plot_zeroshot(curves: dict, path: pathlib.Path, ylabel: str) -> None:
    """The thesis's Figures 4.3/4.4: metric against the episode of the batch, per unseen task."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    labels = sorted({lb for _, lb in curves})
    fig = Figure(figsize=(4.5 * max(len(labels), 1), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, max(len(labels), 1), squeeze=False)[0]
    for ax, lb in zip(axes, labels, strict=False):
        for (method, l2), y in sorted(curves.items()):
            if l2 == lb:
                ax.plot(range(1, len(y) + 1), y, marker="o", label=method)
        ax.set_title(f"unseen {lb}")
        ax.set_xlabel("episode of the batch")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize="small")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def table_main(doc: str, default_out: str, family: str, kind: str, metric: str, thesis: dict, **fmt) -> None:
    """The command line of a multi-task (kind "train") or zero-shot ("zeroshot") table over the
    runs of one task family ("grid-pp-medium" or "soccer"): --runs, --out; writes .md/.json/.png."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="multi-task run directories or folders of them")
    ap.add_argument("--out", default=default_out)
    ap.add_argument("--family", default=family, help="task-name prefix of the runs to tabulate")
    args = ap.parse_args()
    runs = [r for r in load_runs(args.runs) if r["recipe"]["tasks"][0]["task"].startswith(args.family)]
    png = pathlib.Path(args.out).with_suffix(".png")
    ylabel = metric.replace("_", " ")
    if kind == "train":
        runs = [r for r in runs if len(r["recipe"]["tasks"]) > 1]
        lines, table = multitask_table(runs, metric, thesis, lower_is_better=metric == "steps_taken", **fmt)
        write(args.out, lines, table)
        plot_curves(runs, metric, png, ylabel)
    else:
        lines, table, curves = zeroshot_table(runs, metric, thesis, **fmt)
        write(args.out, lines, table)
        plot_zeroshot(curves, png, ylabel)


def write(out: str, lines: list[str], table: dict) -> None:
    write_table(out, lines, table)
    print("\n".join(lines))
