"""The peer-learner table and curves (docs/results/peer-learner.md) from the runs of eval/peer_device.sh.

    python eval/peer_table.py --runs /tmp/peer --out docs/results/peer-learner

Run directories: <task>-nocomm-s<seed>/, <task>-magic-s<seed>/ (`magic-mj train`) and
<task>-ippo/s<seed>/ (eval/peer_ippo.py), each with metrics.csv and summary.json. "Final" is the
mean over the last 10% of logged updates of each run (both learners log one row per update), then
mean and standard error over seeds. Writes <out>.json, <out>.csv and <out>.png.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib

LEARNERS = (
    ("ippo", "JaxMARL IPPO (FF)"),
    ("nocomm", "magic_mj no-comm PPO"),
    ("magic", "magic_mj MAGIC PPO"),
)
METRICS = ("success", "steps_taken", "return")


def run_dirs(root: pathlib.Path, task: str, learner: str) -> list[pathlib.Path]:
    if learner == "ippo":
        return sorted(p for p in (root / f"{task}-ippo").glob("s*") if (p / "summary.json").exists())
    return sorted(p for p in root.glob(f"{task}-{learner}-s*") if (p / "summary.json").exists())


def read_curve(run: pathlib.Path) -> list[dict[str, float]]:
    with open(run / "metrics.csv", newline="") as f:
        return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]


def mean_se(xs: list[float]) -> tuple[float, float]:
    xs = [x for x in xs if math.isfinite(x)]
    if not xs:
        return math.nan, math.nan
    m = sum(xs) / len(xs)
    se = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs)) if len(xs) > 1 else math.nan
    return m, se


def final(rows: list[dict[str, float]], key: str) -> float:
    tail = rows[-max(1, len(rows) // 10) :]
    vals = [r[key] for r in tail if math.isfinite(r.get(key, math.nan))]
    return sum(vals) / len(vals) if vals else math.nan


def summarize(root: pathlib.Path, tasks: list[str]) -> list[dict]:
    out = []
    for task in tasks:
        for learner, label in LEARNERS:
            runs = run_dirs(root, task, learner)
            if not runs:
                continue
            sums = [json.loads((r / "summary.json").read_text()) for r in runs]
            curves = [read_curve(r) for r in runs]
            row = {"task": task, "learner": learner, "label": label, "seeds": len(runs),
                   "env_steps": int(sums[0]["env_steps"]),
                   "train_s": mean_se([s["train_s"] for s in sums])[0],
                   "compile_s": mean_se([s["compile_s"] for s in sums])[0]}  # fmt: skip
            for m in METRICS:
                row[m], row[f"{m}_se"] = mean_se([final(c, m) for c in curves])
            row["curves"] = [[(r["env_steps"], r.get("success", math.nan), r.get("steps_taken", math.nan),
                               r.get("return", math.nan)) for r in c] for c in curves]  # fmt: skip
            out.append(row)
    return out


def plot(rows: list[dict], path: pathlib.Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from magic_mj.learn.checkpoint import atomic_write_bytes

    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig = Figure(figsize=(10, 3.6 * len(tasks)))
    FigureCanvasAgg(fig)
    for i, task in enumerate(tasks):
        for j, (idx, name) in enumerate(((1, "success"), (3, "episode return"))):
            ax = fig.add_subplot(len(tasks), 2, 2 * i + j + 1)
            for k, r in enumerate(x for x in rows if x["task"] == task):
                for s, c in enumerate(r["curves"]):
                    pts = [(p[0], p[idx]) for p in c if math.isfinite(p[idx])]  # updates where episodes ended
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], ".-", color=f"C{k}", alpha=0.8,
                            label=r["label"] if s == 0 else None)  # fmt: skip
            ax.set_title(f"{task}: {name}", fontsize=10)
            ax.set_xlabel("env steps")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    atomic_write_bytes(path, buf.getvalue())


def _nan_to_none(x):
    """NaN (no episode ended in that update) as JSON null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_nan_to_none(v) for v in x]
    return x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", required=True)
    ap.add_argument("--out", required=True, help="path prefix: writes <out>.json, <out>.csv, <out>.png")
    ap.add_argument("--tasks", nargs="+", default=["pursuit-5", "soccer-3v2"])
    args = ap.parse_args(argv)
    from magic_mj.learn.checkpoint import atomic_write_text

    rows = summarize(pathlib.Path(args.runs), args.tasks)
    if not rows:
        raise SystemExit(f"peer_table: no runs under {args.runs}")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out.with_suffix(".json"), json.dumps(_nan_to_none(rows), indent=1) + "\n")
    cols = ["task", "learner", "seeds", "env_steps", "train_s", "compile_s",
            *[f"{m}{s}" for m in METRICS for s in ("", "_se")]]  # fmt: skip
    lines = [",".join(cols)] + [",".join(str(r[c]) for c in cols) for r in rows]
    atomic_write_text(out.with_suffix(".csv"), "\n".join(lines) + "\n")
    plot(rows, out.with_suffix(".png"))
    for r in rows:
        print(f"| {r['task']} | {r['label']} | {r['seeds']} | {r['env_steps']:,} | {r['train_s']:.0f} | "
              f"{r['compile_s']:.0f} | {r['success']:.3f} ± {r['success_se']:.3f} | "
              f"{r['steps_taken']:.1f} ± {r['steps_taken_se']:.1f} | {r['return']:.3f} ± {r['return_se']:.3f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
