"""Validation success of every evaluated checkpoint of several runs (`magic-mj select-checkpoint`'s
selection.csv), one line per run, the selected checkpoint starred.

    python docs/results/soccer_selection.py OUT.png LABEL=SELECTION_DIR [LABEL=SELECTION_DIR ...]

SELECTION_DIR holds selection.csv and selection.json (RUN/best by default).
"""

import csv
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    out, specs = sys.argv[1], sys.argv[2:]
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, spec in enumerate(specs):
        label, _, folder = spec.partition("=")
        folder = pathlib.Path(folder)
        rows = list(csv.DictReader((folder / "selection.csv").open()))
        chosen = json.loads((folder / "selection.json").read_text())["selected"]
        x = [float(r["env_steps"]) / 1e6 for r in rows]
        y = [100 * float(r["success"]) for r in rows]
        se = [100 * float(r["success_se"]) for r in rows]
        ax.errorbar(x, y, yerr=se, fmt="o-", ms=3, color=f"C{i}", alpha=0.8, label=label)
        ax.plot([chosen["env_steps"] / 1e6], [100 * chosen["success"]], "*", ms=14, color=f"C{i}")
    ax.set_xlabel("env steps of fine-tuning under the certificate (M)")
    ax.set_ylabel("goals, 100 greedy validation episodes (%)")
    ax.set_title("soccer-3v2 with safety_filter=cbf: every other checkpoint (star: selected)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)


if __name__ == "__main__":
    main()
