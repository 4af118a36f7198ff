"""Thesis Table 4.5(b): fine-tuning MT-MAGIC (trained on 4, 5, 6 agents) on unseen 10x10 team sizes
(3 and 8 agents) against MAGIC from scratch with the same settings, from runs on disk.

    python eval/table_4_5.py --runs runs/ch4 --out docs/results/table_4_5

Runs: train/mt-ft-pp10-{3,8}.toml (a recipe with init_from) and train/mt-scratch-pp10-{3,8}.toml.
Per run: the best of the per-epoch steps-taken curve smoothed over 10 epochs and the epoch it was
reached; for fine-tuning also the first epoch whose smoothed value reaches the from-scratch mean
("epochs to reach the from-scratch result"; the thesis: 11.28% of the epochs on average). Mean +-
SE over seeds. Writes <out>.md and <out>.json.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict

import chapter4

from magic_mj.results import mean_se, smooth

THESIS = {  # Table 4.5(b): steps taken (epochs)
    "fine-tuning": {"n3": (13.15, 0.03, 129), "n8": (12.70, 0.01, 25)},
    "scratch": {"n3": (13.41, 0.02, 257), "n8": (13.09, 0.15, 294)},
}


def first_epoch_reaching(values, target: float) -> int | None:
    s = smooth(list(values))
    return next((i + 1 for i, v in enumerate(s) if math.isfinite(v) and v <= target), None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="run directories or folders of them")
    ap.add_argument("--out", default="docs/results/table_4_5")
    ap.add_argument("--family", default="grid-pp-medium", help="task name of the runs to tabulate")
    args = ap.parse_args()
    groups = defaultdict(list)
    for r in chapter4.load_runs(args.runs):
        tasks = r["recipe"]["tasks"]
        if len(tasks) == 1 and tasks[0]["task"] == args.family:
            groups[("fine-tuning" if r["recipe"].get("init_from") else "scratch", tasks[0]["label"])].append(
                r
            )
    table, lines = {}, ["| task | method | seeds | steps taken (best epoch) | epochs to reach scratch | thesis |",
                        "|---|---|---|---|---|---|"]  # fmt: skip
    for lb in sorted({lb for _, lb in groups}):
        scratch = [
            chapter4.best_of(chapter4.epoch_curve(r, f"{lb}/steps_taken")[1], True)
            for r in groups[("scratch", lb)]
        ]
        target = mean_se([v for v, _ in scratch])[0]
        for kind in ("scratch", "fine-tuning"):
            rs = groups[(kind, lb)]
            curves = [chapter4.epoch_curve(r, f"{lb}/steps_taken")[1] for r in rs]
            best = [chapter4.best_of(c, True) for c in curves]
            m, se = mean_se([v for v, _ in best])
            reach = (
                [first_epoch_reaching(c, target) for c in curves]
                if kind == "fine-tuning"
                else [e for _, e in best]
            )
            th = THESIS[kind].get(lb)
            table[f"{lb}/{kind}"] = {"seeds": len(rs), "mean": m, "se": se, "best_epochs": [e for _, e in best],
                                     "epochs_to_scratch_result": reach, "scratch_target": target, "thesis": th}  # fmt: skip
            lines.append(f"| {lb} | {kind} | {len(rs)} | {chapter4.fmt(m, se)} ({[e for _, e in best]}) | {reach} | "
                         f"{'' if th is None else f'{th[0]} +- {th[1]} ({th[2]})'} |")  # fmt: skip
    chapter4.write(args.out, lines, table)


if __name__ == "__main__":
    main()
