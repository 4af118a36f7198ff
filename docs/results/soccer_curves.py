"""Learning curves of soccer runs: success and feasible-step rate against env steps.

    python docs/results/soccer_curves.py OUT.png [LABEL=]RUN_DIR[+RUN_DIR...] [...]

Each RUN_DIR is a `magic-mj train` run (its metrics.csv, or metrics.csv.gz as long runs are
committed), labelled LABEL (default: its folder name). RUN1+RUN2 draws a run in phases, RUN2
fine-tuned from RUN1 (`train --init-from`): RUN2's env steps continue from RUN1's last, and a
dotted line marks where the phase changes. Both panels show the training episodes that ended in
each update, as a running mean over 10 logged updates; the feasible-step rate is 1 -
feas/any_steps / control_steps (control steps passing all three Robotarium checks).
"""

import math
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from magic_mj import fileio  # noqa: E402


def running_mean(values: list[float], window: int = 10) -> list[float]:
    out = []
    for i in range(len(values)):
        w = [v for v in values[max(0, i - window + 1) : i + 1] if not math.isnan(v)]
        out.append(sum(w) / len(w) if w else math.nan)
    return out


def metrics_file(run: pathlib.Path) -> pathlib.Path | None:
    """RUN/metrics.csv, else RUN/metrics.csv.gz, else None."""
    return next((f for f in (run / "metrics.csv", run / "metrics.csv.gz") if f.is_file()), None)


def curves(run: pathlib.Path) -> tuple[list[float], list[float], list[float]]:
    """-> env steps (thousands), success, feasible-step rate, one entry per logged update."""
    _, rows = fileio.read_metrics_csv(metrics_file(run) or run / "metrics.csv")
    steps = [r["env_steps"] / 1e3 for r in rows]
    success = [r["success"] for r in rows]
    feasible = []
    for r in rows:
        c = r["control_steps"]
        feasible.append(1 - r["feas/any_steps"] / c if c > 0 else math.nan)
    return steps, running_mean(success), running_mean(feasible)


def chained(phases: list[pathlib.Path]) -> tuple[list[float], list[float], list[float], list[float]]:
    """curves() of runs one after the other, each phase's env steps offset by the phases before it;
    -> env steps, success, feasible, and the env steps (thousands) where each later phase starts."""
    steps, success, feasible, starts = [], [], [], []
    for run in phases:
        offset = steps[-1] if steps else 0.0
        if steps:
            starts.append(offset)
        s, su, fe = curves(run)
        steps += [offset + x for x in s]
        success += su
        feasible += fe
    return steps, success, feasible, starts


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out = pathlib.Path(sys.argv[1])
    labelled = [a.split("=", 1) if "=" in a else [pathlib.Path(a).name, a] for a in sys.argv[2:]]
    runs = {label: [pathlib.Path(p) for p in path.split("+")] for label, path in labelled}
    if len(runs) < len(labelled):
        sys.exit("two runs share a label: give each LABEL=RUN_DIR")
    missing = [str(r) for phases in runs.values() for r in phases if metrics_file(r) is None]
    if missing:
        sys.exit(f"no metrics.csv (or metrics.csv.gz) in {', '.join(missing)}: not a training run (yet)")
    fig, (ax_s, ax_f) = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, phases in runs.items():
        steps, success, feasible, starts = chained(phases)
        (line,) = ax_s.plot(steps, success, label=label)
        ax_f.plot(steps, feasible, label=label, color=line.get_color())
        for x in starts:
            for ax in (ax_s, ax_f):
                ax.axvline(x, color=line.get_color(), linestyle=":", linewidth=0.8)
    ax_s.set(xlabel="env steps (thousands)", ylabel="success (training episodes)")
    ax_f.set(xlabel="env steps (thousands)", ylabel="feasible control steps")
    ax_s.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main()
