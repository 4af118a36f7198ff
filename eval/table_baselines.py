"""The random / scripted baseline table of docs/tasks.md, from the evaluation JSON files.

    python eval/table_baselines.py --dir docs/results/baselines --out docs/results/baselines/table

Reads every `<task>-<policy>.json` that `magic-mj eval --policy random|scripted --json --out ...`
wrote and prints one markdown row per file: episodes, success (mean and 95% normal interval),
steps taken, and the share of control steps that pass all three Robotarium feasibility checks.
Writes <out>.md and <out>.csv.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import pathlib

from magic_mj import fileio

EXTRA = {"soccer": ("possession_lost", "stuck", "timeout"), "pursuit": ("n_arrived",)}


def rows(directory: pathlib.Path) -> list[dict]:
    out = []
    for path in sorted(directory.glob("*.json")):
        if path.stem.endswith("_marl_eval"):
            continue
        data = json.loads(path.read_text())
        for policy, res in data.get("results", {}).items():
            s, t = res["success"], res["steps_taken"]
            extra = res.get("other_metrics", {})
            family = data["task"].split("-")[0]
            out.append({
                "task": data["task"], "policy": policy, "episodes": res["episodes"],
                "success": s["mean"], "success_ci95": 1.96 * s["se"], "steps_taken": t["mean"],
                "steps_taken_se": t["se"], "feasible_step_rate": res.get("feasibility", {}).get("clean_step_rate"),
                "detail": ", ".join(f"{k} {extra[k]:.2f}" for k in EXTRA.get(family, ()) if k in extra),
            })  # fmt: skip
    return out


def markdown(table: list[dict]) -> str:
    lines = [
        "| task | policy | episodes | success | steps taken | feasible steps | detail |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table:
        feas = "" if r["feasible_step_rate"] is None else f"{100 * r['feasible_step_rate']:.1f}%"
        lines.append(
            f"| {r['task']} | {r['policy']} | {r['episodes']} | {100 * r['success']:.1f}% +- {100 * r['success_ci95']:.1f} "
            f"| {r['steps_taken']:.1f} +- {r['steps_taken_se']:.1f} | {feas} | {r['detail']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default="docs/results/baselines", help="folder of evaluation JSON files")
    ap.add_argument("--out", default=None, help="write <out>.md and <out>.csv too")
    args = ap.parse_args()
    table = rows(pathlib.Path(args.dir))
    if not table:
        raise SystemExit(f"table_baselines: no evaluation JSON files in {args.dir}")
    text = markdown(table)
    print(text, end="")
    if args.out:
        out = pathlib.Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fileio.atomic_write_text(out.with_suffix(".md"), text)
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
        fileio.atomic_write_text(out.with_suffix(".csv"), buf.getvalue())


if __name__ == "__main__":
    main()
