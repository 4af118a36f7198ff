"""Thesis Table 4.2(a): multi-task training on 10x10 predator-prey with 4, 5 and 6 agents (steps
taken per episode at convergence; MT-TarMAC-IC3Net, MT-MAGIC, Meta-MAGIC), from runs on disk.

    python eval/table_4_2.py --runs runs/ch4 --out docs/results/table_4_2

Runs: `magic-mj train-multitask` with train/{mt-magic,meta-magic,mt-tarmac}-pp10-456.toml. Per run
and task the best of the per-epoch curve smoothed over 10 epochs (eval/chapter4.py), then mean +-
standard error over seeds. Writes <out>.md, <out>.json and <out>.png (per-task curves).
"""

from __future__ import annotations

import chapter4

THESIS = {  # Table 4.2(a), steps taken, mean +- SE over 3 seeds
    "MT-TarMAC-IC3Net": {"n4": (13.80, 0.24), "n5": (14.04, 0.18), "n6": (13.25, 0.15), "avg": (13.70, 0.19)},
    "MT-MAGIC": {"n4": (12.67, 0.12), "n5": (12.94, 0.01), "n6": (12.30, 0.04), "avg": (12.64, 0.04)},
    "Meta-MAGIC": {"n4": (12.55, 0.03), "n5": (12.93, 0.04), "n6": (12.40, 0.09), "avg": (12.63, 0.06)},
}


if __name__ == "__main__":
    chapter4.table_main(__doc__, "docs/results/table_4_2", "grid-pp-medium", "train", "steps_taken", THESIS)
